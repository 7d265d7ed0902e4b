"""docs/results.md is rendered from the metrics (issue 16): values land in the text, nothing is invented, the
committed document is the render of the committed metrics, and the paper's figures have one home."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import yaml

from pipeline import paper
from pipeline.evaluation import report as eval_report
from pipeline.config import Paths
from pipeline.reports import results
from tests.test_dvc_deps import STAGES, import_closure

ROOT = Path(__file__).resolve().parents[1]


def small_metrics() -> dict[str, dict]:
    return {
        "simulate": {"campaigns": 3, "files": 7, "messages": 1_234_000, "samples_20hz_soc_window": 4321,
                     "vehicle": "v-test", "by_campaign": {"a": {"kind": "chamber"}, "b": {"kind": "flight"},
                                                          "c": {"kind": "flight"}}},
        "fusion": {"overall": {"alignment_p99_ms": {"baro": 0.0123, "gps": 0.0456}, "alignment_bound_p99_ms": {"gps": 0.77},
                               "campaigns_alignment_flagged": ["c"], "rmse_fused_m": 0.5, "rmse_gps_m": 2.25,
                               "rmse_baro_m": 1.75, "rmse_reduction_vs_gps_pct": -77.7},
                   "campaigns": {"flight_4000m": {"rmse_reduction_vs_gps_pct": -61.25}}},
        "calibration": {"parameters": {"rotor.cd0": {"rel_error": 0.01}, "motor.r20_ohm": {"rel_error": 0.2},
                                       "thermal.r_nat_k_per_w": {"rel_error": 0.05}},
                        "label_error": {"ete_pct_p50": 0.00034, "ete_pct_p95": 0.00065, "ete_pct_max": 7.82}},
        "labels": {"samples": 12345, "infeasible": 6, "thermal_bound": 789, "optimality_gap_max_pct": 0.00123,
                   "optimality_checked": 42},
        "dataset": {"rows": {"train": 1000, "val": 200, "test": 150}},
        "train": {"variant": "haarn", "architecture": "5-128-64-32-3",
                  "test": {"omega_rmse_rpm": 111.4, "pitch_rmse_deg": 0.321, "current_limit_rmse_a": 9.876,
                           "thermal_violation_rate": 0.025},
                  "val": {"current_limit_rmse_a": 1.234}},
        "quantize": {"int8": {"omega_rmse_rpm": 222.6, "pitch_rmse_deg": 0.654, "current_limit_rmse_a": 8.765},
                     "weight_bytes_int8": 10976, "params": 11523, "params_folded": 11203, "macs": 10976},
        "mcu": {"architecture": "5-128-64-32-3", "m7": {"flash_b": 15416, "ram_b": 328, "bit_exact_rows": 150,
                                                         "rows": 150, "us_per_inference_at_480mhz_low": 109.0,
                                                         "us_per_inference_at_480mhz_high": 362.0}},
        "evaluate": {"scenarios": {"table1": {"pid": {"ete_g_per_w": 6.0, "rpi_n": 3.5, "thrust_loss_pct": 0.25},
                                              "haarn_fp32": {"ete_g_per_w": 6.6, "rpi_n": 61.0},
                                              "haarn_paper": {"ete_g_per_w": 4.5}}},
                     "by_altitude": {"pid": {"0": {"ete_g_per_w": 6.1, "ete_share_of_bound_pct": 99.5,
                                                   "climb_rate_mps": 0.01, "motor_temp_peak_c": 30.0},
                                             "4000": {"ete_g_per_w": 5.0, "ete_share_of_bound_pct": 98.25,
                                                      "climb_rate_mps": -0.4, "motor_temp_peak_c": 50.0}},
                                     "haarn_fp32": {"4000": {"ete_g_per_w": 5.5}},
                                     "oracle": {"0": {"ete_g_per_w": 6.1}, "4000": {"ete_g_per_w": 5.2}}},
                     "bound_check": {"runs": 315, "runs_above_bound": 0, "max_share_pct": 99.9991}},
    }


def test_values_land_in_the_text():
    text = results.render(small_metrics(), {"repro_full_s": 244.4, "labels_per_s": 12198.2}, paper.FIGURES)
    for needle in ("3 campaigns (1 chamber, 2 flight), 7 files, 1.23 M messages", "4,321 flight ticks",
                   "0.046 ms (truth-free bound ≤ 0.77 ms); verdict failed: c", "0.50 / 2.25 / 1.75 m",
                   "12,345, 6 infeasible", "3 parameters fitted, median error 5.0 %, worst `motor.r20_ohm` 20.0 %; "
                   "ETE lost by the labels p50 / p95 / max 0.00034 / 0.00065 / 7.8 %", "789 bound by the thermal limit", "0.0012 % vs scipy on 42",
                   "1,000 / 200 / 150", "ω 111 rpm, δ 0.32°, I_limit 9.88 A (val 1.23 A); thermal violations 2.5 %",
                   "15,416 B flash, 328 B RAM, bit-exact on 150 / 150", "6.00 / 6.60 / 4.50 g/W",
                   "`haarn_fp32` flies at 10.0 % ETE against the PID", "at -25.0 %", "0 of 315 runs",
                   "| `pid` | 98.25–99.50 % | 96.15–100.00 % | -0.400–0.010 m/s | 30.0–50.0 °C |",
                   "| ETE gain of HAARN at 4000 m over PID, % | +15.2 | n/a (`haarn_paper`, the paper's inputs); 10.00 "
                   "(`haarn_fp32`, 5-input redesign) |",
                   "| Table 1 `pid` `thrust_loss_pct` | 15 | 0.25 |", "-61.2 (all flights: -77.7)",
                   "| `repro_full_s`, `repro_incremental_s` | full `dvc repro` from a clean copy; after adding one flight "
                   "campaign | 244 s; n/a s (ratio n/a; held out, then n/a s to train on it) |", "12,198 with n/a workers"):
        assert needle in text, needle


def test_paper_figures_come_from_the_paper_dict():
    fake = copy.deepcopy(paper.FIGURES)
    fake["ete_gain_4000m_pct"]["vs_pid"] = 42.5
    fake["tables"]["table1"]["pid"]["thrust_loss_pct"] = 77.0
    fake["dataset"]["samples"] = 31337
    text = results.render(small_metrics(), {}, fake)
    assert "HAARN +42.5 % over PID (paper)" in text and "| Table 1 `pid` `thrust_loss_pct` | 77 |" in text
    assert "≥ 31,337 samples" in text and "+15.2" not in text


def test_missing_metrics_print_na_and_never_invent():
    text = results.render({}, {}, paper.FIGURES)
    assert "n/a" in text and "nan" not in text.lower().replace("n/a", "")
    # a stale mcu.json (another architecture) is named, not quoted
    m = small_metrics()
    m["mcu"]["architecture"] = "7-128-64-32-3"
    assert "mcu.json is for another architecture: run `make mcu`" in results.render(m, {}, paper.FIGURES)


def test_committed_results_doc_is_the_render_of_the_committed_metrics():
    metrics, bench = results.read_inputs(Paths(ROOT))
    missing = [k for k, v in metrics.items() if not v]
    assert not missing, f"reports/metrics lacks {missing}: run `make repro`"
    committed = (ROOT / results.OUT).read_text(encoding="utf-8")
    assert committed == results.render(metrics, bench, paper.FIGURES), \
        "docs/results.md is not the render of the committed reports/metrics: run `dvc repro results_doc`"


def test_write_is_atomic_and_counts_missing(tmp_path):
    (tmp_path / "reports" / "metrics").mkdir(parents=True)
    (tmp_path / "reports" / "metrics" / "labels.json").write_text(json.dumps({"samples": 5}))
    summary = results.write(Paths(tmp_path))
    assert (tmp_path / "docs" / "results.md").read_text().count("| labels | 5,") == 1
    assert "labels" not in summary["metrics_missing"] and "evaluate" in summary["metrics_missing"]
    assert summary["benchmarks_missing"] and summary["na_cells"] > 0
    assert json.loads((tmp_path / "reports" / "metrics" / "results_doc.json").read_text()) == summary
    assert not [p for p in (tmp_path / "docs").iterdir() if p.name != "results.md"], "temp file left behind"


def test_bad_metrics_file_names_the_file(tmp_path):
    (tmp_path / "reports" / "metrics").mkdir(parents=True)
    (tmp_path / "reports" / "metrics" / "train.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"train\.json: not valid JSON"):
        results.read_inputs(Paths(tmp_path))


def test_stage_lists_what_it_reads():
    stage = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]["results_doc"]
    deps = set(stage["deps"])
    assert {f"reports/metrics/{k}.json" for k in results.METRICS} | {"reports/benchmarks.json"} <= deps
    assert {"pipeline/paper_figures.yaml", "pipeline/stages/results_doc.py", "pipeline/reports/results.py"} <= deps
    outs = {k: v for o in stage["outs"] for k, v in o.items()}
    assert outs == {"docs/results.md": {"cache": False}, "reports/metrics/results_doc.json": {"cache": False}}


def test_every_stage_quoting_the_paper_lists_the_figures_file():
    """Directly, or (a per-campaign stage) through its code stage's deps and fingerprint (pipeline/codedeps.py)."""
    from pipeline import codedeps

    quoting = [s for s, st in STAGES.items() if ROOT / "pipeline" / "paper.py" in import_closure(st["module"])]
    assert {"evaluate", "quantize", "plant_report", "fuse", "results_doc"} <= set(quoting)
    for s in quoting:
        fp = f"data/code/{s}.json"
        if fp in STAGES[s]["deps"]:                                   # fuse@<id>: via code_fuse
            assert "pipeline/paper_figures.yaml" in STAGES[f"code_{s}"]["deps"], f"code_{s} lists no figures file"
            assert "pipeline/paper_figures.yaml" in codedeps.fingerprint(f"pipeline.stages.{s}")["files"]
        else:
            assert "pipeline/paper_figures.yaml" in STAGES[s]["deps"], f"stage {s} reads the paper's figures unlisted"


