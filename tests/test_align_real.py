"""The clock alignment on real stamp pairs: PX4 topics carry ``timestamp_sample`` (when the sample was taken)
and ``timestamp`` (when it was published), both on the flight computer's clock. The ideal clock model there is
the identity plus a constant delay, so the aligned time may deviate from ``timestamp_sample + constant`` only by
the fit's own error, which the truth-free bound must cover; no clock step and no drift may be found."""
import numpy as np
import pytest

from pipeline.align import AlignParams, fit_clock, stream_verdict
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
        assert v["verdict"] == "ok", (d.name, v)
    assert seen == set(TOPICS)
