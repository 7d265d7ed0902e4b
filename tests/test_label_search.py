"""The label search's building blocks, exactly, and its optimum against independent references.

Fast on purpose (a coarse table where the claim does not depend on the grid): it is also the test selection
of the label search's mutation run (``make mutation``)."""
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from pipeline.labels import audit as label_audit
from pipeline.labels.audit import continuous_best_power, optimality_gaps
from pipeline.labels.frame import thrust_required
from pipeline.labels.grid import electrical_cost, grid_stage, max_thrust_pair
from pipeline.labels.problem import LabelConfig, LabelError, LabelInputs
from pipeline.labels.refine import better, exact_solve, merge
from pipeline.labels.search import label_arrays
from pipeline.labels.table import RotorTable, air_weights, build_rotor_table, kappa_of, rotor_table, table_lookup
from pipeline.physics import plant
from tests.test_labels import CALIBRATED, CONFIG, random_states

from pipeline.physics import rotor as rotor_mod

COARSE = LabelConfig(pitch_step_deg=1.0, mach_step=0.02, n_kappa=4)

# The continuous optimizer is the slow, fixed reference of the optimality audits (~10 s of this file's 13 s):
# it calls only the rotor and plant models, never the search, so its value for one sample's inputs and cap is
# memoised per process. A mutation run computes it once before forking its mutants instead of once per mutant;
# what each test asserts is unchanged.
_REFERENCE: dict = {}
_continuous_best_power = continuous_best_power


@pytest.fixture(autouse=True)
def _memo_reference(monkeypatch):
    def memo(k, inp, params, n_starts=6, current_cap_a=np.inf):
        key = (int(k), id(params), int(n_starts), float(current_cap_a),
               *(float(np.asarray(getattr(inp, f))[k]) for f in ("thrust_req_n", "density_kgm3", "temp_c",
                                                                  "motor_temp_c", "bus_voltage_v")))
        if key not in _REFERENCE:
            _REFERENCE[key] = _continuous_best_power(k, inp, params, n_starts=n_starts, current_cap_a=current_cap_a)
        return _REFERENCE[key]
    monkeypatch.setattr(label_audit, "continuous_best_power", memo)


def test_kappa_of_is_rho_a_c_over_mu():
    from pipeline.physics import atmosphere as atm
    for rho, tc, c in ((1.2, 15.0, 0.05), (0.6, -20.0, 0.07)):
        tk = tc + 273.15
        want = rho * atm.speed_of_sound(tk) * c / atm.dynamic_viscosity(tk)
        assert kappa_of(rho, tc, c) == pytest.approx(want, rel=1e-14)
    assert kappa_of([1.0, 2.0], [0.0, 0.0], 0.1)[1] == pytest.approx(2 * kappa_of(1.0, 0.0, 0.1))


def test_rotor_table_axes_and_nodes_are_the_rotor_model():
    p = CALIBRATED.rotor
    t = build_rotor_table(p, COARSE)
    n_p, n_m, n_k = t.shape
    assert t.pitch_deg[0] == pytest.approx(p.pitch_min_deg) and t.pitch_deg[-1] == pytest.approx(p.pitch_max_deg)
    assert np.allclose(np.diff(t.pitch_deg), 1.0)
    assert t.mach[0] == pytest.approx(COARSE.mach_min) and np.allclose(np.diff(t.mach), 0.02)
    assert t.mach[-1] >= p.tip_mach_max + 0.02 - 0.02 - 1e-9 and t.mach[-1] <= p.tip_mach_max + 0.02 + 1e-9
    corners = kappa_of(np.array([0.45, 0.45, 1.45, 1.45]), np.array([-40.0, 50.0, -40.0, 50.0]), p.chord_m)
    assert n_k == 4 and t.log_kappa[0] == pytest.approx(np.log(corners.min()))
    assert t.log_kappa[-1] == pytest.approx(np.log(corners.max()))
    assert len(t.ct) == len(t.cp) == len(t.alpha_75_deg) == n_p * n_m * n_k
    from pipeline.physics import atmosphere as atm
    tk = 288.15
    a, mu = float(atm.speed_of_sound(tk)), float(atm.dynamic_viscosity(tk))
    for (i, j, k) in ((0, 0, 0), (n_p - 1, n_m - 1, n_k - 1), (3, 7, 2)):
        omega = t.mach[j] * a / p.radius_m * 30.0 / np.pi
        rho = np.exp(t.log_kappa[k]) * mu / (a * p.chord_m)
        loads = rotor_mod.rotor_loads(np.array([omega]), t.pitch_deg[i], np.array([rho]), 15.0, p)
        flat = (i * n_m + j) * n_k + k
        assert t.ct[flat] == pytest.approx(float(loads.ct[0]), rel=1e-12)
        assert t.cp[flat] == pytest.approx(float(loads.cp[0]), rel=1e-12)
        assert t.alpha_75_deg[flat] == pytest.approx(float(loads.alpha_75_deg[0]), rel=1e-12)
    # the cached table is keyed on the rotor and the search grid only
    assert rotor_table(CALIBRATED, COARSE) is rotor_table(CALIBRATED, replace(COARSE, chunk=7))


