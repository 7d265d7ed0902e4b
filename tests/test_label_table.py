"""The rotor table of the label search, built once per vehicle (label_table@<vehicle>, issue 15) and read by every
label@<campaign> of that vehicle: the saved table is the built one array by array, and labels from the loaded table
are bit-identical to labels from a table built in memory. A coarse grid keeps it fast (the claims do not depend on
the resolution)."""
import json

from dataclasses import replace

import numpy as np
import yaml

from pipeline.labels.problem import LabelConfig
from pipeline.labels.run import run_table_stage
from pipeline.labels.search import label_arrays
from pipeline.labels.table import (TABLE_ARRAYS, build_rotor_table, label_table_path, load_rotor_table, save_rotor_table,
                                   stage_table, table_key)
from pipeline.config import Paths
from pipeline.physics.params import PlantParams
from tests.test_labels import CALIBRATED, random_states

TABLE_CFG = LabelConfig(pitch_step_deg=0.5, mach_step=0.01, n_kappa=5, workers=1, audit_samples=0)


def _save_built(tmp_path, params=CALIBRATED, config=TABLE_CFG):
    built = build_rotor_table(params.rotor, config)
    path = save_rotor_table(tmp_path / "t.npz", built, table_key(params.rotor, config))
    return built, path


def test_saved_table_is_the_built_table_array_by_array(tmp_path):
    built, path = _save_built(tmp_path)
    loaded, source = load_rotor_table(path, CALIBRATED.rotor, TABLE_CFG)
    assert source == "file" and loaded.shape == built.shape
    for f in TABLE_ARRAYS:
        a, b = getattr(built, f), getattr(loaded, f)
        assert a.dtype == b.dtype and a.shape == b.shape, f
        assert np.array_equal(a, b, equal_nan=True), f
        assert a.tobytes() == b.tobytes(), f         # bit for bit, not only equal as numbers
    assert not list(tmp_path.glob(".*tmp")), "the atomic write left its temporary file"


def test_labels_from_the_loaded_table_are_bit_identical_to_the_in_memory_table(tmp_path):
    _, path = _save_built(tmp_path)
    loaded, _ = load_rotor_table(path, CALIBRATED.rotor, TABLE_CFG)
    inp = random_states(300, seed=5, thrust_range=(20.0, 260.0))
    want, want_stats = label_arrays(inp, CALIBRATED, TABLE_CFG)            # table built (cached) in memory
    got, got_stats = label_arrays(inp, CALIBRATED, TABLE_CFG, table=loaded)
    assert set(want) == set(got)
    for k in want:
        a, b = np.asarray(want[k]), np.asarray(got[k])
        assert a.dtype == b.dtype, k
        if a.dtype.kind == "f":
            assert a.tobytes() == b.tobytes(), k
        else:
            assert np.array_equal(a, b), k
    assert want_stats == got_stats
    assert np.asarray(want["label_feasible"]).any()    # the comparison covers real labels, not only fallbacks


def test_a_table_of_other_rotor_or_settings_is_not_used(tmp_path):
    _, path = _save_built(tmp_path)
    other_rotor = CALIBRATED.replace(rotor={"cd0": CALIBRATED.rotor.cd0 * 1.01})
    assert load_rotor_table(path, other_rotor.rotor, TABLE_CFG)[0] is None
    finer = replace(TABLE_CFG, mach_step=0.005)
    assert load_rotor_table(path, CALIBRATED.rotor, finer)[0] is None
    # settings the table does not read (the search's, the workers) do not invalidate it
    other_search = replace(TABLE_CFG, exact_iter=5, workers=2, thin_flight=3)
    assert load_rotor_table(path, CALIBRATED.rotor, other_search)[1] == "file"
    assert load_rotor_table(tmp_path / "none.npz", CALIBRATED.rotor, TABLE_CFG) == (None, "none.npz missing")


def test_table_stage_writes_what_the_label_stage_loads(tmp_path):
    """run_table_stage on a vehicle's calibrated JSON writes data/label_tables/<vehicle>.npz; stage_table (what
    label@ calls) loads it for the same plant and builds in-process, saying why, for a vehicle without one."""
    root = tmp_path
    section = {"pitch_step_deg": TABLE_CFG.pitch_step_deg, "mach_step": TABLE_CFG.mach_step,
               "n_kappa": TABLE_CFG.n_kappa, "workers": 1}
    (root / "params.yaml").write_text(yaml.safe_dump({"labels": section}))
    (root / "models" / "vehicles").mkdir(parents=True)
    (root / "models" / "vehicles" / "veh-a.json").write_text(json.dumps({"plant": CALIBRATED.to_dict()}))
    out = run_table_stage("veh-a", root)
    paths = Paths(root)
    assert out["path"] == "data/label_tables/veh-a.npz" and label_table_path(paths, "veh-a").is_file()
    plant = PlantParams.from_dict(CALIBRATED.to_dict())            # as label@ reads it from the same JSON
    config = LabelConfig.from_params(section)
    table, source = stage_table(paths, "veh-a", plant, config)
    assert source == "file"
    built = build_rotor_table(plant.rotor, config)
    assert all(getattr(table, f).tobytes() == getattr(built, f).tobytes() for f in TABLE_ARRAYS)
    _, source_b = stage_table(paths, "veh-b", plant, config)
    assert source_b.startswith("built in the stage") and "veh-b.npz missing" in source_b
