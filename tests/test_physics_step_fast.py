"""The compiled plant.step equals the numpy reference plant._step_reference (single vehicles, trajectories,
batches), keeps its output types, rejects bad shapes clearly, and its once-per-process self-check works."""
import warnings

import numpy as np
import pytest

from pipeline.physics import PlantParams, _step_kernel, plant

P = PlantParams()
TETHER = P.replace(battery={"tether_voltage_v": 50.4})
ODD = P.replace(motor={"r20_ohm": 0.041, "kv_rpm_per_v": 110.0}, battery={"n_parallel": 2, "r_internal_ohm": 0.03},
                thermal={"c_th_j_per_k": 300.0}, vehicle={"mass_kg": 30.0})
N = P.vehicle.n_rotors
RTOL, ATOL = 1e-9, 1e-12
FIELDS = [f"state.{f}" for f in ("omega_rpm", "pitch_deg", "motor_temp_c", "esc_temp_c", "soc_frac", "alt_m",
                                 "vz_mps", "time_s", "bus_current_a", "ground_alt_m")] + \
         [f"out.{f}" for f in plant.StepOutputs._fields]


def assert_same(fast, ref, where=""):
    for name, a, b in zip(FIELDS, plant._flatten_step(*fast), plant._flatten_step(*ref)):
        assert a.shape == b.shape, f"{where} {name}: shape {a.shape} != {b.shape}"
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=f"{where} {name}")


def random_case(rng):
    """A state/command/environment drawn over (and past) the envelope, so every limit is exercised."""
    params = [P, TETHER, ODD][rng.integers(3)]
    alt = rng.uniform(-300.0, 6000.0)
    env = plant.Environment.isa(alt, temp_c=rng.uniform(-25.0, 40.0), rh_pct=rng.uniform(0, 100),
                                gust_mps=rng.normal(0.0, 1.5))
    omega = rng.uniform(0.0, 5500.0, N)
    omega[rng.random(N) < 0.15] = 0.0                       # stopped rotors
    pitch = rng.uniform(-2.0, 32.0, N)
    duty = rng.uniform(-0.1, 1.1, N)                         # clipped to 0..max_duty (voltage limit)
    duty[rng.random(N) < 0.15] = 0.0                         # zero duty: free-wheeling
    i_lim = np.where(rng.random(N) < 0.3, rng.uniform(5.0, 40.0, N), rng.uniform(60.0, 300.0, N))
    if rng.random() < 0.2:
        i_lim = np.inf
    on_ground = rng.random() < 0.25
    state = plant.PlantState(omega, pitch, rng.uniform(-20.0, 150.0, N), rng.uniform(-20.0, 110.0, N),
                             float(rng.uniform(0.0, 1.0)), alt + (0.0 if on_ground else rng.uniform(0.5, 50.0)),
                             float(rng.normal(0.0, 3.0)) - (2.0 if on_ground else 0.0), float(rng.uniform(0, 100)),
                             float(rng.uniform(0.0, 400.0)), alt if rng.random() < 0.7 else -np.inf)
    pitch_cmd = rng.uniform(-5.0, 35.0, N) if rng.random() < 0.7 else float(rng.uniform(0, 30))
    cmd = plant.Command(duty if rng.random() < 0.8 else float(duty[0]), pitch_cmd, i_lim,
                        float(rng.uniform(0.0, 15.0)))
    dt = [0.005, 0.01, 0.02][rng.integers(3)]
    return state, cmd, env, dt, params


def test_fast_step_equals_reference_on_random_states_and_covers_every_regime():
    rng = np.random.default_rng(20260)
    seen = dict(limited=0, stalled=0, free_wheeling=0, duty_saturated=0, tether=0, ground=0, conducting=0)
    for k in range(400):
        state, cmd, env, dt, params = random_case(rng)
        fast = plant.step(state, cmd, env, dt, params)
        ref = plant._step_reference(state, cmd, env, dt, params)
        assert_same(fast, ref, where=f"case {k}")
        out = ref[1]
        seen["limited"] += int(out.current_limited.sum())
        seen["stalled"] += int(out.stalled.sum())
        seen["free_wheeling"] += int((out.motor_current_a == 0.0).sum())
        seen["conducting"] += int(((out.motor_current_a > 0) & ~out.current_limited).sum())
        seen["duty_saturated"] += int((np.asarray(cmd.duty) >= params.esc.max_duty).sum())
        seen["tether"] += int(params.battery.tether_voltage_v is not None)
        seen["ground"] += int(ref[0].alt_m == state.ground_alt_m)
    assert min(seen.values()) > 10, seen


