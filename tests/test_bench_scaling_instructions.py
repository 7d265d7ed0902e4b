"""bench_scaling's instruction counts (docs/scaling.md "Counting instructions", 2026-12-25): the cachegrind output
read, every process of a run summed, the growth exponent fitted through 1x/4x/16x with its range from the measured
repeatability, and the headline taken from the counts while the CPU-time rule stays on record."""
from __future__ import annotations

import os
import stat
import sys
import textwrap

import pytest

from bench import bench_scaling as bs

HOURS = [0.1334, 0.5325, 2.1103, 8.4261]     # flight_4000m at 1x, 4x, 16x, 64x


def _cg_file(path, ir, events="Ir"):
    names = events.split()
    values = [str(ir)] + ["7"] * (len(names) - 1)
    path.write_text(f"desc: --cache-sim=no\ncmd: python -m x\nevents: {events}\nfl=a.c\nfn=f\n1 {ir}\n"
                    f"summary: {' '.join(values)}\n")


def test_cachegrind_ir_reads_the_summary_of_the_ir_event(tmp_path):
    _cg_file(tmp_path / "a", 9_770_939_961)
    assert bs.cachegrind_ir(tmp_path / "a") == 9_770_939_961
    _cg_file(tmp_path / "b", 123, events="Dr Ir Dw")      # Ir is not always the first event
    (tmp_path / "b").write_text((tmp_path / "b").read_text().replace("summary: 123 7 7", "summary: 5 123 7"))
    assert bs.cachegrind_ir(tmp_path / "b") == 123


def test_cachegrind_ir_refuses_a_file_without_summary_or_ir(tmp_path):
    (tmp_path / "cut").write_text("events: Ir\nfl=a.c\n1 5\n")
    with pytest.raises(ValueError, match="no summary line"):
        bs.cachegrind_ir(tmp_path / "cut")
    (tmp_path / "noir").write_text("events: Dr\nsummary: 5\n")
    with pytest.raises(ValueError, match="without an Ir event"):
        bs.cachegrind_ir(tmp_path / "noir")


def _power(k, a=3.0e9, c=5.0e9, hours=HOURS[:3]):
    return [a + c * h ** k for h in hours]


@pytest.mark.parametrize("k", [0.9, 1.0, 1.03, 1.12])
def test_ir_result_recovers_a_known_exponent_through_1x_4x_16x(k):
    counts = _power(k)
    r = bs.ir_result(HOURS[:3], {"instructions": counts, "repeats_1x": [counts[0], counts[0] * 1.0005]})
    assert r["exponent_resolved"] is True
    assert r["exponent"] == pytest.approx(k, abs=2e-3)
    lo, hi = r["exponent_range"]
    assert lo <= k <= hi and 0 < hi - lo <= bs.RESOLUTION
    assert r["instructions_fixed"] == pytest.approx(3.0e9, rel=1e-3)      # a, the start-up, is removed by the fit
    assert r["exponent_fit_scales"] == [1, 4, 16] and r["instructions_repeat_rel"] == pytest.approx(5e-4)


def test_ir_result_is_unresolved_when_the_repeats_spread_more_than_the_growth_allows():
    counts = _power(1.0, a=9.0e9, c=4.0e9)            # growth of 1.6e9 from 1x to 4x against 9e9 of start-up
    r = bs.ir_result(HOURS[:3], {"instructions": counts, "repeats_1x": [9.0e9, 9.0e9 * 1.01]})   # 1 % repeat spread
    assert r["exponent"] is None and r["exponent_resolved"] is False
    lo, hi = r["exponent_range"]                       # every increment stays positive: the width decides
    assert hi - lo > bs.RESOLUTION and lo < 1.0 < hi
    assert "k between" in r["exponent_note"]
    assert r["instructions_exponent_point"] == pytest.approx(1.0, abs=2e-3)    # the point estimate stays on record


