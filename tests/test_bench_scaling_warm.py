"""bench_scaling's measure of growth (docs/scaling.md, 2026-12-24): a warm call of the stage after its first run,
in the same process, and the rule that reports an exponent only when the repeats resolve it."""
from __future__ import annotations

import textwrap

import pytest

from bench import bench_scaling as bs

HOURS = [0.1334, 0.5325, 2.1103]


def _runs(cold, warm):
    return [{"seconds": c, "cpu_seconds": c, "peak_rss_mb": 100.0 + i, "import_cpu_s": 0.5, "warm_cpu_s": w}
            for i, (c, w) in enumerate(zip(cold, warm))]


def test_exponent_from_warm_calls_when_resolved():
    # data part 3 CPU s per flight hour, 0.2 s per call, scatter 1 %; a 1.5 s start-up only in the first call
    warm = [[0.2 + 3 * h * f for f in (1.0, 1.01, 0.995)] for h in HOURS]
    cold = [min(w) + 1.5 for w in warm]
    r = bs._stage_result(HOURS, _runs(cold, warm))
    assert r["exponent_resolved"] is True
    assert r["exponent"] == r["exponent_warm"] == pytest.approx(1.0, abs=0.01)
    lo, hi = r["exponent_range"]
    assert lo <= r["exponent"] <= hi and hi - lo <= bs.RESOLUTION
    assert r["per_call_cpu_s"] == pytest.approx(0.2, abs=0.02)
    assert r["startup_measured_cpu_s"] == [pytest.approx(1.5, abs=0.01)] * 3
    assert r["peak_rss_mb_16x"] == 102.0


def test_growth_below_the_noise_is_reported_unresolved():
    # the fuse stage's shape: ~1 s fixed per call, ~0.25 CPU s per flight hour, +-5 % scatter between runs
    warm = [[1.0 + 0.25 * h + e for e in (0.0, 0.05, -0.04)] for h in HOURS]
    r = bs._stage_result(HOURS, _runs([w[0] + 1.5 for w in warm], warm))
    assert r["exponent"] is None and r["exponent_resolved"] is False
    assert "not resolved" in r["exponent_note"]
    assert r["exponent_warm"] is not None          # the point estimate stays on record


def test_negative_fixed_part_is_not_a_resolved_exponent():
    warm = [[x, x * 1.001, x * 1.002] for x in (0.42, 0.76, 1.28)]        # concave: a < 0 through the 3 points
    r = bs._stage_result(HOURS, _runs([x[0] + 1 for x in warm], warm))
    assert r["exponent"] is None and "negative" in r["exponent_note"]


def test_exponent_range_none_when_an_increment_is_not_positive():
    assert bs._exponent_range(HOURS, [[1.0, 1.1], [1.05, 2.0], [3.0, 3.1]]) is None


def test_without_warm_calls_the_cold_fit_is_the_exponent():
    r = bs._stage_result(HOURS, _runs([1.0 + 3 * h for h in HOURS], [[], [], []]))
    assert r["exponent"] == r["exponent_cold"] == pytest.approx(1.0, abs=1e-3)


def test_run_stage_separates_the_first_call_from_the_warm_ones(tmp_path, monkeypatch):
    """A fake stage package: its first call burns 1.0 CPU s (a "start-up"), a warm call 0.1 CPU s and allocates
    300 MB. The run's CPU and peak RSS are those of the first call; each warm call's CPU is reported apart.

    The warm call's CPU includes touching its 300 MB (page faults, system time: ~0.1-0.3 s, more on a loaded CI
    runner), so the bound that tells a warm call from a first one is the first call's burn, not a tight window
    (a 0.3 s ceiling failed on a loaded runner)."""
    code = tmp_path / "code"
    (code / "pipeline").mkdir(parents=True)
    (code / "pipeline" / "__init__.py").write_text("")
    (code / "pipeline" / "fake.py").write_text(textwrap.dedent('''
        import time
        calls = []

        def _burn(s):
            t0 = time.process_time()
            while time.process_time() - t0 < s:
                pass

        def main(argv):
            calls.append(1)
            _burn(1.0 if len(calls) == 1 else 0.1)
            if len(calls) > 1:
                big = bytearray(300 * 1024 * 1024)
                big[::4096] = b"x" * len(big[::4096])
            return 0
    '''))
    root = tmp_path / "root"
    root.mkdir()
    monkeypatch.setitem(bs.MODULES, "fake", "fake")
    r = bs._run_stage("fake", root, tmp_path, code=code, warm=2)
    assert len(r["warm_cpu_s"]) == 2
    assert all(0.09 <= w < 0.9 for w in r["warm_cpu_s"]), r["warm_cpu_s"]     # never the first call's 1.0 s
    assert r["cpu_seconds"] >= 1.0 and r["cpu_seconds"] - r["import_cpu_s"] < 1.0 + 0.5, r   # no warm call in it
    assert r["peak_rss_mb"] < 250                     # the warm calls' 300 MB are not the run's peak
    cold = bs._run_stage("fake", root, tmp_path, code=code, warm=0)
    assert cold["warm_cpu_s"] == []


def test_run_measures_the_scales_round_robin(tmp_path, monkeypatch):
    """Repeat r of every scale runs before repeat r + 1 of any (a load change is spread over the scales), and the
    runs of a scale are merged: minimum CPU, maximum RSS, every warm sample."""
    order = []

    def prepared(base, params, scale, repo, keep):
        root = tmp_path / f"x{scale}"
        root.mkdir(exist_ok=True)
        return root, HOURS[bs.SCALES.index(scale)]

    def fake_run(stage, root, repo, code=None, warm=0):
        order.append((stage, root.name))
        h = HOURS[[f"x{s}" for s in bs.SCALES].index(root.name)]
        n = sum(1 for o in order if o == (stage, root.name))
        return {"seconds": 1.0 + h, "cpu_seconds": 2.0 + 3 * h + 0.01 * n, "peak_rss_mb": 100.0 + n,
                "import_cpu_s": 0.5, "warm_cpu_s": [0.2 + 3 * h * (1 + 0.001 * n)] * warm}

    monkeypatch.setattr(bs, "_prepared_root", prepared)
    monkeypatch.setattr(bs, "_run_stage", fake_run)
    out = bs.run(("ingest",), keep=tmp_path, repeats=3, warm=1)["scaling"]
    assert order == [("ingest", f"x{s}") for _ in range(3) for s in bs.SCALES]
    r = out["ingest"]
    assert r["warm_cpu_samples"] == [[pytest.approx(0.2 + 3 * h * (1 + 0.001 * n), abs=1e-3) for n in (1, 2, 3)]
                                     for h in HOURS]
    assert r["cpu_seconds"] == [round(2.0 + 3 * h + 0.01, 2) for h in HOURS]
    assert r["peak_rss_mb"] == [103.0] * 3
    assert r["exponent_resolved"] and r["exponent"] == pytest.approx(1.0, abs=0.01)
