"""How the alignment is reported (issue 14): a stream with nothing fitted is not shown as a verified 0 ms, the
counts are per stream (six motors on one bus share one fit), and a cross-check whose best lag sits at the
search edge says it found no peak."""
import numpy as np
import pandas as pd

from pipeline.prep.align import AlignParams, align_stream
from pipeline.reports.quality import _md_alignment, _md_cross_check, alignment_bound_metrics
from pipeline.sim.clocks import ClockFaults, ClockSpec, sample_instants

NS = 1_000_000_000


def _reports():
    rng = np.random.default_rng(2)
    s = sample_instants(0, 120 * NS, 50.0, ClockSpec().draw(rng), rng,
                        ClockFaults.from_dict({"steps_ms": [[60, 3.0]], "early_outliers": 10}),
                        np.random.default_rng(3))
    esc = pd.concat([pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": "f",
                                   "motor": m, "esc_input_current_a": 1.0}) for m in range(6)], ignore_index=True)
    t = np.arange(0, 60 * NS, NS // 10)
    stand = pd.DataFrame({"t_ns": t, "t_sensor_ns": t, "session": "f", "thrust_n": 1.0})
    p = AlignParams(latency_floor_ms={"default": 2.0})
    return {"esc": align_stream(esc, "esc", p)[1], "stand": align_stream(stand, "stand", p)[1]}


def test_counts_are_per_stream_and_unfitted_streams_have_no_bound():
    rep = _reports()
    esc, stand = rep["esc"], rep["stand"]
    assert esc["fits"] == 1                                    # six motors, one shared fit
    assert esc["jumps"] == 1 and esc["outliers_early"] == 10   # not 6 and 60
    assert all(c["jumps"] == 1 for c in esc["channels"].values())
    assert stand["method"] == ["none"] and stand["alignment_bound_p99_ms"] is None and stand["verdict"] == "unchecked"
    assert alignment_bound_metrics(rep) == {"esc": esc["alignment_bound_p99_ms"], "stand": None}
    # an alignment.json written before (bound 0.0 for an unfitted stream) is still shown as not fitted
    assert alignment_bound_metrics({"stand": {**stand, "alignment_bound_p99_ms": 0.0}}) == {"stand": None}
    md = "\n".join(_md_alignment({}, {"alignment": rep, "alignment_verdict": {"verdict": "ok", "goal_ms": 1.0}}))
    row = {line.split("|")[1].strip(): line for line in md.splitlines() if line.startswith("| ")}
    assert "n/a (not fitted)" in row["stand"] and "0.000" not in row["stand"].split("|")[3]
    cells = [c.strip() for c in row["esc"].split("|")]
    assert cells[6] == "1" and cells[7].startswith("10/0")   # steps, outliers early/late: per stream


def test_cross_check_at_the_search_edge_says_no_peak():
    edge = {"relative_latency_ms": -120.0, "resolution_ms": 68.0, "correlation": 0.05, "peak_at_search_edge": True,
            "disagreement": False}
    line = _md_cross_check("baro~gps", edge)
    assert "no peak" in line and "relative latency -120" not in line
    inside = {**edge, "relative_latency_ms": 4.2, "peak_at_search_edge": False}
    line = _md_cross_check("esc~battery", inside)
    assert "no peak" not in line and "relative latency 4.20 ms" in line
    tick = {"relative_latency_ms": 21.8, "resolution_ms": 3.0, "peak_at_search_edge": False, "disagreement": True,
            "method": "tick-interval prediction"}
    assert "tick-interval prediction" in _md_cross_check("battery~command", tick)


def test_a_failed_stream_names_its_file_channel_and_time():
    """The review: "alignment of gps failed: p99 error bound 4.39 ms > 3 ms" named neither the file nor the time.
    The campaign verdict's message for a stream that is not ok is one sentence with the stream's file, the
    stamp column, the channel and the log-time span whose messages are bounded above the goal."""
    from pipeline.prep.prepare import alignment_verdict

    rng = np.random.default_rng(4)
    s = sample_instants(0, 120 * NS, 10.0, ClockSpec().draw(rng), rng,
                        ClockFaults.from_dict({"stamp_noise_ms": 2.0}), np.random.default_rng(5))
    gps = pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": "f1", "alt_m": 1.0})
    _, rep = align_stream(gps, "gps", AlignParams(latency_floor_ms={"default": 3.0}))
    assert rep["verdict"] == "failed"
    msg = alignment_verdict({"gps": rep}, AlignParams(), "flight_x")["messages"]["gps"]
    assert "data/interim/flight_x/streams/gps.parquet" in msg and "'gps'" in msg and "channel f1" in msg
    assert "t_sensor_ns" in msg and "at log time t_ns" in msg and "failed" in msg and "> 3 ms" in msg
    assert msg.count("\n") == 0
