"""The full-rate windows of a leap scenario (``harness._windows``) cover the scenario's whole duration: the
last leap is shortened so that its burst ends at ``duration_s`` (review 11c, 2026-12-24: the remainder shorter
than a leap was dropped, so Table 3's "30 min" ended at 1779 s and the sweep's 600 s at 515 s)."""
from __future__ import annotations

import pytest

from pipeline.closedloop.harness import Scenario, _windows
from pipeline.config import load_params
from pipeline.evaluation.schedule import stage_config


def _check(sc: Scenario):
    w = _windows(sc)
    leap = sc.leap
    assert w[0] == (0.0, min(leap["settle_s"], sc.duration_s))
    assert w[-1][1] == pytest.approx(sc.duration_s, abs=1e-9)          # the run flies its whole duration
    for (a0, b0), (a1, b1) in zip(w, w[1:]):
        assert b0 <= a1 + 1e-9 and a1 < b1                              # ordered, never overlapping
        assert a1 - b0 <= leap["leap_s"] + 1e-9                          # no leap longer than leap_s
    for a, b in w[1:-1]:
        assert b - a == pytest.approx(leap["burst_s"])                   # every burst but the last is whole
    return w


@pytest.mark.parametrize("duration,settle,leap,burst", [
    (1800.0, 10.0, 60.0, 1.0),      # a remainder shorter than a leap (1779 s was the end before)
    (600.0, 30.0, 120.0, 1.0),      # the sweep's leap settings (515 s before)
    (100.0, 10.0, 44.5, 1.0),       # a remainder shorter than one burst: the last window runs on
    (60.0, 10.0, 25.0, 2.0),        # leaps that fit exactly
    (5.0, 10.0, 60.0, 1.0),         # shorter than the settle window
])
def test_leap_windows_end_at_the_duration(duration, settle, leap, burst):
    sc = Scenario("t", 4500.0, 5.0, duration, leap={"settle_s": settle, "leap_s": leap, "burst_s": burst})
    _check(sc)


def test_the_committed_scenarios_fly_their_whole_duration():
    cfg = stage_config(load_params())
    for name in ("table3", "sweep"):
        sec = cfg[name]
        leap = sec["leap"]
        sc = Scenario(name, 4500.0, 5.0, float(sec["duration_s"]), leap=dict(leap))
        w = _check(sc)
        assert w[-1][1] == float(sec["duration_s"])