def test_table_lookup_is_bilinear():
    t = build_rotor_table(CALIBRATED.rotor, COARSE)
    n_p, n_m, n_k = t.shape
    row = np.array([[2]])
    k_idx = np.array([[1]])
    node = lambda arr, j, k: arr[(2 * n_m + j) * n_k + k]
    for arr in (t.ct, t.cp):
        (v,) = table_lookup(t, row, np.array([[t.mach[5]]]), k_idx, np.array([[0.0]]), (arr,))
        assert v[0, 0] == pytest.approx(node(arr, 5, 1), rel=1e-12)
        (v,) = table_lookup(t, row, np.array([[t.mach[5]]]), k_idx, np.array([[1.0]]), (arr,))
        assert v[0, 0] == pytest.approx(node(arr, 5, 2), rel=1e-12)
        mid_m = 0.5 * (t.mach[5] + t.mach[6])
        (v,) = table_lookup(t, row, np.array([[mid_m]]), k_idx, np.array([[0.5]]), (arr,))
        want = 0.25 * (node(arr, 5, 1) + node(arr, 5, 2) + node(arr, 6, 1) + node(arr, 6, 2))
        assert v[0, 0] == pytest.approx(want, rel=1e-10)
        (v,) = table_lookup(t, row, np.array([[t.mach[5] + 0.25 * 0.02]]), k_idx, np.array([[0.0]]), (arr,))
        assert v[0, 0] == pytest.approx(0.75 * node(arr, 5, 1) + 0.25 * node(arr, 6, 1), rel=1e-10)
    # beyond the last Mach node: linear extrapolation from the last cell, never an index error
    (v,) = table_lookup(t, row, np.array([[t.mach[-1]]]), k_idx, np.array([[0.0]]), (t.ct,))
    assert v[0, 0] == pytest.approx(node(t.ct, n_m - 1, 1), rel=1e-10)


def _op(**kw):
    base = {f: np.array([np.nan, np.nan]) for f in plant.OperatingPoint._fields}
    base.update({k: np.asarray(v) for k, v in kw.items()})
    return plant.OperatingPoint(**base)


def test_better_and_merge_semantics():
    treq = np.array([100.0, 100.0])
    new = _op(thrust_n=[100.4, 100.6], feasible=[True, True], p_elec_w=[500.0, 400.0])
    assert better(new, None, treq, 0.005).tolist() == [True, False]          # 0.5 % on thrust
    best = _op(thrust_n=[100.0, 100.0], feasible=[True, True], p_elec_w=[450.0, 300.0])
    cheap = _op(thrust_n=[100.0, 100.0], feasible=[True, True], p_elec_w=[449.0, 301.0])
    assert better(cheap, best, treq, 0.005).tolist() == [True, False]
    assert better(best, best, treq, 0.005).tolist() == [False, False]         # not strictly cheaper
    infeasible_best = _op(thrust_n=[100.0, 90.0], feasible=[False, True], p_elec_w=[1.0, 1.0])
    assert better(cheap, infeasible_best, treq, 0.005).tolist() == [True, True]
    nan_cost = _op(thrust_n=[100.0, 100.0], feasible=[True, True], p_elec_w=[np.nan, 1.0])
    assert better(nan_cost, None, treq, 0.005).tolist() == [False, True]
    m = merge(np.array([True, False]), cheap, best)
    assert m.p_elec_w.tolist() == [449.0, 300.0] and type(m) is plant.OperatingPoint


