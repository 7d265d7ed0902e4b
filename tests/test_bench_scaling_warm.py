"""bench_scaling's measure of growth (docs/scaling.md, 2026-12-24): a warm call of the stage after its first run,
in the same process, and the rule that reports an exponent only when the repeats resolve it."""
from __future__ import annotations

import textwrap

import pytest

from bench import bench_scaling as bs

HOURS = [0.1334, 0.5325, 2.1103, 8.4261]     # flight_4000m at 1x, 4x, 16x, 64x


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
    assert r["startup_measured_cpu_s"] == [pytest.approx(1.5, abs=0.01)] * len(HOURS)
    assert r["peak_rss_mb_16x"] == 102.0


def test_growth_below_the_noise_is_reported_unresolved():
    # the fuse stage's shape: ~1 s fixed per call, ~0.25 CPU s per flight hour, +-5 % scatter between runs
    warm = [[1.0 + 0.25 * h + e for e in (0.0, 0.05, -0.04)] for h in HOURS]
    r = bs._stage_result(HOURS, _runs([w[0] + 1.5 for w in warm], warm))
    assert r["exponent"] is None and r["exponent_resolved"] is False
    assert "not resolved" in r["exponent_note"]
    assert r["exponent_warm"] is not None          # the point estimate stays on record


def test_negative_fixed_part_does_not_change_the_increments_k():
    # increments growing as hours^0.5 on a cost whose line through the fitted scales starts below 0 (a < 0): k is
    # the increments' exponent, which a does not enter; the note says the fixed part is negative
    warm = [[-0.3 + 2 * h ** 0.5 + e for e in (0.0, 0.002, 0.001)] for h in HOURS]
    r = bs._stage_result(HOURS, _runs([x[0] + 1 for x in warm], warm))
    assert r["exponent_resolved"] is True and r["exponent"] == pytest.approx(0.5, abs=0.01)
    assert r["per_call_cpu_s"] == pytest.approx(-0.3, abs=0.02) and "negative" in r["exponent_note"]


def test_exponent_range_none_when_an_increment_is_not_positive():
    assert bs._exponent_range(HOURS, [[1.0, 1.1], [1.05, 2.0], [3.0, 3.1]]) is None


def test_without_warm_calls_the_cold_fit_is_the_exponent():
    r = bs._stage_result(HOURS, _runs([1.0 + 3 * h for h in HOURS], [[], [], [], []]))
    assert r["exponent"] == r["exponent_cold"] == pytest.approx(1.0, abs=1e-3)


def test_run_stage_separates_the_first_call_from_the_warm_ones(tmp_path, monkeypatch):
    """A fake stage package: its first call burns 2.0 CPU s (a "start-up"), a warm call 0.1 CPU s and allocates
    300 MB. The run's CPU and peak RSS are those of the first call; each warm call's CPU is reported apart.

    The warm call's CPU includes touching its 300 MB (page faults, system time: ~0.1-0.3 s, more on a loaded CI
    runner), so the bound that tells a warm call from a first one is the first call's burn, not a tight window
    (a 0.3 s ceiling failed on a loaded runner; with a 1.0 s burn and a 0.9 s ceiling it failed once more while a
    64x simulation ran beside it, fifth session: the margins are now 2.0 s against 1.5 s and 1.0 s)."""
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
            _burn(2.0 if len(calls) == 1 else 0.1)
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
    assert all(0.09 <= w < 1.5 for w in r["warm_cpu_s"]), r["warm_cpu_s"]     # never the first call's 2.0 s
    assert r["cpu_seconds"] >= 2.0 and r["cpu_seconds"] - r["import_cpu_s"] < 2.0 + 1.0, r   # no warm call in it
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
    monkeypatch.setattr(bs, "valgrind", lambda: None)        # the CPU-time rule alone (instruction counts: their test)
    out = bs.run(("ingest",), keep=tmp_path, repeats=3, warm=1)["scaling"]
    assert order == [("ingest", f"x{s}") for _ in range(3) for s in bs.SCALES]
    r = out["ingest"]
    assert r["warm_cpu_samples"] == [[pytest.approx(0.2 + 3 * h * (1 + 0.001 * n), abs=1e-3) for n in (1, 2, 3)]
                                     for h in HOURS]
    assert r["cpu_seconds"] == [round(2.0 + 3 * h + 0.01, 2) for h in HOURS]
    assert r["peak_rss_mb"] == [103.0] * len(HOURS)
    assert r["exponent_resolved"] and r["exponent"] == pytest.approx(1.0, abs=0.01)


# The fit of the largest scales (2026-12-24, fifth session). The scatter is an absolute CPU time per run, the same at
# every scale (what the idle and loaded runs show: +-0.02-0.3 CPU s whatever the work), so it is large against the
# 1x -> 4x increment and small against the 16x -> 64x one.
_SCATTER = (0.0, 1.0, -1.0)


def _costs(k, sigma, a=0.3, c=0.6, noisy=None):
    """Per scale, three warm samples of a + c h^k + sigma * (0, +1, -1) (``noisy``: the scales that get the scatter,
    default all)."""
    return [[a + c * h ** k + (sigma * e if noisy is None or i in noisy else 0.0) for e in _SCATTER]
            for i, h in enumerate(HOURS)]


@pytest.mark.parametrize("k", [0.9, 1.0, 1.15])
def test_known_k_is_resolved_from_the_largest_scales_when_the_noise_is_small(k):
    # fuse's shape (0.3 CPU s per call, 0.6 per flight hour): +-0.02 CPU s is ~1/6 of the 1x -> 4x increment
    # (0.24 s at k = 1: the fit through 1x/4x/16x spans more than 0.1) but ~2 % of the 4x -> 16x one
    warm = _costs(k, 0.02)
    r = bs._stage_result(HOURS, _runs([w[0] + 1.0 for w in warm], warm))
    assert r["exponent_resolved"] is True, r
    assert r["exponent"] == pytest.approx(k, abs=0.05)
    lo, hi = r["exponent_range"]
    assert lo <= k <= hi and hi - lo <= bs.RESOLUTION
    assert r["exponent_fit_scales"] == [4, 16, 64]
    lo, hi = r["exponent_range_1_4_16"]          # the same samples through the three smallest scales: not resolved
    assert hi - lo > bs.RESOLUTION


def test_noise_at_the_largest_scale_leaves_k_unresolved():
    # clean 1x/4x/16x (the old fit resolves them) but +-0.4 CPU s at 64x (~5 % of its 16x -> 64x increment of ~3.8 s:
    # k moves by more than +-0.05): the fit that uses the largest scale must say it cannot state k
    warm = _costs(1.0, 0.4, noisy={3})
    r = bs._stage_result(HOURS, _runs([w[0] + 1.0 for w in warm], warm))
    assert r["exponent"] is None and r["exponent_resolved"] is False
    assert "not resolved" in r["exponent_note"]
    lo, hi = r["exponent_range"]
    assert hi - lo > bs.RESOLUTION and lo < 1.0 < hi
    assert r["exponent_warm"] == pytest.approx(1.0, abs=0.1)     # the point estimate stays on record


def test_peak_rss_is_kept_at_16x_and_64x():
    warm = _costs(1.0, 0.0)
    r = bs._stage_result(HOURS, _runs([w[0] + 1.0 for w in warm], warm), scales=(1, 4, 16, 64))
    assert r["peak_rss_mb_16x"] == 102.0 and r["peak_rss_mb_64x"] == 103.0
    assert r["peak_rss_mb"] == [100.0, 101.0, 102.0, 103.0]