def test_paper_figures_have_one_home(monkeypatch):
    """The evaluation report's paper columns and notes follow the YAML: change it and the text changes."""
    assert eval_report.PAPER is paper.FIGURES["tables"]
    tables = copy.deepcopy(paper.FIGURES["tables"])
    tables["table1"]["pid"]["thrust_loss_pct"] = 71.5
    tables["table3"]["pid"]["motor_temp_peak_c"] = 123
    monkeypatch.setattr(eval_report, "PAPER", tables)
    monkeypatch.setitem(paper.FIGURES, "ete_gain_4000m_pct", {"vs_pid": 44.4, "vs_lookup": 3.3})
    metrics = json.loads((ROOT / "reports" / "metrics" / "evaluate.json").read_text(encoding="utf-8"))
    text = "\n".join(eval_report.honest_notes(metrics))
    assert "The paper reports PID 71.5 %" in text and "+44.4 % over PID and +3.3 % over lookup" in text
    assert "Paper: PID 123 °C" in text


def test_paper_file_is_checked(tmp_path):
    bad = tmp_path / "paper_figures.yaml"
    bad.write_text(yaml.safe_dump({**paper.FIGURES, "tabels": {}}))
    with pytest.raises(ValueError, match=r"paper_figures\.yaml: missing key\(s\) \[\], unknown key\(s\) \['tabels'\]"):
        paper.load(bad)


