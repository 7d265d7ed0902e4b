"""The clock alignment on real stamp pairs: PX4 topics carry ``timestamp_sample`` (when the sample was taken)
and ``timestamp`` (when it was published), both on the flight computer's clock. The ideal clock model there is
the identity plus a constant delay, so the aligned time may deviate from ``timestamp_sample + constant`` only by
the fit's own error, which the truth-free bound must cover; no clock step and no drift may be found."""
import numpy as np
import pytest

from pipeline.prep.align import AlignParams, fit_clock, stream_verdict
from pipeline.config import real_data_dir

CUBE = real_data_dir() / "px4-ulog" / "pyulog_sample_log_small_REAL_cubeorange_vtol.ulg"
TOPICS = ["actuator_controls_0", "actuator_controls_1", "vehicle_angular_velocity", "vehicle_air_data"]


@pytest.mark.skipif(not CUBE.is_file(), reason=f"real PX4 log not available ({CUBE}; ../shared is not in this checkout)")
def test_real_px4_stamp_pairs_one_clock():
    from pyulog import ULog

    log = ULog(str(CUBE), message_name_filter_list=TOPICS)
    seen = set()
    p = AlignParams()
    for d in log.data_list:
        if d.name not in TOPICS or d.multi_id != 0:
            continue
        seen.add(d.name)
        t_log = d.data["timestamp"].astype(np.int64) * 1000
        t_sensor = d.data["timestamp_sample"].astype(np.int64) * 1000
        fit = fit_clock(t_sensor, t_log, p, floor_ns=0)
        assert fit.n_jumps == 0, d.name
        assert all(abs(sg["drift_ppm"]) < 5.0 for sg in fit.segments), (d.name, fit.segments)
        dev = fit.t_hat_ns - t_sensor
        dev = np.abs(dev - np.median(dev)) / 1e6
        bound = fit.quality["bound_p99_ms"]
        assert np.percentile(dev, 99) <= bound, (d.name, bound)
        v = stream_verdict({"bound_p99_ms": bound, "n": len(t_log), "ambiguous": len(fit.quality["ambiguous"])}, p)
        # PX4's sample stamps jitter by ~1 ms around their grid (or have none): a corrupt stamp of a few ms would
        # pass every check (the independent review's early stamps on these senders were silent), so such a
        # topic is at best degraded and says why; one whose grid is checked to the goal stays ok
        check = fit.quality["stamp_check_ms"]
        if check is not None and check <= p.stamp_check_max_ms and bound <= p.goal_ms:
            assert v["verdict"] == "ok", (d.name, v)
        else:
            assert v["verdict"] in ("degraded", "failed"), (d.name, v)
            assert check is None or check > p.stamp_check_max_ms or bound > p.goal_ms, (d.name, v)
    assert seen == set(TOPICS)


@pytest.mark.skipif(not CUBE.is_file(), reason=f"real PX4 log not available ({CUBE})")
def test_px4_timestamp_sample_is_the_aligned_time(tmp_path):
    """PX4's ``timestamp_sample`` is on the flight computer's own clock: the reader makes it the stream's time
    (one clock), and the alignment leaves it as it is (nothing fitted, no bound, not a verified 0). Mapped as a
    sender clock instead, the fit took the processing delay for a clock offset: the cube orange's baro landed
    14.6 ms from its own sample stamps with verdict ok."""
    from pyulog import ULog

    from pipeline.prep.align import align_stream
    from pipeline.io import load_manifest
    from pipeline.io.ulog import read_ulog
    from tests.test_io_real_logs import _folder

    folder, proposal = _folder(tmp_path, CUBE)
    assert proposal["streams"]["baro"]["sensor_time"] == "timestamp_sample"
    fr = read_ulog(folder / CUBE.name, load_manifest(folder))
    assert "baro" in fr.info["sample_time_on_fc_clock"]
    baro = fr.streams["baro"].frame
    raw = next(d for d in ULog(str(CUBE), message_name_filter_list=["vehicle_air_data"]).data_list if d.multi_id == 0)
    sample_ns = raw.data["timestamp_sample"].astype(np.int64) * 1000
    assert np.array_equal(baro["t_ns"].to_numpy(), np.sort(sample_ns))
    aligned, rep = align_stream(baro, "baro", AlignParams(latency_floor_ms={"default": 3.0}))
    assert np.array_equal(aligned["t_ns"].to_numpy(), np.sort(sample_ns))       # 0 ms from its sample stamps
    assert rep["method"] == ["none"] and rep["alignment_bound_p99_ms"] is None and rep["verdict"] == "unchecked"
    assert any("not fitted" in why for why in rep["verdict_reasons"])


SAMPLE = real_data_dir() / "px4-ulog" / "pyulog_sample.ulg"


def _inject(t_true, seed, early_frac=0.0, early_ms=0.0, noise_ms=0.0):
    """A sender clock (offset, drift), an exponential link above a 3 ms floor, and corrupt stamps on a real log's
    sample instants (the truth): the independent review's injection, reduced to the cases it found silent."""
    g = np.random.default_rng(seed)
    n = len(t_true)
    x = (t_true - t_true[0]).astype(np.float64)
    ts = t_true + np.int64(g.uniform(13, 40) * 1e6) + np.rint(x * g.uniform(13, 40) * 1e-6).astype(np.int64)
    if noise_ms:
        ts += np.rint(g.normal(0, noise_ms * 1e6, n)).astype(np.int64)
    if early_frac:
        ts[g.choice(n, int(early_frac * n), replace=False)] -= int(early_ms * 1e6)
    lat = 3e6 + g.exponential(1.5e6, n) + (g.random(n) < 0.003) * 30e6
    return ts, np.maximum.accumulate(t_true + np.rint(lat).astype(np.int64))


@pytest.mark.skipif(not (SAMPLE.is_file() and CUBE.is_file()), reason="real PX4 logs not available")
@pytest.mark.parametrize("topic,path,early_ms,noise_ms", [("actuator_controls_0", "sample", 5.0, 0.0),
                                                          ("actuator_controls_0", "sample", 30.0, 0.0),
                                                          ("vehicle_air_data", "cube", 30.0, 0.0),
                                                          ("vehicle_air_data", "cube", 0.0, 0.3)])
def test_corrupt_stamps_on_real_sample_timing_are_not_silent(topic, path, early_ms, noise_ms):
    """The review's silent real-sender cases: 2 % of the stamps 5 or 30 ms early on an irregular sender (the
    pyulog sample's actuator_controls_0: its sample instants jitter ~1.4 ms around their grid), and the cube
    orange's 120-message air data with 30 ms outliers or 0.3 ms stamp noise (before: ok with a bound of
    0.006 ms). Each is now flagged (or aligned), on 4 seeds."""
    from pyulog import ULog

    d = next(d for d in ULog(str(SAMPLE if path == "sample" else CUBE), message_name_filter_list=[topic]).data_list
             if d.multi_id == 0)
    t_true = np.unique(d.data["timestamp_sample"].astype(np.int64) * 1000)
    p = AlignParams()
    for seed in range(4):
        ts, tl = _inject(t_true, seed, 0.02 if early_ms else 0.0, early_ms, noise_ms)
        fit = fit_clock(ts, tl, p, floor_ns=3_000_000)
        true_p99 = float(np.percentile(np.abs(fit.t_hat_ns - t_true) / 1e6, 99))
        v = stream_verdict({"bound_p99_ms": fit.quality["bound_p99_ms"], "n": len(ts),
                            "ambiguous": len(fit.quality["ambiguous"])}, p)
        assert not (v["verdict"] == "ok" and true_p99 > 1.0), (seed, true_p99, v)