def test_ir_result_flags_a_negative_fixed_part():
    # fuse's shape: increments per flight hour that fall (14.6e9 then 4.9e9): k is small and a < 0
    counts = [11.019e9, 16.834e9, 24.584e9]
    r = bs.ir_result(HOURS[:3], {"instructions": counts, "repeats_1x": [counts[0]] * 2})
    assert r["exponent_resolved"] is True and r["exponent"] == pytest.approx(0.21, abs=0.01)
    assert r["instructions_fixed"] < 0 and "not a growth rate" in r["exponent_note"]
    assert r["instructions_per_flight_hour"] == [pytest.approx(14.57e9, rel=1e-3), pytest.approx(4.91e9, rel=1e-3)]


def test_ir_result_without_growth_has_no_exponent():
    r = bs.ir_result(HOURS[:3], {"instructions": [5.0e9, 5.0e9, 6.0e9], "repeats_1x": [5.0e9, 5.0e9]})
    assert r["exponent"] is None and r["exponent_range"] is None and "increment <= 0" in r["exponent_note"]


def test_ir_result_with_64x_adds_the_largest_scales_fit():
    counts = [3.0e9 + 5.0e9 * h ** 1.0 for h in HOURS]
    r = bs.ir_result(HOURS, {"instructions": counts, "repeats_1x": [counts[0]] * 2}, scales=(1, 4, 16, 64))
    assert r["exponent"] == pytest.approx(1.0, abs=2e-3) and r["instructions_exponent_largest"] == pytest.approx(1.0, abs=2e-3)
    # a repeat spread of 0 is not trusted below 0.01 %
    assert r["instructions_repeat_rel"] == pytest.approx(1e-4)


def test_with_instructions_moves_the_cpu_headline_aside():
    cpu = {"exponent": None, "exponent_resolved": False, "exponent_range": [0.3, 1.2], "exponent_note": "not resolved",
           "exponent_fit_scales": [4, 16, 64], "exponent_warm": 0.9, "peak_rss_mb_16x": 500.0}
    ir = bs.ir_result(HOURS[:3], {"instructions": _power(1.0), "repeats_1x": [_power(1.0)[0]] * 2})
    out = bs.with_instructions(cpu, ir)
    assert out["exponent"] == pytest.approx(1.0, abs=2e-3) and out["exponent_resolved"] is True
    assert out["cpu_exponent"] is None and out["cpu_exponent_range"] == [0.3, 1.2]
    assert out["cpu_exponent_resolved"] is False
    assert out["cpu_exponent_note"] == "not resolved" and out["cpu_exponent_fit_scales"] == [4, 16, 64]
    assert out["exponent_warm"] == 0.9 and out["peak_rss_mb_16x"] == 500.0 and "exponent_note" not in out
    kept = bs.with_instructions(cpu, None, "valgrind not found: no instruction counts")
    assert kept["exponent_range"] == [0.3, 1.2] and "valgrind not found" in kept["exponent_source"]


def _fake_valgrind(tmp_path, per_process, fail=False):
    """A ``valgrind`` on PATH that runs nothing, writes its arguments to ``tmp_path/args`` and one cachegrind file per
    entry of ``per_process``."""
    exe = tmp_path / "bin" / "valgrind"
    exe.parent.mkdir()
    exe.write_text(textwrap.dedent(f"""\
        #!{sys.executable}
        import sys
        out = [a.split("=", 1)[1] for a in sys.argv if a.startswith("--cachegrind-out-file=")][0]
        import os
        open({str(tmp_path / "args")!r}, "w").write(" ".join(sys.argv) + " | " + os.environ["OPENBLAS_NUM_THREADS"]
                                                   + os.environ["PYTHONHASHSEED"] + " " + os.environ["OMP_NUM_THREADS"]
                                                   + os.environ["MKL_NUM_THREADS"] + " " + os.environ["NUMBA_CACHE_DIR"])
        if {fail!r}:
            sys.exit(3)
        for i, ir in enumerate({list(per_process)!r}):
            open(out.replace("%p", str(100 + i)), "w").write(f"events: Ir\\nsummary: {{ir}}\\n")
        """))
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    return exe.parent