def test_electrical_cost_masks_each_limit():
    p = CALIBRATED
    inp = LabelInputs(np.array([100.0]), np.array([1.0]), np.array([15.0]), np.array([40.0]),
                      np.array([48.0]), np.array([2500.0]))
    om, tq = np.array([[2500.0]]), np.array([[3.0]])
    mach, alpha, pitch = np.array([[0.4]]), np.array([[8.0]]), np.array([[12.0]])
    cost, ok = electrical_cost(om, tq, mach, alpha, pitch, inp, p, 1)
    assert ok.all() and np.isfinite(cost).all() and cost[0, 0] > 2500 * np.pi / 30 * 3.0   # above shaft power
    from pipeline.physics import esc as esc_mod, motor as motor_mod
    mpt = motor_mod.motor_point(om, tq, np.array([[40.0]]), p.motor)
    assert cost[0, 0] == pytest.approx(float(esc_mod.esc_point(mpt.current_a, mpt.voltage_v, p.esc,
                                                               bus_voltage_v=np.array([[48.0]])).p_in_w[0, 0]))
    checks = [dict(mach=np.array([[p.rotor.tip_mach_max + 0.01]])),
              dict(alpha=np.array([[p.rotor.alpha_stall_deg + 0.1]])),
              dict(pitch=np.array([[p.rotor.pitch_min_deg - 0.1]])), dict(pitch=np.array([[p.rotor.pitch_max_deg + 0.1]])),
              dict(tq=np.array([[40.0]])),                                       # current over the limit
              dict(om=np.array([[9000.0]]))]                                     # voltage over max duty
    for c in checks:
        args = dict(om=om, tq=tq, mach=mach, alpha=alpha, pitch=pitch)
        args.update(c)
        _, ok = electrical_cost(args["om"], args["tq"], args["mach"], args["alpha"], args["pitch"], inp, p, 1)
        assert not ok.any(), c
    edge = dict(mach=np.array([[p.rotor.tip_mach_max]]), alpha=np.array([[p.rotor.alpha_stall_deg]]),
                pitch=np.array([[p.rotor.pitch_max_deg]]))
    _, ok = electrical_cost(om, tq, edge["mach"], edge["alpha"], edge["pitch"], inp, p, 1)
    assert ok.all()                                                              # limits are inclusive


@pytest.mark.slow
def test_search_matches_brute_force_on_the_exact_plant():
    """At a few states, the label's power is within 0.02 % of a dense exact sweep over (pitch, omega)."""
    inp = random_states(6, seed=5, thrust_range=(40.0, 150.0))
    out, stats = label_arrays(inp, CALIBRATED, CONFIG)
    assert set(stats) == {"domega_rpm", "bracket_deg", "grid_unreachable", "thermal_bound", "thermal_conflict"}
    from scipy import optimize
    checked = 0
    for k in range(len(inp)):
        # the brute force is unconstrained: labels the thermal current limit bound are audited elsewhere
        if not out["label_feasible"][k] or out["label_reason"][k] != "ok":
            continue
        checked += 1
        best = np.inf
        for d in np.arange(CALIBRATED.rotor.pitch_min_deg, CALIBRATED.rotor.pitch_max_deg + 1e-9, 0.05):
            f = lambda w: float(rotor_mod.rotor_loads(w, d, inp.density_kgm3[k], inp.temp_c[k],
                                                      CALIBRATED.rotor).thrust_n) - inp.thrust_req_n[k]
            if f(12000.0) < 0:
                continue
            w = optimize.brentq(f, 100.0, 12000.0, xtol=1e-9)
            op = plant.steady_state(w, d, inp.density_kgm3[k], inp.temp_c[k], inp.motor_temp_c[k],
                                    inp.bus_voltage_v[k], CALIBRATED)
            if op.feasible:
                best = min(best, float(op.p_elec_w))
        assert out["p_elec_opt_w"][k] <= best * (1 + 2e-4), (k, out["p_elec_opt_w"][k], best)
        assert out["label_reason"][k] == "ok"
    assert checked >= 3, checked
    empty, st0 = label_arrays(inp.take(slice(0, 0)), CALIBRATED, CONFIG)
    assert st0 == {"domega_rpm": 0.0, "bracket_deg": 0.0} and all(len(v) == 0 for v in empty.values())


