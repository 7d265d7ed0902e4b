"""The batched HAARN tick (issue 15, item 3): every HAARN member of a batch in one model call per tick, the guard's
support distances in one query, the rotor speed maps and the current needs vectorised — and each member's result
the bits of its own run (``harness.run``, a batch of one), for the FP32 network as it is flown
(``control.haarn.RowwiseFp32``) and the INT8 integer reference, with guard trips (out_of_support,
nonfinite_input) and the capacity rule inside the batch. The models are small synthetic networks built here
(untrained weights, a plausible output layer), so the tests do not depend on the trained model's weights."""
import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.closedloop import harness as S
from pipeline.control import haarn as H
from pipeline.control.pid import PidController
from pipeline.deploy.int8_reference import Int8Reference
from pipeline.deploy.quantize import extract_int8_model, quantize_core
from pipeline.learn.model import INPUT_COLUMNS, Haarn, HaarnPredictor, Normaliser, fit_support, support_dims
from pipeline.physics import atmosphere
from pipeline.physics.params import PlantParams

P = PlantParams()
T_MISSION = 50 * 9.80665 / 6
X_MIN, X_MAX = (20.0, 40000.0, -30.0, 0.0, -30.0), (300.0, 102000.0, 40.0, 100.0, 150.0)


def _inputs(rng, n, alt_lo, alt_hi):
    """Physical inputs (INPUT_COLUMNS order) of hover-like conditions between two altitudes."""
    alt = rng.uniform(alt_lo, alt_hi, n)
    isa = atmosphere.isa(alt)
    return np.stack([rng.uniform(40.0, 260.0, n), isa.pressure_pa, isa.temp_k - 273.15 + rng.uniform(0.0, 25.0, n),
                     rng.uniform(20.0, 60.0, n), rng.uniform(-20.0, 95.0, n)], 1)


def _model(support_alt: tuple[float, float]):
    """A small Haarn (untrained hidden layers, BN statistics drawn, an output layer near the middle of the target
    ranges so the guard accepts it) with a support set of inputs between ``support_alt`` altitudes."""
    torch.manual_seed(7)
    norm = Normaliser(X_MIN, X_MAX, (1500.0, 9.0), (5500.0, 17.0), 20.0, 80.0, tuple(INPUT_COLUMNS))
    m = Haarn(norm)
    with torch.no_grad():
        for bn in (m.core.bn1, m.core.bn3):
            bn.running_mean.normal_(0.0, 0.3)
            bn.running_var.uniform_(0.5, 2.0)
        m.core.out.weight.mul_(0.05)
        m.core.out.bias.copy_(torch.tensor([0.5, 0.5, 0.3]))
    rng = np.random.default_rng(1)
    xn = norm_x(norm, _inputs(rng, 600, *support_alt))
    m.support = fit_support(xn[:400], xn[400:], dims=support_dims(INPUT_COLUMNS))
    return m.eval()


def norm_x(norm, x):
    return (x - np.asarray(norm.x_min)) / np.asarray(norm.x_range)


@pytest.fixture(scope="module")
def models():
    wide, narrow = _model((-200.0, 5800.0)), _model((200.0, 1500.0))     # narrow: 4000 m is out of its support
    fp32_wide, fp32_narrow = H.RowwiseFp32(HaarnPredictor(wide)), H.RowwiseFp32(HaarnPredictor(narrow))
    qcore = quantize_core(wide, _inputs(np.random.default_rng(2), 300, -200.0, 5800.0).astype(np.float32), "qnnpack")
    return {"fp32": fp32_wide, "fp32_narrow": fp32_narrow, "int8": Int8Reference(extract_int8_model(qcore, wide)),
            "torch": HaarnPredictor(wide)}


_RANGES: dict = {}


def _range(model):
    """One TrainingRange per model, shared by its controllers (as ``evaluation.controllers.build_controller`` does)."""
    return _RANGES.setdefault(id(model), (model, H.TrainingRange.from_model(model)))[1]


def _ctrl(model, name="haarn_fp32"):
    """The evaluation's `haarn` deployment (direct, rotor-map speed, sustained limit, capacity rule)."""
    return H.HaarnController(name, model, _range(model), P, 80.0, T_MISSION, mode="direct",
                             clock=lambda: 0.0, omega_source="rotor_map", current_limit_mode="sustained",
                             demand_cap="max_thrust")


def _assert_same(ref, bat):
    for a, b in zip(ref, bat):
        assert (a.controller, a.seed, a.crashed, a.error) == (b.controller, b.seed, b.crashed, b.error)
        assert a.fallback_events == b.fallback_events and a.fallback_ticks == b.fallback_ticks
        assert a.conflicts == b.conflicts and len(a.inference_ms) == len(b.inference_ms)
        pd.testing.assert_frame_equal(a.ticks, b.ticks, check_exact=True)       # bit-identical, every tick


