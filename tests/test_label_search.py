"""The label search's building blocks, exactly, and its optimum against independent references.

Fast on purpose (a coarse table where the claim does not depend on the grid): it is also the test selection
of the label search's mutation run (``make mutation``)."""
import numpy as np
import pandas as pd
import pytest

from pipeline import labels
from pipeline.physics import plant
from tests.test_labels import CALIBRATED, CONFIG, random_states

from pipeline.physics import rotor as rotor_mod

COARSE = labels.LabelConfig(pitch_step_deg=1.0, mach_step=0.02, n_kappa=4)


def test_kappa_of_is_rho_a_c_over_mu():
    from pipeline.physics import atmosphere as atm
    for rho, tc, c in ((1.2, 15.0, 0.05), (0.6, -20.0, 0.07)):
        tk = tc + 273.15
        want = rho * atm.speed_of_sound(tk) * c / atm.dynamic_viscosity(tk)
        assert labels.kappa_of(rho, tc, c) == pytest.approx(want, rel=1e-14)
    assert labels.kappa_of([1.0, 2.0], [0.0, 0.0], 0.1)[1] == pytest.approx(2 * labels.kappa_of(1.0, 0.0, 0.1))


def test_rotor_table_axes_and_nodes_are_the_rotor_model():
    p = CALIBRATED.rotor
    t = labels.build_rotor_table(p, COARSE)
    n_p, n_m, n_k = t.shape
    assert t.pitch_deg[0] == pytest.approx(p.pitch_min_deg) and t.pitch_deg[-1] == pytest.approx(p.pitch_max_deg)
    assert np.allclose(np.diff(t.pitch_deg), 1.0)
    assert t.mach[0] == pytest.approx(COARSE.mach_min) and np.allclose(np.diff(t.mach), 0.02)
    assert t.mach[-1] >= p.tip_mach_max + 0.02 - 0.02 - 1e-9 and t.mach[-1] <= p.tip_mach_max + 0.02 + 1e-9
    corners = labels.kappa_of(np.array([0.45, 0.45, 1.45, 1.45]), np.array([-40.0, 50.0, -40.0, 50.0]), p.chord_m)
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
    assert labels.rotor_table(CALIBRATED, COARSE) is labels.rotor_table(CALIBRATED, labels.replace(COARSE, chunk=7))


def test_table_lookup_is_bilinear():
    t = labels.build_rotor_table(CALIBRATED.rotor, COARSE)
    n_p, n_m, n_k = t.shape
    row = np.array([[2]])
    k_idx = np.array([[1]])
    node = lambda arr, j, k: arr[(2 * n_m + j) * n_k + k]
    for arr in (t.ct, t.cp):
        (v,) = labels._table_lookup(t, row, np.array([[t.mach[5]]]), k_idx, np.array([[0.0]]), (arr,))
        assert v[0, 0] == pytest.approx(node(arr, 5, 1), rel=1e-12)
        (v,) = labels._table_lookup(t, row, np.array([[t.mach[5]]]), k_idx, np.array([[1.0]]), (arr,))
        assert v[0, 0] == pytest.approx(node(arr, 5, 2), rel=1e-12)
        mid_m = 0.5 * (t.mach[5] + t.mach[6])
        (v,) = labels._table_lookup(t, row, np.array([[mid_m]]), k_idx, np.array([[0.5]]), (arr,))
        want = 0.25 * (node(arr, 5, 1) + node(arr, 5, 2) + node(arr, 6, 1) + node(arr, 6, 2))
        assert v[0, 0] == pytest.approx(want, rel=1e-10)
        (v,) = labels._table_lookup(t, row, np.array([[t.mach[5] + 0.25 * 0.02]]), k_idx, np.array([[0.0]]), (arr,))
        assert v[0, 0] == pytest.approx(0.75 * node(arr, 5, 1) + 0.25 * node(arr, 6, 1), rel=1e-10)
    # beyond the last Mach node: linear extrapolation from the last cell, never an index error
    (v,) = labels._table_lookup(t, row, np.array([[t.mach[-1]]]), k_idx, np.array([[0.0]]), (t.ct,))
    assert v[0, 0] == pytest.approx(node(t.ct, n_m - 1, 1), rel=1e-10)


def _op(**kw):
    base = {f: np.array([np.nan, np.nan]) for f in plant.OperatingPoint._fields}
    base.update({k: np.asarray(v) for k, v in kw.items()})
    return plant.OperatingPoint(**base)


def test_better_and_merge_semantics():
    treq = np.array([100.0, 100.0])
    new = _op(thrust_n=[100.4, 100.6], feasible=[True, True], p_elec_w=[500.0, 400.0])
    assert labels._better(new, None, treq, 0.005).tolist() == [True, False]          # 0.5 % on thrust
    best = _op(thrust_n=[100.0, 100.0], feasible=[True, True], p_elec_w=[450.0, 300.0])
    cheap = _op(thrust_n=[100.0, 100.0], feasible=[True, True], p_elec_w=[449.0, 301.0])
    assert labels._better(cheap, best, treq, 0.005).tolist() == [True, False]
    assert labels._better(best, best, treq, 0.005).tolist() == [False, False]         # not strictly cheaper
    infeasible_best = _op(thrust_n=[100.0, 90.0], feasible=[False, True], p_elec_w=[1.0, 1.0])
    assert labels._better(cheap, infeasible_best, treq, 0.005).tolist() == [True, True]
    nan_cost = _op(thrust_n=[100.0, 100.0], feasible=[True, True], p_elec_w=[np.nan, 1.0])
    assert labels._better(nan_cost, None, treq, 0.005).tolist() == [False, True]
    m = labels._merge(np.array([True, False]), cheap, best)
    assert m.p_elec_w.tolist() == [449.0, 300.0] and type(m) is plant.OperatingPoint