def test_thrust_required_chamber_and_flight():
    df = pd.DataFrame({"thrust_n": [10.0, 20.0]})
    assert thrust_required(df, "chamber", None, CALIBRATED, "w").tolist() == [10.0, 20.0]
    with pytest.raises(LabelError, match=r"w: column\(s\) \['thrust_n'\] missing"):
        thrust_required(pd.DataFrame({"x": [1]}), "chamber", None, CALIBRATED, "w")
    f = pd.DataFrame({"az_mps2": [0.0, 1.0], "pressure_pa": 101325.0, "amb_temp_c": 15.0, "rh_pct": [np.nan, 0.0]})
    from pipeline.physics import vehicle
    t = thrust_required(f, "flight", 40.0, CALIBRATED, "w")
    assert t[0] == pytest.approx(vehicle.thrust_required_per_rotor_n(40.0, 0.0, 0.0, CALIBRATED.vehicle))
    assert t[1] == pytest.approx(vehicle.thrust_required_per_rotor_n(40.0, 1.0, 0.0, CALIBRATED.vehicle))
    f2 = f.assign(vz_mps=[-3.0, 0.0])
    assert thrust_required(f2, "flight", 40.0, CALIBRATED, "w")[0] != pytest.approx(t[0])
    for bad in (None, 0.0, -1.0, float("nan")):
        with pytest.raises(LabelError, match="vehicle.mass_kg"):
            thrust_required(f, "flight", bad, CALIBRATED, "w")


def test_optimal_against_a_continuous_optimizer_small():
    inp = random_states(16, seed=21, thrust_range=(30.0, 240.0))
    out, _ = label_arrays(inp, CALIBRATED, CONFIG)
    audit = optimality_gaps(inp, out, CALIBRATED, range(len(inp)))
    # The optimizer beats no label by more than 1e-4 % (measured: at most 1.2e-5 %, and the optimizer's own
    # noise is of that order: it is beaten by up to 8e-5 %). The best grid pitch alone, without the exact
    # refinement (neighbours, parabola vertex, boundary bisection), is off by up to 9.5e-4 % on these samples
    # (test_refinement_is_what_closes_the_gap), so this bound checks the refinement, not just the grid.
    assert len(audit["gaps_pct"]) >= 8 and max(audit["gaps_pct"]) <= 1e-4
    assert audit["infeasible_disagreements"] == 0
    op = plant.steady_state(out["omega_opt_rpm"], out["pitch_opt_deg"], inp.density_kgm3, inp.temp_c,
                            inp.motor_temp_c, inp.bus_voltage_v, CALIBRATED)
    ok = out["label_feasible"]
    assert np.allclose(op.p_elec_w, out["p_elec_opt_w"], rtol=1e-12) and op.feasible.all()
    assert (np.abs(op.thrust_n[ok] / inp.thrust_req_n[ok] - 1) <= CONFIG.thrust_tol_frac).all()
    assert (out["thrust_opt_n"][~ok] < inp.thrust_req_n[~ok]).all()
    assert set(out["label_reason"][~ok]) <= {"thrust_unreachable"} and np.isin(out["label_reason"][ok], ["ok", "thermal_bound", "thermal_conflict"]).all()


def test_refinement_is_what_closes_the_gap():
    """The grid stage alone (best grid pitch, exact thrust there) costs measurably more than the label."""
    inp = random_states(16, seed=21, thrust_range=(30.0, 240.0))
    table = rotor_table(CALIBRATED, CONFIG)
    om, cost, _k, _w, _a = grid_stage(inp, CALIBRATED, table, CONFIG)
    bi = np.argmin(cost, axis=1)
    op, _ = exact_solve(inp.thrust_req_n, table.pitch_deg[bi], om[np.arange(len(inp)), bi], inp,
                        CALIBRATED, CONFIG.exact_iter)
    out, _ = label_arrays(inp, CALIBRATED, CONFIG)
    # unconstrained labels only: a label the thermal limit bound costs more than the free grid optimum
    ok = out["label_feasible"] & (out["label_reason"] == "ok")
    excess = op.p_elec_w[ok] / out["p_elec_opt_w"][ok] - 1.0
    assert (excess >= -1e-12).all()                  # the refinement never ends worse than its start
    assert excess.max() > 1e-6                       # and it matters at the 1e-4 % bound above