def test_run_stage_ir_sums_every_process_of_the_run(tmp_path, monkeypatch):
    bindir = _fake_valgrind(tmp_path, [7_000, 500, 400])      # a stage and two programs it starts (exec)
    monkeypatch.setenv("PATH", f"{bindir}{os.pathsep}{os.environ['PATH']}")
    root = tmp_path / "x1"
    root.mkdir()
    r = bs._run_stage_ir("labels", root, tmp_path, None, tmp_path / "nc")
    assert r == {"instructions": 7_900, "processes": 3}
    args = (tmp_path / "args").read_text()
    assert "--tool=cachegrind" in args and "--cache-sim=no" in args and "--trace-children=yes" in args
    # one thread for OpenBLAS, OpenMP and MKL, hash seed 0, numba's cache the bench's own
    assert args.endswith(f"-m pipeline.stages.label --campaign flight_4000m | 10 11 {tmp_path / 'nc'}")
    assert not (root / ".cachegrind_labels").exists()       # the per-run files are removed


def test_run_records_instruction_counts_beside_the_cpu_rule(tmp_path, monkeypatch):
    def prepared(base, params, scale, repo, keep):
        root = tmp_path / f"x{scale}"
        root.mkdir(exist_ok=True)
        return root, HOURS[bs.SCALES.index(scale)]

    def fake_run(stage, root, repo, code=None, warm=0):
        h = HOURS[[f"x{s}" for s in bs.SCALES].index(root.name)]
        return {"seconds": 1.0 + h, "cpu_seconds": 2.0 + 3 * h, "peak_rss_mb": 100.0, "import_cpu_s": 0.5,
                "warm_cpu_s": [0.2 + 3 * h] * warm}

    calls = []

    def fake_ir(stage, root, repo, code, numba_cache):
        calls.append(root.name)
        h = HOURS[[f"x{s}" for s in bs.SCALES].index(root.name)]
        return {"instructions": int(4e9 + 6e9 * h ** 1.02), "processes": 1}

    monkeypatch.setattr(bs, "_prepared_root", prepared)
    monkeypatch.setattr(bs, "_run_stage", fake_run)
    monkeypatch.setattr(bs, "_run_stage_ir", fake_ir)
    monkeypatch.setattr(bs, "valgrind", lambda: "/usr/bin/valgrind")
    out = bs.run(("ingest",), keep=tmp_path, repeats=1, warm=1)["scaling"]
    # a warm-up at 1x, the 1x repeats, one run at 4x and 16x; never 64x unless asked
    assert sorted(calls) == sorted(["x1"] + ["x1"] * bs.IR_REPEATS + ["x4", "x16"])
    r = out["ingest"]
    assert out["ir_scales"] == [1, 4, 16]
    assert r["exponent"] == pytest.approx(1.02, abs=2e-3) and r["exponent_source"].startswith("instructions")
    assert r["cpu_exponent"] == pytest.approx(1.0, abs=0.01)      # the CPU rule's figure, kept beside it
    calls.clear()
    shuffled = bs.run(("ingest",), keep=tmp_path, repeats=1, warm=1, ir_scales=(16, 1, 4))["scaling"]
    assert shuffled["ir_scales"] == [1, 4, 16] and shuffled["ingest"]["exponent"] == r["exponent"]
    assert calls[0] == "x1"                                         # the warm-up at the smallest scale
    monkeypatch.setattr(bs, "valgrind", lambda: None)
    out = bs.run(("ingest",), keep=tmp_path, repeats=1, warm=1)["scaling"]
    assert out["ir_scales"] == [] and "valgrind not found" in out["ingest"]["exponent_source"]
    assert out["ingest"]["exponent"] == pytest.approx(1.0, abs=0.01)