SCENARIOS = [
    # nonfinite_input: the ambient sensor reads NaN for 0.6 s (the guard hands the ticks to the PID)
    S.Scenario("nan", 4000.0, 10.0, 2.5, faults=[S.Fault("nan_sensor", 0.6, 0.6)]),
    # the capacity rule: the rig's demand steps far above what the vehicle can deliver at 4000 m
    S.Scenario("capacity", 4000.0, 10.0, 2.0, mode="rig", step_at_s=0.7, step_thrust_n=400.0),
]


@pytest.mark.parametrize("sc", SCENARIOS, ids=lambda s: s.name)
def test_batched_haarn_tick_equals_each_member_alone(models, sc):
    """FP32 (RowwiseFp32, a wide and a narrow support set) and INT8 members with a PID in one batch: each member's
    run is the bits of its run alone, and the guard trips and the capacity rule did happen inside the batch."""
    i8 = models["int8"]
    i8.input_quantities = models["fp32"].input_quantities            # the INT8 callable carries no names itself
    makers = [lambda: _ctrl(models["fp32"]), lambda: _ctrl(models["fp32_narrow"]),
              lambda: H.HaarnController("haarn_int8", i8, _range(models["fp32"]), P, 80.0,
                                        T_MISSION, mode="direct", clock=lambda: 0.0, omega_source="rotor_map",
                                        current_limit_mode="sustained", demand_cap="max_thrust"),
              lambda: PidController(P, 80.0)]
    seeds = (5, 6)
    ref = [S.run(sc, make(), P, s, model_params=P) for make in makers for s in seeds]
    calls0 = S.HAARN_MODEL_CALLS[0]
    bat = S.run_batch(sc, [(make(), s) for make in makers for s in seeds], P, model_params=P)
    _assert_same(ref, bat)
    ticks = round(sc.duration_s / sc.dt_ctrl_s)
    # one call per model and tick (FP32 wide and narrow, INT8; the narrow one only while it is enabled), at least
    # one for every tick in which a member of the model ran it (a silent per-member fallback makes none)
    wide, narrow, int8 = bat[0:2], bat[2:4], bat[4:6]
    calls = S.HAARN_MODEL_CALLS[0] - calls0
    assert max(len(r.inference_ms) for r in wide) + max(len(r.inference_ms) for r in int8) <= calls <= 3 * (ticks + 1)
    assert all(r.fallback_events.get("out_of_support", 0) >= 1 for r in narrow)
    assert all(r.ticks["haarn_active"].any() for r in wide + int8)
    if sc.name == "nan":
        assert all(r.fallback_events.get("nonfinite_input", 0) >= 1 for r in wide + int8)
    else:
        assert all(r.conflicts.get("demand_saturated_ticks", 0) >= 5 for r in wide + int8)


def test_batched_path_makes_one_model_call_and_one_support_query_per_tick(models, monkeypatch):
    """The batch does not fall back to per-member calls silently: after each member's setup probe (one row), every
    model call of the batch carries all members' rows, and the support distances are one KD-tree query per tick."""
    rows, queries = [], []
    inner = models["fp32"]

    class Counted(H.RowwiseFp32):
        def __init__(self):
            self.__dict__.update(inner.__dict__)

        def __call__(self, x):
            rows.append(len(np.atleast_2d(x)))
            return super().__call__(x)

    counted = Counted()
    real = H.support_distance
    monkeypatch.setattr(H, "support_distance", lambda rng, x: (queries.append(len(np.atleast_2d(x))), real(rng, x))[1])
    sc = S.Scenario("hover", 4000.0, 10.0, 1.0)
    members = [(_ctrl(counted), s) for s in range(4)]
    assert S.batch_invariant(counted, members[0][0].training_range)
    rows.clear(), queries.clear()
    res = S.run_batch(sc, members, P, model_params=P)
    assert not any(r.crashed for r in res)
    ticks = round(sc.duration_s / sc.dt_ctrl_s)
    assert rows[:4] == [1, 1, 1, 1] and queries[:4] == [1, 1, 1, 1]       # the four setup probes
    assert rows[4:] == [4] * ticks and queries[4:] == [4] * ticks


