"""One current vocabulary (issue 11): ``esc_input_current_a`` (the ESC's bus-side input current: flight ESC
telemetry, a stand's supply current) and ``motor_phase_current_a`` (the motor winding current) are different
columns from the simulator's truth through the data set to the controller's input, and a controller is fed the
quantity its model was trained on, checked by value."""
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.control import Observation
from pipeline.control.haarn import HaarnController, TrainingRange
from pipeline.learn.model import (INPUT_QUANTITIES, PAPER_INPUT_COLUMNS, Normaliser, build_haarn, input_quantities,
                            load_haarn, save_haarn)
from pipeline.physics.params import PlantParams
from schemas.dataset import DATASET_INPUTS
from schemas.frames import AlignedFrame
from schemas.streams import STREAM_COLUMNS

NS = 1_000_000_000
P = PlantParams()
T_MISSION = 50 * 9.80665 / 6
CURRENTS = ("esc_input_current_a", "motor_phase_current_a")


def test_every_current_column_is_named_for_its_quantity_and_the_names_are_the_observation_fields():
    """No hand mapping between a data column and the quantity it holds: a current's column name is the
    Observation field the controller reads; no stream, frame or data set column is a bare ``current_a``."""
    cols = {c for cs in STREAM_COLUMNS.values() for c in cs} | set(AlignedFrame.to_schema().columns) | \
        set(DATASET_INPUTS) | set(INPUT_QUANTITIES)
    assert "current_a" not in cols
    for c in INPUT_QUANTITIES:
        if c.endswith("current_a"):
            assert c in CURRENTS and INPUT_QUANTITIES[c] == c
    assert set(CURRENTS) <= set(Observation.__dataclass_fields__)
    assert STREAM_COLUMNS["esc"][2] == "esc_input_current_a" and "battery_current_a" in STREAM_COLUMNS["battery"]
    assert "esc_input_current_a" in STREAM_COLUMNS["stand"] and "esc_input_current_a" in DATASET_INPUTS


def _rows(n, rng, current_column):
    import pandas as pd
    return pd.DataFrame({"alt_fused_m": rng.uniform(0, 5000, n), "amb_temp_c": rng.uniform(-20, 20, n),
                         "pressure_pa": rng.uniform(5e4, 1e5, n), "rh_pct": rng.uniform(10, 90, n),
                         current_column: rng.uniform(5, 80, n), "omega_rpm": rng.uniform(1500, 4000, n),
                         "motor_temp_c": rng.uniform(0, 100, n)})


@pytest.mark.parametrize("trained_on, other", [("esc_input_current_a", "motor_phase_current_a"),
                                               ("motor_phase_current_a", "esc_input_current_a")])
def test_a_controller_is_fed_the_current_its_model_file_was_trained_on(tmp_path, trained_on, other):
    """A model file trained on a data set column carries that column's name; loaded, the controller feeds it
    the Observation value of the same quantity — and not the other current, which differs in value here."""
    cols = tuple(trained_on if c == "esc_input_current_a" else c for c in PAPER_INPUT_COLUMNS)
    train = _rows(400, np.random.default_rng(3), trained_on)
    norm = Normaliser.fit(train.assign(omega_opt_rpm=3000.0, pitch_opt_deg=10.0), 10.0, 80.0, input_columns=cols)
    path = save_haarn(build_haarn(norm, seed=1).eval(), tmp_path / "m.pt")
    model = load_haarn(path)
    assert model.input_columns == cols and model.input_quantities == input_quantities(cols)
    k = cols.index(trained_on)
    assert model.input_quantities[k] == trained_on
    seen = []

    def recording(x):
        seen.append(np.array(x, float)[0])
        return model(x)
    c = HaarnController("h", recording, TrainingRange.from_model(model), P, 80.0, T_MISSION,
                        input_quantities=model.input_quantities)
    values = {"esc_input_current_a": 28.5, "motor_phase_current_a": 47.5}
    o = Observation(t_s=1.0, alt_m=4000.0, vz_mps=0.0, pressure_pa=61640.0, baro_temp_c=16.0, amb_temp_c=10.0,
                    rh_pct=40.0, omega_rpm=3000.0, voltage_v=44.4, motor_temp_c=40.0, thrust_demand_n=T_MISSION,
                    **values)
    c.actuation(o, 0.05)
    assert seen, "the model was not called"
    assert seen[0][k] == values[trained_on] and seen[0][k] != values[other]