def test_ir_scales_must_be_three_bench_scales():
    with pytest.raises(ValueError, match="--ir-scales"):
        bs.run(("ingest",), ir_scales=(1, 4))
    with pytest.raises(ValueError, match="--ir-scales"):
        bs.run(("ingest",), ir_scales=(1, 4, 32))


def test_run_stage_ir_fails_when_the_stage_fails(tmp_path, monkeypatch):
    bindir = _fake_valgrind(tmp_path, [7_000], fail=True)
    monkeypatch.setenv("PATH", f"{bindir}{os.pathsep}{os.environ['PATH']}")
    root = tmp_path / "x1"
    root.mkdir()
    with pytest.raises(RuntimeError, match="failed under cachegrind"):
        bs._run_stage_ir("fuse", root, tmp_path, None, tmp_path / "nc")


def test_measure_ir_order_minimum_and_processes(tmp_path, monkeypatch):
    """Warm-up first at the smallest scale, then each scale's stages in pipeline order; the minimum of the 1x
    repeats; the process count as measured; scales given unsorted are counted in order of size."""
    calls = []

    def fake_ir(stage, root, repo, code, numba_cache):
        calls.append((root.name, stage))
        seen = calls.count((root.name, stage))          # the scales run on two threads: count per (scale, stage)
        scale = int(root.name[1:])
        extra = {1: 7, 2: 5, 3: 0}.get(seen, 0) if scale == 1 else 0   # warm-up, then the two 1x repeats
        return {"instructions": 1000 * scale + extra, "processes": 2 if stage == "fuse" else 1}

    monkeypatch.setattr(bs, "_run_stage_ir", fake_ir)
    roots = {s: tmp_path / f"x{s}" for s in (1, 4, 16)}
    out = bs._measure_ir(("ingest", "fuse"), roots, tmp_path, None, tmp_path, (1, 4, 16), repeats=2)
    assert calls[:2] == [("x1", "ingest"), ("x1", "fuse")]                 # the unmeasured warm-up
    for scale in ("x1", "x4", "x16"):
        order = [st for sc, st in calls[2:] if sc == scale]
        assert order == sorted(order, key=bs.STAGES.index)                # pipeline order within a scale
    assert out["ingest"]["instructions"][0] == 1000 and len(out["ingest"]["repeats_1x"]) == 2   # min of the repeats
    assert [x // 1000 for x in out["fuse"]["instructions"]] == [1, 4, 16]
    assert out["fuse"]["processes"] == [2, 2, 2] and out["ingest"]["processes"] == [1, 1, 1]


def test_the_largest_scales_fit_uses_the_last_three_counts():
    counts = [3.0e9 + 5.0e9 * HOURS[0], 3.0e9 + 5.0e9 * HOURS[1]] + [3.0e9 + 5.0e9 * h ** 1.2 for h in HOURS[2:]]
    counts[1] = 3.0e9 + 5.0e9 * HOURS[1] ** 1.2
    r = bs.ir_result(HOURS, {"instructions": counts, "repeats_1x": [counts[0]] * 2}, scales=(1, 4, 16, 64))
    top = bs._power_fit(HOURS[1:], counts[1:])[0]
    assert r["instructions_exponent_largest"] == pytest.approx(round(top, 3)) and top == pytest.approx(1.2, abs=2e-3)
    assert r["exponent"] != r["instructions_exponent_largest"]
    assert len(r["instructions_per_flight_hour"]) == 3             # every interval, 64x included


def test_ir_scales_option_refuses_a_malformed_list(capsys):
    with pytest.raises(SystemExit) as exc:
        bs._main(["--ir-scales", "1,four,16"])
    assert exc.value.code == 2 and "not a comma-separated list of scales" in capsys.readouterr().err