# ----------------------------------------------------------------------------------------- values of the search
# The references below are independent of the search: the exact plant (``plant.steady_state``) evaluated on the
# search's own 0.1° collective grid, ω bisected on the plant's feasibility mask (monotone in speed at fixed
# pitch) or solved exactly for the requested thrust. Six environments 0-5500 m, no thermal cap (``inf``).
_ENV = random_states(6, seed=3)
_INF = np.full(6, np.inf)
_PITCH = np.round(np.arange(CALIBRATED.rotor.pitch_min_deg, CALIBRATED.rotor.pitch_max_deg + 1e-9,
                            CONFIG.pitch_step_deg), 9)


def _inputs(thrust, env=_ENV, cap=_INF, motor_temp=None):
    return LabelInputs(np.asarray(thrust, float), env.density_kgm3, env.temp_c,
                       env.motor_temp_c if motor_temp is None else motor_temp, env.bus_voltage_v,
                       env.omega_rpm, current_cap_a=cap)


def _plant(inp, omega, pitch, k=slice(None)):
    col = lambda a: np.asarray(a)[k][:, None]
    return plant.steady_state(omega, pitch, col(inp.density_kgm3), col(inp.temp_c), col(inp.motor_temp_c),
                              col(inp.bus_voltage_v), CALIBRATED)


@pytest.fixture(scope="module")
def capability():
    """Per environment, the largest thrust of any feasible exact point on the search's collective grid."""
    inp = _inputs(np.full(6, 1.0))
    lo = np.full((6, len(_PITCH)), 100.0)
    hi = np.full((6, len(_PITCH)), 12000.0)
    pitch = np.broadcast_to(_PITCH, lo.shape)
    ok_lo = np.asarray(_plant(inp, lo, pitch).feasible, bool)
    for _ in range(44):
        mid = 0.5 * (lo + hi)
        ok = np.asarray(_plant(inp, mid, pitch).feasible, bool)
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    thrust = np.where(ok_lo, np.asarray(_plant(inp, lo, pitch).thrust_n, float), -np.inf)
    return thrust.max(axis=1)


def test_unreachable_thrust_gets_the_max_thrust_pair(capability):
    """A request beyond the rotor: the label is the feasible pair of (nearly) largest thrust, flagged.

    The search backs the table's speed off in steps of 0.5 % until the exact plant accepts it, and thrust goes
    as ω², so it may lose at most one step, 1 - 0.995² = 0.9975 % of thrust, against the exact capability."""
    inp = _inputs(np.full(6, 1000.0), cap=None)       # the thermal wrapper: nothing feasible, nothing to cap
    out, stats = label_arrays(inp, CALIBRATED, CONFIG)
    assert not out["label_feasible"].any() and set(out["label_reason"]) == {"thrust_unreachable"}
    assert stats == {"domega_rpm": 0.0, "bracket_deg": 0.0, "grid_unreachable": 6, "thermal_bound": 0,
                     "thermal_conflict": 0}
    op = plant.steady_state(out["omega_opt_rpm"], out["pitch_opt_deg"], inp.density_kgm3, inp.temp_c,
                            inp.motor_temp_c, inp.bus_voltage_v, CALIBRATED)
    assert op.feasible.all()
    for f in ("thrust_n", "p_elec_w", "current_a"):
        want = np.asarray(getattr(op, f), float)
        got = out[{"thrust_n": "thrust_opt_n", "p_elec_w": "p_elec_opt_w", "current_a": "motor_phase_current_opt_a"}[f]]
        assert np.allclose(got, want, rtol=1e-12), f
    assert np.isin(np.round(out["pitch_opt_deg"], 9), _PITCH).all()          # a grid pitch
    t = out["thrust_opt_n"]
    assert (t <= capability * (1 + 1e-9)).all(), t / capability
    assert (t >= capability * 0.995 ** 2).all(), t / capability
    assert out["ete_opt_g_per_w"] == pytest.approx(t / 9.80665 * 1000.0 / out["p_elec_opt_w"], rel=1e-12)
    # the thrust the label asked for is kept, the thermal limit columns are the thermal model's
    assert (out["thrust_req_n"] == 1000.0).all()
    from pipeline.labels.thermal_limit import current_limit
    i_lim, state = current_limit(inp.omega_rpm, inp.motor_temp_c, inp.temp_c, inp.density_kgm3, inp.thrust_req_n,
                                 CALIBRATED, CONFIG.thermal)
    assert np.array_equal(out["current_limit_a"], i_lim) and np.array_equal(out["current_limit_state"], state)
    i_safe, _ = current_limit(inp.omega_rpm, inp.motor_temp_c, inp.temp_c, inp.density_kgm3, inp.thrust_req_n,
                              CALIBRATED, CONFIG.thermal, margin_c=0.0)
    assert np.array_equal(out["current_safe_a"], i_safe) and (i_safe >= i_lim).all()
    assert np.array_equal(out["density_kgm3"], inp.density_kgm3)
    # just beyond the capability (0.2 %): still "thrust_unreachable", never "search_missed" — the max-thrust pair
    # (>= 99.4 % of the capability) is below T_req·(1 + thrust_tol_frac), so the search missed nothing
    near, _ = label_arrays(_inputs(capability * 1.002), CALIBRATED, CONFIG)
    assert not near["label_feasible"].any() and set(near["label_reason"]) == {"thrust_unreachable"}