def test_rowwise_fp32_is_batch_invariant_and_torch_within_float32_rounding(models):
    """A row's bits do not depend on its batch (torch's GEMM: they do), and the row kernel is the torch model to
    float32 rounding."""
    fp32, torch_model = models["fp32"], models["torch"]
    x = _inputs(np.random.default_rng(9), 64, -200.0, 5800.0)
    whole = fp32(x)
    assert all(np.array_equal(fp32(x[i:i + 1]), whole[i:i + 1]) for i in range(len(x)))
    assert np.array_equal(fp32(x[:7]), whole[:7]) and np.array_equal(fp32(x[::-1]), whole[::-1])
    ref = np.concatenate([torch_model(x[i:i + 1]) for i in range(len(x))])
    span = np.ptp(ref, axis=0)
    assert np.all(np.abs(whole - ref).max(0) <= 1e-5 * np.maximum(span, 1.0) + 1e-6 * np.abs(ref).max(0))
    assert S.batch_invariant(fp32, H.TrainingRange.from_model(fp32))


def test_rowwise_fp32_refuses_a_core_it_cannot_reproduce(models):
    m = _model((-200.0, 5800.0))
    m.core.relu2 = torch.nn.Tanh()
    with pytest.raises(ValueError, match="RowwiseFp32"):
        H.RowwiseFp32(HaarnPredictor(m))
    from pipeline.evaluation.controllers import _rowwise
    pred = HaarnPredictor(m)
    with pytest.warns(RuntimeWarning, match="torch module"):
        assert _rowwise(pred) is pred                # the evaluation then flies the torch module, one call each


def test_vectorised_speed_map_support_and_current_need_equal_one_at_a_time(models):
    """omega_rpm_many, support_distance and steady_current_many give each row the bits of that row alone (the speed
    map: 40 rows through the array path against each row through the scalar one, and both against the per-point
    algorithm before 2026-12-24, reproduced here)."""
    rng = np.random.default_rng(4)
    n = 40
    T, d = rng.uniform(30.0, 220.0, n), rng.uniform(5.0, 19.0, n)
    rho, t_air = rng.uniform(0.6, 1.3, n), rng.uniform(-25.0, 30.0, n)
    T[3], rho[5] = np.nan, -1.0                                        # unsolvable rows stay NaN
    sm = H.RotorSpeedMap(P)
    many = sm.omega_rpm_many(T, d, rho, t_air)
    one = np.array([sm.omega_rpm_many([T[i]], [d[i]], [rho[i]], [t_air[i]])[0] for i in range(n)])
    assert np.array_equal(many, one, equal_nan=True) and np.isnan(many[[3, 5]]).all()
    assert np.array_equal(many, np.array([_old_speed_map(sm, T[i], d[i], rho[i], t_air[i]) for i in range(n)]),
                          equal_nan=True)
    rng_ = H.TrainingRange.from_model(models["fp32"])
    x = _inputs(rng, n, -200.0, 5800.0)
    assert np.array_equal(H.support_distance(rng_, x),
                          np.concatenate([H.support_distance(rng_, x[i]) for i in range(n)]))
    w, tm = rng.uniform(1500.0, 5500.0, n).round(), rng.uniform(-10.0, 90.0, n).round()
    need = H.steady_current_many(w, d.round(2), rho.round(4), t_air.round(), tm, P)
    assert np.array_equal(need, [H.steady_current_a(w[i], d[i].round(2), rho[i].round(4), t_air[i].round(), tm[i], P)
                                 for i in range(n)], equal_nan=True)


def _old_speed_map(sm, thrust_n, pitch_deg, density_kgm3, temp_c):
    """RotorSpeedMap.omega_rpm as it was before the batched tick (one point, scalar BEMT calls)."""
    from pipeline.physics import rotor
    if not all(np.isfinite(v) for v in (thrust_n, pitch_deg, density_kgm3, temp_c)) or density_kgm3 <= 0:
        return float("nan")
    dd = float(np.clip(pitch_deg, sm._d[0], sm._d[-1]))
    j = min((dd - sm._d[0]) / sm.D_PITCH_DEG, len(sm._d) - 1.000001)
    j0 = int(j)
    f = j - j0
    col = np.maximum.accumulate(np.maximum((1.0 - f) * sm._t[:, j0] + f * sm._t[:, j0 + 1], 0.0))
    keep = np.concatenate([[True], np.diff(col) > 1e-9])
    if keep.sum() < 2:
        return float("nan")
    target = max(float(thrust_n), 0.0)
    om = float(np.interp(target * sm.rho0 / density_kgm3, col[keep], sm._w[keep]))
    for _ in range(sm.n_exact):
        t = float(rotor.rotor_loads(om, dd, density_kgm3, temp_c, sm.rotor).thrust_n)
        if not t > 0.0:
            return float("nan")
        om *= float(np.sqrt(np.clip(target / t, 0.25, 4.0)))
    return float(min(om, sm.OMEGA_MAX_RPM, sm.tip_mach_omega_rpm(temp_c)))
