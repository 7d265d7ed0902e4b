"""The cheap paths of the `haarn` controller give the same bits as the expensive ones they replace (issue 15)."""
import copy

import numpy as np

from pipeline.closedloop import harness as S
from pipeline.control import Observation
from pipeline.control.haarn import HaarnController, TrainingRange, steady_current_a
from pipeline.physics import plant
from pipeline.physics.params import PlantParams

P = PlantParams()
RANGE = TrainingRange(np.array([20.0, 40000.0, -30.0, 0.0, -30.0]), np.array([200.0, 102000.0, 40.0, 100.0, 150.0]),
                      (1000, 5000), (0, 30), (20, 80))
Q = ("thrust_demand_n", "pressure_pa", "amb_temp_c", "rh_pct", "motor_temp_c")


def model(x):
    x = np.atleast_2d(x)
    return np.stack([np.full(len(x), 3000.0), 8.0 + 0.05 * x[:, 0], np.full(len(x), 60.0)], 1)


def obs(**kw):
    base = dict(t_s=1.0, alt_m=4000.0, vz_mps=0.0, pressure_pa=61640.0, baro_temp_c=16.0, amb_temp_c=10.0, rh_pct=40.0,
                omega_rpm=3000.0, esc_input_current_a=50.0, voltage_v=44.4, motor_temp_c=40.0, thrust_demand_n=120.0)
    base.update(kw)
    return Observation(**base)


def test_steady_current_equals_the_steady_state_current_bit_for_bit():
    rng = np.random.default_rng(1)
    for _ in range(300):
        w, d = float(rng.uniform(500, 6500)), float(np.round(rng.uniform(-2, 30), 2))
        rho, t, tm, v = float(np.round(rng.uniform(0.5, 1.3), 4)), float(rng.integers(-30, 40)), \
            float(rng.integers(-20, 130)), float(rng.integers(30, 52))
        ref = float(plant.steady_state(w, d, rho, t, tm, v, P).current_a)
        got = steady_current_a(w, d, rho, t, tm, P)
        assert got == ref or (np.isnan(got) and np.isnan(ref)), (w, d, rho, t, tm, v, got, ref)


def test_per_observation_cache_follows_the_observation_and_its_fields():
    c = HaarnController("haarn_fp32", model, RANGE, P, 80.0, 120.0, mode="direct", input_quantities=Q,
                        omega_source="rotor_map", demand_cap="capacity", current_limit_mode="sustained")
    o = obs()
    assert c.air(o) == c.sensed_air(o)
    o.pressure_pa = 55000.0                   # the same object with another field: recomputed, not reused
    assert c.air(o) == c.sensed_air(o)
    o2 = obs(amb_temp_c=-5.0)
    assert c.air(o2) == c.sensed_air(o2) != c.sensed_air(o)
    # a demand above the capacity: the cached answer is the capacity, as the uncached one
    hi = obs(thrust_demand_n=5000.0)
    assert c.demand_n(hi) == c._demand_n(hi) < 5000.0
    lo = obs(thrust_demand_n=50.0)
    assert c.demand_n(lo) == c._demand_n(lo) == 50.0


def test_probe_shares_the_read_only_parts_and_leaves_the_controller_untouched():
    c = HaarnController("haarn_fp32", model, RANGE, P, 80.0, 120.0, mode="direct", input_quantities=Q,
                        omega_source="rotor_map", demand_cap="capacity", current_limit_mode="sustained")
    ref = copy.deepcopy(c).actuation(obs(), 0.05)
    a = S._probe_actuation(c, obs())
    assert (a.omega_sp_rpm, a.pitch_deg, a.current_limit_a) == (ref.omega_sp_rpm, ref.pitch_deg, ref.current_limit_a)
    assert c.inference_ms == [] and c.active_ticks == 0 and not c.guard.events   # the copy ran, not c
