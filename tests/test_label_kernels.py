"""The compiled kernels of the label search agree with their numpy references (issue 15)."""
from dataclasses import replace

import numpy as np
import pytest

from pipeline.labels import thermal_limit
from pipeline.labels import refine as label_refine
from pipeline.labels import search as label_search
from pipeline.labels.grid import grid_guide, grid_stage, grid_stage_reference
from pipeline.labels.problem import LabelConfig, LabelInputs
from pipeline.labels.refine import BestPoint, refine, refine_reference
from pipeline.labels.search import label_arrays
from pipeline.labels.table import build_rotor_table, rotor_table
from tests.test_labels import CALIBRATED, CONFIG, random_states


@pytest.fixture(scope="module")
def states():
    return random_states(300, seed=7, thrust_range=(10.0, 280.0))


def test_grid_kernel_equals_the_numpy_reference(states):
    table = rotor_table(CALIBRATED, CONFIG)
    fast = grid_stage(states, CALIBRATED, table, CONFIG)
    ref = grid_stage_reference(states, CALIBRATED, table, CONFIG)
    np.testing.assert_array_equal(np.isinf(fast[1]), np.isinf(ref[1]))
    finite = np.isfinite(ref[1])
    assert finite.any() and (~finite).any()                      # feasible and infeasible points both occur
    np.testing.assert_allclose(fast[1][finite], ref[1][finite], rtol=1e-13, atol=0)
    np.testing.assert_allclose(fast[0], ref[0], rtol=1e-13, atol=0)
    np.testing.assert_array_equal(np.argmin(fast[1], axis=1), np.argmin(ref[1], axis=1))
    for f, r in zip(fast[2:], ref[2:]):
        np.testing.assert_array_equal(f, r)


def test_grid_kernel_under_a_per_sample_current_cap(states):
    table = rotor_table(CALIBRATED, CONFIG)
    capped = LabelInputs(*(getattr(states, f) for f in list(states.__dataclass_fields__)[:-1]),
                         current_cap_a=np.linspace(5.0, 80.0, len(states)))
    fast = grid_stage(capped, CALIBRATED, table, CONFIG)
    ref = grid_stage_reference(capped, CALIBRATED, table, CONFIG)
    np.testing.assert_array_equal(np.isinf(fast[1]), np.isinf(ref[1]))
    assert np.isinf(fast[1]).sum() > np.isinf(grid_stage(states, CALIBRATED, table, CONFIG)[1]).sum()


def test_grid_kernel_reduction_is_the_argmin_of_its_full_arrays(states):
    """The kernel's per-sample reduction (the refinement's guide) is what np.argmin etc. make of the arrays."""
    table = rotor_table(CALIBRATED, CONFIG)
    grid = grid_guide(states, CALIBRATED, table, CONFIG, full=True)
    np.testing.assert_array_equal(grid.best_i, np.argmin(grid.cost_full, axis=1))
    np.testing.assert_array_equal(grid.any_ok, np.isfinite(grid.cost_full).any(axis=1))
    assert grid.any_ok.any() and (~grid.any_ok).any()
    rows = np.arange(len(states))[:, None]
    nbr = np.clip(grid.best_i[:, None] + np.array([-1, 0, 1]), 0, table.shape[0] - 1)
    np.testing.assert_array_equal(grid.omega3, grid.omega_full[rows, nbr])
    assert np.isfinite(grid.slope3).all() and (np.abs(grid.slope3) < 2.0).all()
    reduced = grid_guide(states, CALIBRATED, table, CONFIG)        # without the full arrays
    assert reduced.omega_full is None
    for name in ("best_i", "any_ok", "omega3", "slope3"):
        np.testing.assert_array_equal(getattr(reduced, name), getattr(grid, name))


@pytest.mark.parametrize("capped", [False, True])
def test_refine_kernel_equals_the_numpy_reference(states, capped):
    """The refinement kernel (per sample: the neighbours' exact solves, the parabola vertex, the boundary
    bisection) picks the same exact point as its numpy form, to rounding (the same BEMT kernel underneath)."""
    inp = states
    if capped:
        inp = LabelInputs(*(getattr(states, f) for f in list(states.__dataclass_fields__)[:-1]),
                          current_cap_a=np.linspace(20.0, 80.0, len(states)))
    table = rotor_table(CALIBRATED, CONFIG)
    grid = grid_guide(inp, CALIBRATED, table, CONFIG)
    fast, fast_ok, fast_dw, fast_br = refine(inp, grid, CALIBRATED, table, CONFIG)
    ref, ref_ok, ref_dw, ref_br = refine_reference(inp, grid, CALIBRATED, table, CONFIG)
    np.testing.assert_array_equal(fast_ok, ref_ok)
    np.testing.assert_array_equal(fast.feasible, np.asarray(ref.feasible, bool))
    assert fast_ok.sum() > 50 and (~fast_ok).sum() > 10                  # both regimes
    assert (fast_br > 0).sum() >= (3 if capped else 1)                   # the boundary bisection ran
    for name in BestPoint._fields[:-1]:
        np.testing.assert_allclose(getattr(fast, name), np.asarray(getattr(ref, name), float), rtol=1e-12, atol=0,
                                   err_msg=name)
    np.testing.assert_allclose(fast_dw, ref_dw, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast_br, ref_br, rtol=0, atol=1e-15)