def _grid_optimum(inp):
    """Least exact bus power over the 0.1° grid (ω solved for T_req to 1e-12), and its pitch."""
    pitch = np.broadcast_to(_PITCH, (len(inp), len(_PITCH)))
    treq = inp.thrust_req_n[:, None]
    om = np.full(pitch.shape, 3000.0)
    rho, tc = inp.density_kgm3[:, None], inp.temp_c[:, None]
    for _ in range(40):
        t = rotor_mod.rotor_loads(om, pitch, rho, tc, CALIBRATED.rotor).thrust_n
        om = om * np.sqrt(np.clip(treq / np.maximum(t, 1e-9), 0.25, 4.0))
    op = _plant(inp, om, pitch)
    on = np.abs(np.asarray(op.thrust_n) / treq - 1.0) < 1e-9
    cost = np.where(np.asarray(op.feasible, bool) & on, np.asarray(op.p_elec_w, float), np.inf)
    j = np.argmin(cost, axis=1)
    return cost[np.arange(len(inp)), j], _PITCH[j], np.isfinite(cost).sum(axis=1)


@pytest.mark.parametrize("frac", [0.6, 0.95, 0.99])
def test_labels_beat_every_exact_grid_point_near_the_limit(capability, frac):
    """Requests at 60-99 % of the capability: the label delivers T_req, is feasible, and costs no more than the
    best exact point on the grid (the refinement only ever improves on it), by at most what the continuous
    optimizer finds below it; near the limit the optimum lies on a feasibility boundary, bisected to
    0.1°/2^7."""
    inp = _inputs(capability * frac)
    out, stats = label_arrays(inp, CALIBRATED, CONFIG)
    assert out["label_feasible"].all() and set(out["label_reason"]) == {"ok"}
    op = plant.steady_state(out["omega_opt_rpm"], out["pitch_opt_deg"], inp.density_kgm3, inp.temp_c,
                            inp.motor_temp_c, inp.bus_voltage_v, CALIBRATED)
    assert op.feasible.all() and np.allclose(op.p_elec_w, out["p_elec_opt_w"], rtol=1e-12)
    assert (np.abs(out["thrust_opt_n"] / inp.thrust_req_n - 1) < 1e-4).all()
    grid_p, grid_pitch, n_feasible = _grid_optimum(inp)
    assert (n_feasible >= 1).all()
    assert (out["p_elec_opt_w"] <= grid_p * (1 + 1e-9)).all(), out["p_elec_opt_w"] / grid_p
    assert (np.abs(out["pitch_opt_deg"] - grid_pitch) <= CONFIG.pitch_step_deg + 1e-9).all()
    assert 0.0 < stats["domega_rpm"] < 0.5
    if frac >= 0.95:
        # at least one optimum on a boundary: the bracket is the grid step halved boundary_iter times
        assert stats["bracket_deg"] == pytest.approx(CONFIG.pitch_step_deg / 2 ** CONFIG.boundary_iter, rel=1e-9)
        assert (out["p_elec_opt_w"] < grid_p * (1 - 1e-7)).any()          # the boundary search gains
    audit = optimality_gaps(inp, out, CALIBRATED, range(len(inp)))
    # measured: at most 5.7e-4 % below the label (a boundary optimum is known to the bracket's width only)
    assert audit["infeasible_disagreements"] == 0 and max(audit["gaps_pct"]) <= 1e-3