def test_electrical_cost_masks_each_limit():
    p = CALIBRATED
    inp = labels.LabelInputs(np.array([100.0]), np.array([1.0]), np.array([15.0]), np.array([40.0]),
                             np.array([48.0]), np.array([2500.0]))
    om, tq = np.array([[2500.0]]), np.array([[3.0]])
    mach, alpha, pitch = np.array([[0.4]]), np.array([[8.0]]), np.array([[12.0]])
    cost, ok = labels._electrical_cost(om, tq, mach, alpha, pitch, inp, p, 1)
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
        _, ok = labels._electrical_cost(args["om"], args["tq"], args["mach"], args["alpha"], args["pitch"], inp, p, 1)
        assert not ok.any(), c
    edge = dict(mach=np.array([[p.rotor.tip_mach_max]]), alpha=np.array([[p.rotor.alpha_stall_deg]]),
                pitch=np.array([[p.rotor.pitch_max_deg]]))
    _, ok = labels._electrical_cost(om, tq, edge["mach"], edge["alpha"], edge["pitch"], inp, p, 1)
    assert ok.all()                                                              # limits are inclusive


@pytest.mark.slow
def test_search_matches_brute_force_on_the_exact_plant():
    """At a few states, the label's power is within 0.02 % of a dense exact sweep over (pitch, omega)."""
    inp = random_states(6, seed=5, thrust_range=(40.0, 150.0))
    out, stats = labels.label_arrays(inp, CALIBRATED, CONFIG)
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
    empty, st0 = labels.label_arrays(inp.take(slice(0, 0)), CALIBRATED, CONFIG)
    assert st0 == {"domega_rpm": 0.0, "bracket_deg": 0.0} and all(len(v) == 0 for v in empty.values())


def test_thrust_required_chamber_and_flight():
    df = pd.DataFrame({"thrust_n": [10.0, 20.0]})
    assert labels.thrust_required(df, "chamber", None, CALIBRATED, "w").tolist() == [10.0, 20.0]
    with pytest.raises(labels.LabelError, match=r"w: column\(s\) \['thrust_n'\] missing"):
        labels.thrust_required(pd.DataFrame({"x": [1]}), "chamber", None, CALIBRATED, "w")
    f = pd.DataFrame({"az_mps2": [0.0, 1.0], "pressure_pa": 101325.0, "amb_temp_c": 15.0, "rh_pct": [np.nan, 0.0]})
    from pipeline.physics import vehicle
    t = labels.thrust_required(f, "flight", 40.0, CALIBRATED, "w")
    assert t[0] == pytest.approx(vehicle.thrust_required_per_rotor_n(40.0, 0.0, 0.0, CALIBRATED.vehicle))
    assert t[1] == pytest.approx(vehicle.thrust_required_per_rotor_n(40.0, 1.0, 0.0, CALIBRATED.vehicle))
    f2 = f.assign(vz_mps=[-3.0, 0.0])
    assert labels.thrust_required(f2, "flight", 40.0, CALIBRATED, "w")[0] != pytest.approx(t[0])
    for bad in (None, 0.0, -1.0, float("nan")):
        with pytest.raises(labels.LabelError, match="vehicle.mass_kg"):
            labels.thrust_required(f, "flight", bad, CALIBRATED, "w")


def test_optimal_against_a_continuous_optimizer_small():
    inp = random_states(16, seed=21, thrust_range=(30.0, 240.0))
    out, _ = labels.label_arrays(inp, CALIBRATED, CONFIG)
    audit = labels.optimality_gaps(inp, out, CALIBRATED, range(len(inp)))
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
    table = labels.rotor_table(CALIBRATED, CONFIG)
    om, cost, _k, _w, _a = labels._grid_stage(inp, CALIBRATED, table, CONFIG)
    bi = np.argmin(cost, axis=1)
    op, _ = labels._exact_solve(inp.thrust_req_n, table.pitch_deg[bi], om[np.arange(len(inp)), bi], inp,
                                CALIBRATED, CONFIG.exact_iter)
    out, _ = labels.label_arrays(inp, CALIBRATED, CONFIG)
    # unconstrained labels only: a label the thermal limit bound costs more than the free grid optimum
    ok = out["label_feasible"] & (out["label_reason"] == "ok")
    excess = op.p_elec_w[ok] / out["p_elec_opt_w"][ok] - 1.0
    assert (excess >= -1e-12).all()                  # the refinement never ends worse than its start
    assert excess.max() > 1e-6                       # and it matters at the 1e-4 % bound above
