"""prepare's resampling is linear in the campaign's length: ``resample_by_session`` (one session at a time) gives
exactly the campaign-level ``session_grids`` + ``resample_stream`` result, which selects each session with a mask
over all rows (sessions x rows)."""
import numpy as np
import pandas as pd

from pipeline.prep.prepare import clean_and_align, merged_params, resample_by_session
from pipeline.prep.resample import STREAM_COLUMNS, resample_stream, session_grids
from tests.test_prepare_fuse import PARAMS, synth_flight


def _campaign_level(usable, rp):
    grids = session_grids(usable, rp)
    frame = pd.concat([pd.DataFrame({"session": s, "t_ns": t}) for s, t in grids.items()], ignore_index=True)
    for name in sorted(usable):
        res = resample_stream(usable[name], name, grids, rp)
        for c in res.columns:
            if c not in ("session", "t_ns"):
                frame[c] = res[c].to_numpy()
    return grids, frame


def test_by_session_equals_campaign_level_including_a_session_without_a_required_stream():
    parts = [synth_flight(seed=k, duration_s=90.0, session=f"flight_{k:03d}")[0] for k in range(3)]
    streams = {name: pd.concat([p[name] for p in parts if name in p], ignore_index=True) for name in parts[0]}
    params = {**PARAMS, "align": {**PARAMS["align"], "required_streams": ["baro", "gps"]}}
    ap, rp, fp = merged_params(params, "synth")
    aligned, _, _ = clean_and_align(streams, "synth", ap, fp)
    usable = {k: v for k, v in aligned.items() if k in STREAM_COLUMNS and len(v)}
    assert rp.required_streams == ("baro", "gps") or list(rp.required_streams) == ["baro", "gps"]
    # flight_001 loses its baro rows: the campaign-level rule gives it an empty grid (a required stream is absent)
    usable["baro"] = usable["baro"][usable["baro"]["session"] != "flight_001"].reset_index(drop=True)
    # and a session only a non-grid stream has is not on the grid
    extra = usable["ambient"].iloc[:5].assign(session="flight_999")
    usable["ambient"] = pd.concat([usable["ambient"], extra], ignore_index=True)
    want_grids, want = _campaign_level(usable, rp)
    grids, got = resample_by_session(usable, rp)
    assert list(grids) == list(want_grids) == ["flight_000", "flight_001", "flight_002"]
    assert len(grids["flight_001"]) == 0 and len(grids["flight_000"]) > 1000
    for k in want_grids:
        assert np.array_equal(grids[k], want_grids[k])
    pd.testing.assert_frame_equal(got, want, check_exact=True)
    assert got["pressure_pa"].notna().any() and set(got["session"]) == {"flight_000", "flight_002"}


def test_by_session_of_no_stream_is_an_empty_frame():
    _, rp, _ = merged_params(PARAMS, "synth")
    grids, frame = resample_by_session({}, rp)
    assert grids == {} and len(frame) == 0 and list(frame.columns) == ["session", "t_ns"]