def test_thermal_cap_relabels_exactly_the_samples_over_their_limit():
    """Without an explicit cap the search runs under the rating, then again under each over-limit sample's
    own thermal limit: "thermal_bound" labels are the capped search's, "thermal_conflict" labels the
    rating-limited one's (the capped search is infeasible there), all others untouched; counts in stats."""
    env = random_states(24, seed=9, thrust_range=(60.0, 150.0))
    hot = env.motor_temp_c + 10.0                                   # warm motors: the thermal limit binds often
    inp = _inputs(env.thrust_req_n, env=env, cap=None, motor_temp=hot)
    out, stats = label_arrays(inp, CALIBRATED, CONFIG)
    free, _ = label_arrays(_inputs(env.thrust_req_n, env=env, cap=np.full(24, np.inf), motor_temp=hot),
                           CALIBRATED, CONFIG)
    capped, _ = label_arrays(_inputs(env.thrust_req_n, env=env, cap=out["current_limit_a"], motor_temp=hot),
                             CALIBRATED, CONFIG)
    reason = out["label_reason"]
    over = free["label_feasible"] & (free["motor_phase_current_opt_a"] > out["current_limit_a"])
    assert stats["thermal_bound"] == int((reason == "thermal_bound").sum()) >= 2
    assert stats["thermal_conflict"] == int((reason == "thermal_conflict").sum()) >= 2
    assert np.array_equal(np.isin(reason, ["thermal_bound", "thermal_conflict"]), over)
    assert np.array_equal(reason == "thermal_bound", over & capped["label_feasible"])
    cols = ("omega_opt_rpm", "pitch_opt_deg", "ete_opt_g_per_w", "thrust_opt_n", "p_elec_opt_w", "motor_phase_current_opt_a")
    tb = reason == "thermal_bound"
    for c in cols:
        assert np.array_equal(out[c][tb], capped[c][tb]), c
        assert np.array_equal(out[c][~tb], free[c][~tb]), c
    assert np.array_equal(out["label_feasible"], free["label_feasible"])
    assert (out["motor_phase_current_opt_a"][tb] <= out["current_limit_a"][tb] * (1 + 1e-9)).all()
    assert (out["p_elec_opt_w"][tb] > free["p_elec_opt_w"][tb]).all()    # the cap costs power
    assert (capped["motor_phase_current_opt_a"][capped["label_feasible"]]
            <= out["current_limit_a"][capped["label_feasible"]] * (1 + 1e-9)).all()
    rest = ~over & free["label_feasible"]
    assert set(reason[rest]) == {"ok"}


def test_thrust_required_of_a_flight_is_mass_times_acceleration_plus_drag_exactly():
    from pipeline.physics import atmosphere, vehicle
    f = pd.DataFrame({"az_mps2": [0.5, -1.0, 2.0], "pressure_pa": [90000.0, 70000.0, 101325.0],
                      "amb_temp_c": [30.0, -10.0, 15.0], "rh_pct": [np.nan, 80.0, 20.0], "vz_mps": [4.0, -6.0, 0.0]})
    m = 0.8                                            # below 1 kg is a mass too
    rho = atmosphere.air_density(np.array([90000.0, 70000.0, 101325.0]), np.array([30.0, -10.0, 15.0]),
                                 np.array([0.0, 80.0, 20.0]))
    drag = vehicle.vertical_drag_n(np.array([4.0, -6.0, 0.0]), 0.0, rho, CALIBRATED.vehicle)
    assert drag[0] != 0.0 and drag[1] != 0.0
    want = vehicle.thrust_required_per_rotor_n(m, np.array([0.5, -1.0, 2.0]) + drag / m, 0.0, CALIBRATED.vehicle)
    got = thrust_required(f, "flight", m, CALIBRATED, "w")
    assert got.dtype == np.float64 and np.allclose(got, want, rtol=1e-14, atol=0.0)
    assert thrust_required(pd.DataFrame({"thrust_n": [3, 4]}), "chamber", None, CALIBRATED, "w").dtype \
        == np.float64                                  # an integer load-cell column becomes float
    with pytest.raises(LabelError, match=r"^w: column\(s\) \['az_mps2'\] missing"):
        thrust_required(f.drop(columns="az_mps2"), "flight", m, CALIBRATED, "w")