def test_a_model_file_from_before_the_rename_loads_with_the_named_column(tmp_path):
    """Files written while the data set called the ESC input current ``current_a`` (and declared it as
    ``esc_input_current_a``) load with the column named for its quantity; a file claiming the phase current
    for that column is refused."""
    cols = PAPER_INPUT_COLUMNS
    train = _rows(200, np.random.default_rng(4), "esc_input_current_a")
    norm = Normaliser.fit(train.assign(omega_opt_rpm=3000.0, pitch_opt_deg=10.0), 10.0, 80.0, input_columns=cols)
    path = save_haarn(build_haarn(norm, seed=1).eval(), tmp_path / "old.pt")
    blob = torch.load(path, weights_only=True)
    old = ["current_a" if c == "esc_input_current_a" else c for c in cols]
    blob["input_columns"], blob["normaliser"]["input_columns"] = list(old), list(old)
    torch.save(blob, path)
    assert load_haarn(path).input_columns == cols
    blob["input_quantities"] = [q.replace("esc_input_current_a", "motor_phase_current_a")
                                for q in blob["input_quantities"]]
    torch.save(blob, path)
    with pytest.raises(ValueError, match="one vocabulary"):
        load_haarn(path)


@pytest.fixture(scope="module")
def sim_flight(tmp_path_factory):
    """A 40 s simulated flight at 4000 m: its MCAP, manifest and truth, through ingest and prepare."""
    from pipeline.config import load_params
    from pipeline.prep.ingest import ingest_campaign
    from pipeline.prep.prepare import load_streams, prepare_campaign
    from pipeline.sim import sensors
    from pipeline.sim.campaigns import FlightCampaign, parse_sim_config
    from pipeline.sim.flight import simulate_flight
    from pipeline.sim.manifests import flight_manifest, write_manifest
    from pipeline.sim.writers import write_mcap

    params = load_params(Path(__file__).parents[1] / "params.yaml")
    cfg = parse_sim_config(params)
    site = {"name": "test-4000", "alt_m": 4000.0, "lat_deg": 33.99, "lon_deg": 107.76}
    spec = FlightCampaign("vocab", site=site, mass_kg=50.0, flights=1, soc_start=(0.74, 0.74), soc_stop=0.62,
                          max_duration_s=40.0)
    plant = P.replace(vehicle={"mass_kg": 50.0})
    res = simulate_flight(spec, 0, cfg, plant, sensors.sensor_specs(cfg.sensors),
                          np.random.SeedSequence([11, 4]), 1_750_000_000 * NS)
    root = tmp_path_factory.mktemp("vocab")
    write_mcap(root / "raw" / f"{res.session}.mcap", res.channels)
    write_manifest(root / "raw", flight_manifest("vocab", "test", site, 50.0, 6))
    ingest_campaign(root / "raw", root / "out", show_progress=False)
    params["campaigns"] = {"vocab": {"kind": "flight", "raw": str(root / "raw")}}
    streams = load_streams(root / "out" / "streams")
    frame = prepare_campaign(streams, params, "vocab")["frame"]
    return res.truth, streams, frame


def test_the_simulated_esc_telemetry_is_the_esc_input_current_and_keeps_that_name_to_the_frame(sim_flight):
    """What the simulator's ESC telemetry reports is the ESC input current (truth ``esc_input_current_a``),
    not the phase current (truth ``motor_phase_current_a``, larger at partial duty): the ESC stream and the
    aligned frame — the data set's input — carry it as ``esc_input_current_a``; the battery its own column."""
    truth, streams, frame = sim_flight
    assert {"esc_input_current_a", "motor_phase_current_a"} <= set(truth.columns) and "current_a" not in truth
    esc = streams["esc"]
    assert "esc_input_current_a" in esc and "current_a" not in esc and "battery_current_a" in streams["battery"]
    t = truth["t_ns"].to_numpy()
    f = frame.dropna(subset=["esc_input_current_a"])
    f = f[(f["t_ns"] > t[0] + 5 * NS) & (f["t_ns"] < t[-1])]
    assert len(f) > 200
    meas = f["esc_input_current_a"].to_numpy(float)
    esc_in = np.interp(f["t_ns"], t, truth["esc_input_current_a"])
    phase = np.interp(f["t_ns"], t, truth["motor_phase_current_a"])
    on = (esc_in > 5.0) & (phase > 5.0)                        # motors driving (not free-wheeling)
    assert on.mean() > 0.8
    meas, esc_in, phase = meas[on], esc_in[on], phase[on]
    assert np.median(phase / esc_in) > 1.2                     # two quantities, far apart at this operating point
    assert abs(np.median(meas / esc_in) - 1.0) < 0.05          # the telemetry: the ESC input current (± its noise)
    assert abs(np.median(meas / phase) - 1.0) > 0.15