def test_dense_counts_match_the_measured_model_and_the_paper_arithmetic():
    # 7·128+128 + 128·64+64 + 64·32+32 + 32·3+3 = 11,459; BatchNorm γ/β after hidden layers 1 and 3: + 2·(128+32)
    assert results.dense_counts("7-128-64-32-3") == {"folded": 11459, "params": 11779, "macs": 11232}
    q = json.loads((ROOT / "reports" / "metrics" / "quantize.json").read_text())
    arch = json.loads((ROOT / "reports" / "metrics" / "train.json").read_text())["architecture"]
    assert results.dense_counts(arch) == {"folded": q["params_folded"], "params": q["params"], "macs": q["macs"]}
    assert results.dense_counts("7-128-64") is None and results.dense_counts(None) is None


def test_contradictions_quote_the_plant_and_refuse_a_wrong_count():
    m = small_metrics()
    m["plant_report"] = {"thrust_loss_4000_fixed_speed_pitch": 0.3306, "hover_mass_kg": 50.0, "bus_v": 44.4,
                         "hover_4000_esc_input_current_a": 28.87, "pack_energy_wh": 976.8, "pack_minutes_hover_4500": 7.42,
                         "hover_4000_p_elec_fixed_w": 1281.9, "hover_4000_p_elec_best_w": 1280.5}
    text = "\n".join(results.contradictions(m, paper.FIGURES))
    assert "gives 33.1 % at 4000 m" in text and "28.9 A of bus current per motor at 44.4 V" in text
    assert "~977 Wh at 44.4 V" in text and "7.4 minutes" in text and "saves 0.11 % at 4000 m" in text
    assert "11,779 parameters" in text and "(≈ 0.56–0.63 kW)" in text     # 12.5–14.2 A at 44.4 V
    m["quantize"]["params"] = 999          # the formula no longer matches the measured model: print nothing
    assert "n/a parameters" in "\n".join(results.contradictions(m, paper.FIGURES))


def test_plant_figures_for_the_paper_check():
    from pipeline.physics.params import PlantParams
    from pipeline.reports.plant import paper_check_figures

    pc = paper_check_figures(PlantParams())
    # 5100 rpm, 32-inch (R = 0.4064 m) tips at 4000 m ISA (T = 262.17 K, a = 324.6 m/s): Mach 0.669
    assert pc["tip_mach_4000_paper_rpm_max"] == pytest.approx(5100 * 2 * 3.14159265 / 60 * 0.4064 / 324.6, rel=2e-3)
    assert pc["hover_thrust_per_rotor_n"] == pytest.approx(50 * 9.80665 / 6, rel=1e-3)
    assert pc["hover_4000_ideal_induced_w"] < pc["hover_4000_esc_input_current_a"] * pc["bus_v"]   # losses on top of ideal
    assert pc["pack_minutes_hover_4500"] == pytest.approx(60 * pc["pack_energy_wh"] / pc["hover_4500_vehicle_p_elec_w"])
    assert pc["light_hover_4000_ete_g_per_w"] > pc["hover_4000_ete_g_per_w"]