def test_rotor_table_in_threads_is_the_same_table():
    cfg = LabelConfig(pitch_step_deg=2.0, mach_step=0.05, n_kappa=2)
    one = build_rotor_table(CALIBRATED.rotor, cfg, threads=1)
    two = build_rotor_table(CALIBRATED.rotor, cfg, threads=2)
    assert np.allclose(np.diff(one.pitch_deg), 2.0) and one.pitch_deg[0] == CALIBRATED.rotor.pitch_min_deg
    for f in ("pitch_deg", "mach", "log_kappa", "ct", "cp", "alpha_75_deg"):
        assert np.array_equal(getattr(one, f), getattr(two, f)), f
    assert len(one.ct) == np.prod(one.shape) and np.isfinite(one.ct).all()


def test_max_thrust_backs_off_an_optimistic_table_to_the_exact_plant():
    """A table that underrates the power (cp · 0.8) calls faster speeds feasible than the exact plant: the
    max-thrust pair is backed off in 0.5 % steps until the exact plant accepts it, and not one step further."""
    table = rotor_table(CALIBRATED, CONFIG)
    optimistic = RotorTable(table.pitch_deg, table.mach, table.log_kappa, table.ct, table.cp * 0.8,
                            table.alpha_75_deg)
    inp = _inputs(np.full(6, 1000.0), cap=None)
    k_idx, k_w, a = air_weights(inp, CALIBRATED, optimistic)
    op = max_thrust_pair(inp, CALIBRATED, optimistic, k_idx, k_w, a, CONFIG)
    om, pitch = np.asarray(op.omega_rpm, float), np.asarray(op.pitch_deg, float)
    assert np.asarray(op.feasible, bool).all() and (om > 0).all()
    assert np.isin(np.round(pitch, 9), _PITCH).all()
    up = plant.steady_state(om / 0.995, pitch, inp.density_kgm3, inp.temp_c, inp.motor_temp_c, inp.bus_voltage_v,
                            CALIBRATED)
    assert not np.asarray(up.feasible, bool).any()               # one step less backing off is infeasible


def test_the_thermal_re_search_skips_only_a_fallback_it_would_throw_away(monkeypatch):
    """label_arrays re-searches the samples whose optimum draws more than their thermal limit with the limit as a
    cap, without the max-thrust fallback (``fallback=False``): where the capped search finds nothing the
    rating-limited optimum stays the label. The labels must be the same, bit for bit, as with the fallback computed;
    hot motors (the thermal floor and conflicts) must be among the samples, or the skip is not exercised."""
    import pipeline.labels.search as search_mod
    rng = np.random.default_rng(8)
    inp = random_states(160, seed=9)
    inp = LabelInputs(inp.thrust_req_n, inp.density_kgm3, inp.temp_c, inp.temp_c + rng.uniform(0.0, 110.0, 160),
                      inp.bus_voltage_v, inp.omega_rpm)
    table = rotor_table(CALIBRATED, COARSE)
    fast, stats = label_arrays(inp, CALIBRATED, COARSE, table)
    assert stats["thermal_conflict"] >= 10 and (fast["current_limit_state"] == "floor").sum() >= 10
    real = search_mod.label_arrays_capped
    seen = []

    def always_fallback(*a, fallback=True, **kw):
        seen.append(fallback)
        return real(*a, fallback=True, **kw)

    monkeypatch.setattr(search_mod, "label_arrays_capped", always_fallback)
    slow, _ = search_mod.label_arrays(inp, CALIBRATED, COARSE, table)
    assert seen == [True, False]          # the re-search is the call that skips it
    for k in fast:
        a, b = np.asarray(fast[k]), np.asarray(slow[k])
        assert (np.array_equal(a, b, equal_nan=True) if a.dtype.kind == "f" else np.array_equal(a, b)), k