def _trajectory_commands(rng, n_steps):
    """Slowly varying duty/pitch commands with steps, as a controller would send them."""
    t = np.arange(n_steps)[:, None]
    duty = np.clip(0.45 + 0.25 * np.sin(t / 90.0 + rng.uniform(0, 6, N)) + 0.1 * (t > n_steps // 2), 0.0, 1.0)
    pitch = 10.0 + 8.0 * np.sin(t / 140.0 + rng.uniform(0, 6, N))
    return duty, pitch


@pytest.mark.parametrize("params,alt,ground", [(P, 4000.0, 4000.0), (TETHER, 0.0, 0.0), (ODD, 1500.0, -np.inf)])
def test_fast_step_tracks_reference_over_1000_steps(params, alt, ground):
    rng = np.random.default_rng(7)
    n_steps, dt = 1000, 0.01
    duty, pitch = _trajectory_commands(rng, n_steps)
    state = plant.PlantState.initial(params, alt_m=alt, temp_c=5.0, omega_rpm=1500.0, ground_alt_m=ground,
                                     soc_frac=0.7)
    fast_state = ref_state = state
    for k in range(n_steps):
        env = plant.Environment.isa(alt, temp_c=5.0, gust_mps=0.8 * np.sin(k / 50.0))
        cmd = plant.Command(duty[k], pitch[k], 70.0 if k < 600 else 35.0, tilt_deg=3.0)
        fast = plant.step(fast_state, cmd, env, dt, params)
        ref = plant._step_reference(ref_state, cmd, env, dt, params)
        assert_same(fast, ref, where=f"step {k}")
        fast_state, ref_state = fast[0], ref[0]
    assert ref_state.omega_rpm.min() > 500.0        # the trajectory really flew the rotors


def _batched_case(rng, batch):
    """A batch of independent vehicles and the list of the same vehicles one by one."""
    cases = [random_case(rng)[:3] for _ in range(int(np.prod(batch)))]
    stack = lambda get: np.stack([np.broadcast_to(np.asarray(get(*c), dtype=float), (N,)) for c in cases])
    scal = lambda get: np.array([float(get(*c)) for c in cases])
    rs = lambda a: a.reshape(batch + a.shape[1:])
    state = plant.PlantState(*(rs(stack(lambda s, c, e, f=f: getattr(s, f)))
                               for f in ("omega_rpm", "pitch_deg", "motor_temp_c", "esc_temp_c")),
                             *(rs(scal(lambda s, c, e, f=f: getattr(s, f)))
                               for f in ("soc_frac", "alt_m", "vz_mps", "time_s", "bus_current_a", "ground_alt_m")))
    cmd = plant.Command(rs(stack(lambda s, c, e: c.duty)), rs(stack(lambda s, c, e: c.pitch_cmd_deg)),
                        rs(stack(lambda s, c, e: c.current_limit_a)), rs(scal(lambda s, c, e: c.tilt_deg)))
    env = plant.Environment(*(rs(scal(lambda s, c, e, f=f: getattr(e, f)))
                              for f in ("density_kgm3", "temp_c", "pressure_pa", "rh_pct", "gust_mps")))
    return state, cmd, env, cases


def _element(state, out, idx):
    """Vehicle ``idx`` of a batched step result, as a single-vehicle result."""
    pick = lambda v: np.asarray(v)[idx] if np.ndim(v) else v
    s = plant.PlantState(*(pick(getattr(state, f)) for f in ("omega_rpm", "pitch_deg", "motor_temp_c",
                                                             "esc_temp_c", "soc_frac", "alt_m", "vz_mps",
                                                             "time_s", "bus_current_a", "ground_alt_m")))
    return s, plant.StepOutputs(*(pick(v) for v in out))


def test_batched_step_equals_reference_per_vehicle():
    rng = np.random.default_rng(3)
    batch = (4, 3)
    state, cmd, env, cases = _batched_case(rng, batch)
    new, out = plant.step(state, cmd, env, 0.01, P)
    assert new.omega_rpm.shape == out.thrust_n.shape == out.stalled.shape == batch + (N,)
    assert np.shape(out.bus_voltage_v) == np.shape(new.soc_frac) == np.shape(out.az_mps2) == batch
    for flat, idx in enumerate(np.ndindex(*batch)):
        s, c, e = cases[flat]
        assert_same(_element(new, out, idx), plant._step_reference(s, c, e, 0.01, P), where=f"vehicle {idx}")


def test_batched_trajectory_equals_reference_and_broadcasts_shared_fields():
    """Seeds x controllers: batch states, one (n,) command row shared by all, scalar environment fields."""
    n_batch, n_steps, dt = 5, 200, 0.01
    rng = np.random.default_rng(11)
    states = [plant.PlantState.initial(P, alt_m=2000.0, temp_c=t, omega_rpm=w, ground_alt_m=2000.0, soc_frac=soc)
              for t, w, soc in zip(rng.uniform(-5, 25, n_batch), rng.uniform(1500, 3000, n_batch),
                                   rng.uniform(0.4, 1.0, n_batch))]
    batch_state = plant.PlantState(*(np.stack([getattr(s, f) for s in states]) for f in
                                     ("omega_rpm", "pitch_deg", "motor_temp_c", "esc_temp_c", "soc_frac",
                                      "alt_m", "vz_mps")), 0.0, np.zeros(n_batch), 2000.0)
    duty, pitch = _trajectory_commands(rng, n_steps)
    env = plant.Environment.isa(2000.0, temp_c=10.0)
    for k in range(n_steps):
        cmd = plant.Command(duty[k], float(pitch[k, 0]), 80.0)
        batch_state, out = plant.step(batch_state, cmd, env, dt, P)
        for b in range(n_batch):
            ref = plant._step_reference(states[b], cmd, env, dt, P)
            assert_same(_element(batch_state, out, b), ref, where=f"step {k} vehicle {b}")
            states[b] = ref[0]
    assert batch_state.time_s == pytest.approx(n_steps * dt)


def test_single_vehicle_outputs_keep_the_reference_types_and_do_not_alias_inputs():
    env = plant.Environment.isa(500.0)
    state = plant.PlantState.initial(P, alt_m=500.0, temp_c=env.temp_c, omega_rpm=2600.0, ground_alt_m=500.0)
    new, out = plant.step(state, plant.Command([0.5] * N, 10.0), env, 0.01, P)
    for name in ("soc_frac", "alt_m", "vz_mps", "time_s", "bus_current_a"):
        assert type(getattr(new, name)) is float, name
    for name in ("bus_voltage_v", "bus_current_a", "p_elec_w", "total_thrust_n", "az_mps2"):
        assert type(getattr(out, name)) is float, name
    assert new.omega_rpm.shape == out.thrust_n.shape == (N,) and out.current_limited.dtype == bool
    before = state.omega_rpm.copy()
    new.omega_rpm[:] = -1.0
    np.testing.assert_array_equal(state.omega_rpm, before)


def test_params_objects_are_not_confused_by_the_constants_cache():
    env = plant.Environment.isa(1000.0)
    state = plant.PlantState.initial(P, alt_m=1000.0, temp_c=env.temp_c, omega_rpm=2600.0)
    cmd = plant.Command(0.5, 10.0)
    hot = P.replace(motor={"r20_ohm": 0.06})
    a = plant.step(state, cmd, env, 0.01, P)
    b = plant.step(state, cmd, env, 0.01, hot)
    assert not np.allclose(a[1].motor_current_a, b[1].motor_current_a)
    assert_same(b, plant._step_reference(state, cmd, env, 0.01, hot))
    assert_same(plant.step(state, cmd, env, 0.01, PlantParams()), a)      # an equal, new object


def test_bad_shapes_raise_clear_errors():
    env = plant.Environment.isa(0.0)
    state = plant.PlantState.initial(P)
    with pytest.raises(ValueError, match="command.duty"):
        plant.step(state, plant.Command(np.full(4, 0.5), 10.0), env, 0.01, P)
    bad = plant.replace_state(state, omega_rpm=np.zeros((3, N)), soc_frac=np.ones(2))
    with pytest.raises(ValueError, match="batch shapes"):
        plant.step(bad, plant.Command(0.5, 10.0), env, 0.01, P)
    with pytest.raises(ValueError, match="dt_s"):
        plant.step(state, plant.Command(0.5, 10.0), env, np.array([0.01, 0.02]), P)
    with pytest.raises(TypeError, match="PlantParams"):
        plant.step(state, plant.Command(0.5, 10.0), env, 0.01, P.to_dict())


_CACHED_KERNEL = _step_kernel.step_kernel


def _broken_kernel(*args):
    _CACHED_KERNEL(*args)
    args[9][_step_kernel.O_TORQUE_NM] *= 1.0 + 1e-6       # a physics change the reference does not have


def test_self_check_detects_a_diverged_kernel_and_recovers_from_a_stale_cache(monkeypatch):
    assert plant._kernel_agrees(_CACHED_KERNEL)
    assert not plant._kernel_agrees(_broken_kernel)
    monkeypatch.setattr(plant, "_kernel", None)
    monkeypatch.setattr(_step_kernel, "step_kernel", _broken_kernel)
    monkeypatch.setattr(_step_kernel, "fresh_kernel", lambda: _broken_kernel)
    with pytest.raises(RuntimeError, match="disagrees"):
        plant._verified_kernel()
    monkeypatch.setattr(_step_kernel, "fresh_kernel", lambda: _CACHED_KERNEL)     # a recompile that agrees
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert plant._verified_kernel() is _CACHED_KERNEL
    assert any("stale" in str(w.message) for w in caught)


# ---- one BEMT per vehicle whose rotors are identical (the closed loop's vehicles): identical results
def _unshared(*args):
    """The cached kernel with the sharing switched off: every rotor's BEMT evaluated on its own."""
    return _CACHED_KERNEL(*args, False)


def _bits(result):
    return [np.asarray(v, dtype=float) for v in plant._flatten_step(*result)]


def _assert_bit_identical(a, b, where=""):
    for name, x, y in zip(FIELDS, _bits(a), _bits(b)):
        assert x.shape == y.shape and np.array_equal(x.view(np.int64), y.view(np.int64)), f"{where} {name}"


def _identical_rotor_batch(rng, n_veh):
    """Vehicles whose rotors all share speed and collective (other per-rotor fields differ), a few with one
    rotor different (speed, collective, or only the sign of a zero collective)."""
    omega = np.repeat(rng.uniform(0.0, 5000.0, (n_veh, 1)), N, axis=1)
    pitch = np.repeat(rng.uniform(-2.0, 30.0, (n_veh, 1)), N, axis=1)
    omega[1, 3] += 1e-9 * omega[1, 3] + 1e-300     # one rotor a hair faster
    pitch[2, 5] = np.nextafter(pitch[2, 5], 99.0)
    pitch[3, :] = 0.0
    pitch[3, 2] = -0.0
    omega[4, :] = 0.0                               # stopped vehicle, identical rotors
    state = plant.PlantState(omega, pitch, rng.uniform(-10.0, 120.0, (n_veh, N)), rng.uniform(-10.0, 90.0, (n_veh, N)),
                             rng.uniform(0.1, 1.0, n_veh), rng.uniform(0.0, 5000.0, n_veh), rng.normal(0, 2, n_veh),
                             0.0, rng.uniform(0.0, 300.0, n_veh), -np.inf)
    cmd = plant.Command(rng.uniform(0.0, 1.0, (n_veh, N)), rng.uniform(0.0, 30.0, (n_veh, 1)),
                        rng.uniform(20.0, 200.0, (n_veh, 1)), rng.uniform(0.0, 10.0, n_veh))
    env = plant.Environment(rng.uniform(0.6, 1.3, n_veh), 5.0, 60000.0, 30.0, rng.normal(0, 1, n_veh))
    return state, cmd, env


def test_bemt_points_one_per_identical_vehicle():
    rng = np.random.default_rng(5)
    state, _, _ = _identical_rotor_batch(rng, 8)
    rot = np.stack([state.omega_rpm.reshape(-1), state.pitch_deg.reshape(-1)] + [np.zeros(8 * N)] * 5)
    point_of, n_pt = _step_kernel.bemt_points(rot, 8, N, True)
    assert n_pt == 8 - 3 + 3 * N                    # vehicles 1, 2, 3 (-0.0) are evaluated per rotor
    assert (point_of[:N] == 0).all() and len(set(point_of[N:2 * N].tolist())) == N
    point_of, n_pt = _step_kernel.bemt_points(rot, 8, N, False)
    assert n_pt == 8 * N and (point_of == np.arange(8 * N)).all()


def test_shared_rotor_step_is_bit_identical_to_the_six_rotor_computation(monkeypatch):
    rng = np.random.default_rng(17)
    for params in (P, TETHER, ODD):
        state, cmd, env = _identical_rotor_batch(rng, 9)
        monkeypatch.setattr(plant, "_kernel", _CACHED_KERNEL)
        shared = plant.step(state, cmd, env, 0.01, params)
        monkeypatch.setattr(plant, "_kernel", _unshared)
        each = plant.step(state, cmd, env, 0.01, params)
        _assert_bit_identical(shared, each, where=str(params.vehicle.mass_kg))
    # a closed-loop trajectory (one command per vehicle, as harness.run_batch sends it), 300 steps
    state = plant.PlantState(np.full((4, N), 2400.0), np.full((4, N), 10.0), np.full((4, N), 5.0),
                             np.full((4, N), 5.0), np.ones(4), np.full(4, 4000.0), np.zeros(4), 0.0, np.zeros(4),
                             -np.inf)
    a = b = state
    for k in range(300):
        env = plant.Environment(np.full(4, 0.82), 5.0, 61600.0, 40.0, 0.5 * np.sin(k / 30.0 + np.arange(4)))
        cmd = plant.Command((0.5 + 0.1 * np.sin(k / 40.0 + np.arange(4)))[:, None], np.full((4, 1), 12.0),
                            np.full((4, 1), 80.0))
        monkeypatch.setattr(plant, "_kernel", _CACHED_KERNEL)
        ra = plant.step(a, cmd, env, 0.01, P)
        monkeypatch.setattr(plant, "_kernel", _unshared)
        rb = plant.step(b, cmd, env, 0.01, P)
        _assert_bit_identical(ra, rb, where=f"step {k}")
        a, b = ra[0], rb[0]
    assert (np.ptp(a.omega_rpm, axis=1) == 0).all() and np.ptp(a.omega_rpm[:, 0]) > 1.0


def _fully_identical_batch(rng, n_veh):
    """Vehicles whose rotors have the same state and commands (every per-rotor input), and from vehicle 1 on one
    rotor differing in one input each: speed, collective, winding temperature (a hot motor), ESC temperature,
    duty, the current limit (a limited ESC: a motor fault), a -0.0 duty; and a vehicle in current limit."""
    def same(lo, hi):
        return np.repeat(rng.uniform(lo, hi, (n_veh, 1)), N, axis=1)
    fields = [same(1500.0, 4500.0), same(2.0, 25.0), same(0.0, 110.0), same(0.0, 80.0), same(0.2, 0.95),
              same(2.0, 25.0), same(40.0, 200.0)]
    changes = [(0, 1.0), (1, 0.5), (2, 15.0), (3, -7.0), (4, 0.05), (6, -25.0)]
    for v, (f, delta) in enumerate(changes, start=1):
        fields[f][v, 2] += delta
    fields[6][6, 2] = 10.0                          # that ESC in its current limit
    fields[4][7, :] = 0.0
    fields[4][7, 4] = -0.0
    fields[0][8, :], fields[4][8, :], fields[6][8, :] = 1500.0, 0.95, 12.0   # every rotor current-limited, identical
    omega, pitch, t_m, t_e, duty, pitch_cmd, i_lim = fields
    state = plant.PlantState(omega, pitch, t_m, t_e, rng.uniform(0.1, 1.0, n_veh), rng.uniform(0.0, 5000.0, n_veh),
                             rng.normal(0, 2, n_veh), 0.0, rng.uniform(0.0, 300.0, n_veh), -np.inf)
    cmd = plant.Command(duty, pitch_cmd, i_lim, rng.uniform(0.0, 10.0, n_veh))
    env = plant.Environment(rng.uniform(0.6, 1.3, n_veh), 5.0, 60000.0, 30.0, rng.normal(0, 1, n_veh))
    return state, cmd, env, len(changes) + 2


def test_one_rotor_per_vehicle_with_identical_rotors_is_bit_identical_to_six(monkeypatch):
    """The motor/ESC/thermal work done once for a vehicle whose rotors have identical inputs (bit for bit) and
    broadcast gives exactly the six-rotor computation; a vehicle with one rotor different (a hot motor, a limited
    ESC, ...) is computed per rotor and that rotor's outputs differ from the others'; both agree with the numpy
    reference vehicle by vehicle."""
    rng = np.random.default_rng(23)
    for params in (P, TETHER, ODD):
        state, cmd, env, n_diff = _fully_identical_batch(rng, 11)
        rot = np.stack([np.broadcast_to(np.asarray(v, float), (11, N)).reshape(-1) for v in
                        (state.omega_rpm, state.pitch_deg, state.motor_temp_c, state.esc_temp_c, cmd.duty,
                         cmd.pitch_cmd_deg, cmd.current_limit_a)])
        ident = [_step_kernel.rotors_identical(rot, m * N, N) for m in range(11)]
        assert ident == [True] + [False] * (n_diff - 2) + [False, True] + [True] * (11 - n_diff - 1)
        monkeypatch.setattr(plant, "_kernel", _CACHED_KERNEL)
        shared = plant.step(state, cmd, env, 0.01, params)
        monkeypatch.setattr(plant, "_kernel", _unshared)
        each = plant.step(state, cmd, env, 0.01, params)
        _assert_bit_identical(shared, each, where=str(params.vehicle.mass_kg))
        new, out = shared
        assert out.current_limited[8].all() and (np.ptp(out.motor_current_a[8]) == 0)
        assert new.motor_temp_c[3, 2] != new.motor_temp_c[3, 0]          # the hot motor stays hotter
        assert out.motor_current_a[6, 2] < out.motor_current_a[6, 0]      # the limited ESC delivers less
        for m in range(11):
            ref = plant._step_reference(_member(state, m), plant.Command(cmd.duty[m], cmd.pitch_cmd_deg[m],
                                                                        cmd.current_limit_a[m], cmd.tilt_deg[m]),
                                        plant.Environment(env.density_kgm3[m], 5.0, 60000.0, 30.0, env.gust_mps[m]),
                                        0.01, params)
            got = [np.asarray(v)[m] if np.ndim(v) else v for v in plant._flatten_step(*shared)]
            for name, a, b in zip(FIELDS, got, plant._flatten_step(*ref)):
                if name != "state.time_s":
                    assert np.allclose(a, b, rtol=1e-9, atol=1e-12), (m, name)


def _member(state, m):
    return plant.PlantState(state.omega_rpm[m].copy(), state.pitch_deg[m].copy(), state.motor_temp_c[m].copy(),
                            state.esc_temp_c[m].copy(), float(state.soc_frac[m]), float(state.alt_m[m]),
                            float(state.vz_mps[m]), state.time_s, float(state.bus_current_a[m]), state.ground_alt_m)