def test_labels_through_the_kernels_equal_the_numpy_reference_path(states, monkeypatch):
    """label_arrays as the stage runs it (both kernels) against the same search with the numpy refinement (the
    former path): the same labels, reasons and statistics, to rounding."""
    inp = states.take(slice(0, 150))
    fast, fast_stats = label_arrays(inp, CALIBRATED, CONFIG)

    def numpy_refine(inp, grid, params, table, config):
        op, ok, domega, bracket = refine_reference(inp, grid, params, table, config)
        return BestPoint(*(np.asarray(getattr(op, f)) for f in BestPoint._fields)), ok, domega, bracket

    monkeypatch.setattr(label_search, "refine", numpy_refine)          # as search.label_arrays calls it
    ref, ref_stats = label_arrays(inp, CALIBRATED, CONFIG)
    assert set(fast) == set(ref) and set(ref["label_reason"]) >= {"ok", "thrust_unreachable"}
    for k, v in ref.items():
        if np.asarray(v).dtype.kind in "fc":
            np.testing.assert_allclose(fast[k], v, rtol=1e-12, atol=0, err_msg=k)
        else:
            np.testing.assert_array_equal(fast[k], v, err_msg=k)
    assert fast_stats.keys() == ref_stats.keys()
    for k, v in ref_stats.items():
        assert fast_stats[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k


@pytest.mark.parametrize("margin", [None, 0.0])
def test_thermal_kernel_equals_the_numpy_reference(states, margin):
    cfg = CONFIG.thermal
    args = (states.omega_rpm, states.motor_temp_c, states.temp_c, states.density_kgm3, states.thrust_req_n,
            CALIBRATED, cfg)
    i_fast, s_fast = thermal_limit.current_limit(*args, margin_c=margin)
    i_ref, s_ref = thermal_limit.current_limit_reference(*args, margin_c=margin)
    np.testing.assert_array_equal(s_fast, s_ref)
    assert set(s_ref) == {thermal_limit.STATE_INTERIOR, thermal_limit.STATE_FLOOR, thermal_limit.STATE_CAP}
    # the kernel writes each sub-step as the affine map it is: the same bisection to its tolerance
    assert np.abs(i_fast - i_ref).max() <= cfg.tol_a


def test_thermal_labels_prepare_the_inputs_once_for_both_margins(states, monkeypatch):
    """I_limit and I_safe of a batch: one :func:`thermal_limit.current_limits` call (R_th from the downwash once),
    equal bit for bit to the two single-margin limits."""
    from pipeline.labels.thermal import thermal_labels

    calls = []
    real = thermal_limit.sample_thermal_resistance
    monkeypatch.setattr(thermal_limit, "sample_thermal_resistance", lambda *a: calls.append(1) or real(*a))
    i_lim, state, i_safe = thermal_labels(states, CALIBRATED, CONFIG)
    assert len(calls) == 1
    monkeypatch.undo()
    args = (states.omega_rpm, states.motor_temp_c, states.temp_c, states.density_kgm3, states.thrust_req_n,
            CALIBRATED, CONFIG.thermal)
    want_lim, want_state = thermal_limit.current_limit(*args)
    want_safe, _ = thermal_limit.current_limit(*args, margin_c=0.0)
    np.testing.assert_array_equal(i_lim, want_lim)
    np.testing.assert_array_equal(state, want_state)
    np.testing.assert_array_equal(i_safe, want_safe)
    assert (i_safe > i_lim).any()          # two different limits, not one computed twice


def test_converged_thrust_solve_is_within_the_audit_tolerance_of_a_tight_one(states, monkeypatch):
    """The thrust solve stops at |T/T_req - 1| <= 1e-5; solving to 1e-12 changes the labels by far less than
    the audit's 0.1 % gap and the grid's 0.1 deg step."""
    inp = states.take(slice(0, 120))
    out, stats = label_arrays(inp, CALIBRATED, CONFIG)
    tight_cfg = replace(CONFIG, exact_iter=8)
    monkeypatch.setattr(label_refine, "EXACT_THRUST_RTOL", 1e-12)   # read by the refinement kernel's caller
    ref, ref_stats = label_arrays(inp, CALIBRATED, tight_cfg)
    np.testing.assert_array_equal(out["label_feasible"], ref["label_feasible"])
    np.testing.assert_array_equal(out["label_reason"], ref["label_reason"])
    ok = ref["label_feasible"]
    assert ok.sum() > 50
    rel = np.abs(out["ete_opt_g_per_w"][ok] / ref["ete_opt_g_per_w"][ok] - 1.0)
    assert rel.max() < 2e-5                                   # 0.002 %: the audit bound is 0.1 %
    assert np.abs(out["pitch_opt_deg"][ok] - ref["pitch_opt_deg"][ok]).max() < CONFIG.pitch_step_deg
    thrust = np.abs(out["thrust_opt_n"][ok] / inp.thrust_req_n[ok] - 1.0)
    assert thrust.max() <= 1.01e-5 and ref_stats["domega_rpm"] < stats["domega_rpm"] <= 0.1


def test_rotor_table_does_not_depend_on_the_thread_count():
    cfg = LabelConfig(pitch_step_deg=2.0, mach_step=0.02, n_kappa=3)
    one = build_rotor_table(CALIBRATED.rotor, cfg, threads=1)
    two = build_rotor_table(CALIBRATED.rotor, cfg, threads=2)
    for name in ("pitch_deg", "mach", "log_kappa", "ct", "cp", "alpha_75_deg"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name))
