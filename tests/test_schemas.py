import numpy as np
import pandas as pd
import pytest

from schemas.dataset import DatasetFrame, LabeledFrame
from schemas.frames import AlignedFrame, FusedFrame
from schemas.report import SchemaValidationError, validate
from schemas.streams import STREAM_COLUMNS, STREAM_MODELS, BaroStream, EscStream


def _baro(n=5):
    return pd.DataFrame({"t_ns": np.arange(n, dtype=np.int64) * 10, "t_sensor_ns": np.arange(n, dtype=np.int64),
                         "session": ["s"] * n, "pressure_pa": np.full(n, 60000.0), "temp_c": np.full(n, 5.0)})


def test_every_stream_has_a_model_with_units_in_descriptions():
    assert set(STREAM_MODELS) == set(STREAM_COLUMNS)
    for name, model in STREAM_MODELS.items():
        cols = model.to_schema().columns
        for c in STREAM_COLUMNS[name]:
            assert c in cols and "[" in (cols[c].description or ""), (name, c)


def test_valid_frame_passes():
    _df, rep = validate(BaroStream, _baro(), "x")
    assert rep.ok


def test_range_failures_are_reported_not_fatal_at_ingest():
    df = _baro()
    df.loc[2, "pressure_pa"] = 5.0
    df.loc[3, "temp_c"] = 500.0
    _df, rep = validate(BaroStream, df, "raw/flight.mcap", fatal_ranges=False)
    assert {f.column for f in rep.ranges} == {"pressure_pa", "temp_c"} and not rep.fatal
    f = next(f for f in rep.ranges if f.column == "pressure_pa")
    assert f.count == 1 and f.examples == [5.0] and f.rows == [2]
    assert "raw/flight.mcap: column 'pressure_pa' fails in_range(10000.0, 120000.0) in 1 row(s) at rows 2" \
        in f.sentence("raw/flight.mcap")
    with pytest.raises(SchemaValidationError):
        validate(BaroStream, df, "x", fatal_ranges=True)


def test_fatal_failures_make_a_readable_error():
    df = _baro()
    df["t_ns"] = [0, 10, 5, 30, 40]          # not sorted
    df = df.drop(columns=["temp_c"])
    df["pressure_pa"] = df["pressure_pa"].astype("float32")
    with pytest.raises(SchemaValidationError) as e:
        validate(BaroStream, df, "interim/x/streams/baro", fatal_ranges=False)
    text = str(e.value)
    assert "interim/x/streams/baro: BaroStream:" in text
    assert "'temp_c' fails column_in_dataframe" in text
    assert "sorted_by_session_then_t_ns" in text and "dtype('float64')" in text
    rep = e.value.report
    assert len(rep.fatal) >= 3 and rep.to_dict()["failures"]


def test_esc_motor_must_be_int():
    df = pd.DataFrame({"t_ns": np.array([1, 2], dtype=np.int64), "t_sensor_ns": np.array([1, 2], dtype=np.int64),
                       "session": ["s", "s"], "motor": [0.0, 1.0], "omega_rpm": [1.0, 2.0],
                       "esc_input_current_a": [1.0, 1.0], "voltage_v": [40.0, 40.0]})
    with pytest.raises(SchemaValidationError, match="motor"):
        validate(EscStream, df, "x", fatal_ranges=False)


def _aligned(n=4, chamber=False):
    d = {"session": ["s"] * n, "t_ns": np.arange(n, dtype=np.int64) * 50_000_000}
    for c in ("pressure_pa",):
        d[c] = np.full(n, 60000.0)
    for c in ("baro_temp_c", "amb_temp_c", "motor_temp_c"):
        d[c] = np.full(n, 20.0)
    d.update(gps_alt_m=np.full(n, 4000.0), hdop=np.full(n, 1.0), fix=np.full(n, 3), sats=np.full(n, 12),
             gps_ok=np.ones(n, bool), rh_pct=np.full(n, np.nan), battery_voltage_v=np.full(n, 48.0),
             battery_current_a=np.full(n, 60.0), soc_pct=np.full(n, 80.0), omega_rpm=np.full(n, 3000.0),
             esc_input_current_a=np.full(n, 10.0), voltage_v=np.full(n, 47.0), pitch_deg=np.full(n, 14.0),
             gap=np.zeros(n, bool))
    if chamber:
        d.update(thrust_n=np.full(n, 100.0), torque_nm=np.full(n, 3.0))
    return pd.DataFrame(d)


def test_frames_are_permissive_where_documented():
    validate(AlignedFrame, _aligned(), "a")                   # ints arrive, rh null in a gap: fine
    validate(AlignedFrame, _aligned(chamber=True), "a")       # optional chamber columns
    df = _aligned()
    df.loc[2, "t_ns"] = df.loc[1, "t_ns"]                      # a duplicated tick is fatal
    with pytest.raises(SchemaValidationError, match="sorted_unique_ticks_per_session"):
        validate(AlignedFrame, df, "a")
    f = _aligned().assign(alt_baro_m=4000.0, alt_fused_m=4000.0, vz_mps=0.0, az_mps2=0.0)
    validate(FusedFrame, f, "f")
    lab = f.assign(thrust_req_n=90.0, omega_opt_rpm=2900.0, pitch_opt_deg=15.0, current_limit_a=30.0,
                   current_safe_a=35.0, label_feasible=True)
    validate(LabeledFrame, lab, "l")


def test_dataset_frame_rejects_nulls_in_inputs():
    n = 3
    d = pd.DataFrame({"alt_fused_m": [4000.0] * n, "amb_temp_c": [0.0] * n, "pressure_pa": [6e4] * n,
                      "rh_pct": [40.0, np.nan, 40.0], "esc_input_current_a": [10.0] * n, "omega_rpm": [3000.0] * n,
                      "motor_temp_c": [50.0] * n, "omega_opt_rpm": [2900.0] * n, "pitch_opt_deg": [15.0] * n,
                      "current_limit_a": [30.0] * n, "current_safe_a": [35.0] * n, "campaign": ["c"] * n,
                      "session": ["s"] * n, "t_ns": np.arange(n, dtype=np.int64)})
    with pytest.raises(SchemaValidationError, match="rh_pct"):
        validate(DatasetFrame, d, "dataset/train")
