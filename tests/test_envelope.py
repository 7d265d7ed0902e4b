"""The flight envelope (pipeline.closedloop.envelope) and the evaluate section's strict config (issue 11, items 7-8)."""
import numpy as np
import pytest

from pipeline.evaluation import controllers as EC
from pipeline.evaluation import metrics as EM
from pipeline.evaluation import schedule as ES
from pipeline.evaluation.envelope import envelope as evaluation_envelope
from pipeline.closedloop import envelope as EV
from pipeline.physics import quasistatic
from pipeline.physics.params import G0_MPS2, PlantParams


# ------------------------------------------------------------------------------------------- config
@pytest.mark.parametrize("section, key, near", [
    ({"seedz": 3}, "seedz", "seeds"),
    ({"table3": {"treshold_c": 80.0}}, "treshold_c", "threshold_c"),
    ({"table3": {"leap": {"setle_s": 5.0}}}, "setle_s", "settle_s"),
    ({"sweep": {"altitudes": [0, 1000]}}, "altitudes", "altitudes_m"),
    ({"sweep": {"leap": {"leap_sec": 60.0}}}, "leap_sec", "leap_s"),
    ({"guard": {"deadline": 50.0}}, "deadline", "deadline_ms"),
    ({"envelope": {"closedloop": False}}, "closedloop", "closed_loop"),
    ({"envelope": {"leap": {"burst": 1.0}}}, "burst", "burst_s"),
    ({"faults": {"controller": ["pid"]}}, "controller", "controllers"),
])
def test_misspelt_evaluate_key_fails_naming_it_and_the_nearest(section, key, near):
    with pytest.raises(ValueError) as exc:
        ES.stage_config({"evaluate": section})
    msg = str(exc.value)
    assert repr(key) in msg and f"did you mean {near!r}" in msg, msg
    assert "params.yaml evaluate" in msg


def test_evaluate_config_is_the_defaults_and_keeps_partial_nested_sections():
    assert ES.stage_config({}) == ES.DEFAULTS
    cfg = ES.stage_config({"evaluate": {"sweep": {"leap": {"leap_s": 60.0}}, "table3": {"duration_s": 300.0}}})
    assert cfg["sweep"]["leap"] == {"settle_s": 30.0, "leap_s": 60.0, "burst_s": 1.0}     # the sweep's own defaults
    assert cfg["table3"]["duration_s"] == 300.0 and cfg["table3"]["threshold_c"] == 90.0
    with pytest.raises(ValueError, match="expected a mapping"):
        ES.stage_config({"evaluate": {"table1": 5}})


def test_repository_params_pass_the_evaluate_check():
    from pipeline.config import load_params

    cfg = ES.stage_config(load_params())
    assert EV.EnvelopeConfig.from_dict(cfg["envelope"]).closed_loop      # the closed-loop envelope is on by default


# ------------------------------------------------------------------------------------------- helpers
def test_last_zero_interpolates_censors_and_flags():
    assert EV.last_zero([0, 1, 2, 3], [0.3, 0.1, -0.1, -0.3]) == (pytest.approx(1.5), True)
    assert EV.last_zero([0, 1, 2], [0.3, 0.2, 0.1]) == (2.0, False)                     # never fails: censored
    v, br = EV.last_zero([0, 1, 2], [-0.1, -0.2, -0.3])
    assert np.isnan(v) and not br                                                        # fails at the first
    assert EV.last_zero([0, 1, 2], [0.2, np.nan, 0.1]) == (0.0, True)    # a crash fails: the last pass stands
    assert EV.last_zero([0, 1, 2, 3], [0.2, -0.2, 0.3, -0.1])[0] == pytest.approx(0.5)   # the FIRST crossing


def test_refined_static_max_thrust_beats_the_coarse_grid_and_is_feasible():
    P = PlantParams()
    env = quasistatic.isa_environment(4500.0)
    coarse = quasistatic.max_thrust_per_rotor_n(env, P, 80.0, refine=False)
    fine = quasistatic.max_thrust_per_rotor_n(env, P, 80.0)
    assert coarse <= fine < coarse * 1.03
    fixed = quasistatic.max_thrust_per_rotor_n(env, P, 80.0, pitch_deg=P.vehicle.fixed_pitch_deg)
    assert fixed < fine                                               # variable pitch can lift more
    # the ISA wrapper is the coarse grid (Table 2's step demand)
    assert quasistatic.max_thrust_at_isa_n(4500.0, env.temp_c, 40.0, P, 80.0) == coarse


def test_harness_uses_the_physics_helpers():
    """Item 8: the air, the quasi-static leap and the max-thrust helpers live in physics/, the harness uses them."""
    import pipeline.closedloop.harness as S

    assert S._leap is quasistatic.leap
    sc = S.Scenario("x", 3000.0, -4.5, 1.0)
    a, b = S._environment(3000.0, sc, 0.2), quasistatic.isa_environment(3000.0, -4.5, 40.0, 0.2)
    assert (a.density_kgm3, a.pressure_pa, a.gust_mps) == (b.density_kgm3, b.pressure_pa, b.gust_mps)


# ------------------------------------------------------------------------------------------- closed loop
@pytest.fixture(scope="module")
def small_envelope():
    """The closed-loop envelope of the PID and the oracle on a coarse grid (short rig runs, one seed)."""
    cfg = ES.stage_config({}, overrides={"seeds": 1, "envelope": {
        "rig_s": 3.0, "rig_steady_from_s": 2.0, "mass_step_kg": 3.0, "alt_step_m": 3000.0,
        "thermal_duration_s": 60.0, "thermal_mass_step_kg": 6.0, "leap": {"settle_s": 4.0, "leap_s": 20.0,
                                                                           "burst_s": 0.5}}})
    P = PlantParams()
    return evaluation_envelope(cfg, P, P, EC.Models(None, None, None), 0, {}, workers=1, controllers=("pid", "oracle"))


def test_closed_loop_capacity_is_below_the_static_bound_and_pitch_pays(small_envelope):
    env = small_envelope
    for c in ("pid", "oracle"):
        for k in ("mtom_kg_at_4000m", "mtom_kg_at_4500m"):
            cl, st = env[c]["closed_loop"][k], env[c]["static"][k]
            assert np.isfinite(cl) and env["_grid"][c][k]["bracketed"], (c, k, env["_grid"][c][k])
            # the clamped rig cannot beat the steady bound of the policy (1 % slack: a 3 s rig, 3 kg grid)
            assert cl <= st * 1.01, (c, k, cl, st)
    assert env["oracle"]["closed_loop"]["mtom_kg_at_4500m"] > env["pid"]["closed_loop"]["mtom_kg_at_4500m"] + 1.0
    # the PID's sea-level map and acceleration clamp cap its ceiling far below the static fixed-pitch one
    assert env["pid"]["closed_loop"]["ceiling_m_at_50kg"] < env["pid"]["static"]["ceiling_m_at_50kg"] - 2000.0
    g = env["_mtom_gain_4500m"]
    assert g["best_fixed"] == "pid" and g["share_of_oracle_gain_pct"]["oracle"] == pytest.approx(100.0)
    assert set(env["pid"]["closed_loop"]) == set(EV.KEYS) == set(env["pid"]["static"])


def test_capacity_margin_is_the_delivered_thrust_over_weight():
    import pandas as pd
    from pipeline.closedloop.harness import RunResult

    t = np.arange(0.0, 3.0, 0.05)
    ticks = pd.DataFrame({"t_s": t, "thrust_n": np.where(t >= 1.0, 1.1 * 80.0 * G0_MPS2, 0.0), "leap": False})
    r = RunResult("x", "pid", 0, ticks, None, {}, {}, [], 0.0, False)
    assert EV.capacity_margin([r], 80.0, 1.0) == pytest.approx(0.1)
    crashed = RunResult("x", "pid", 0, ticks, None, {}, {}, [], 0.0, True)
    assert np.isnan(EV.capacity_margin([r, crashed], 80.0, 1.0))


def test_envelope_markdown_shows_closed_loop_beside_static(small_envelope):
    from pipeline.evaluation.report import envelope_markdown

    md = "\n".join(envelope_markdown(small_envelope))
    assert "closed loop" in md and "static" in md and "Method: Closed loop: can the controller hold altitude" in md
    assert "| pid |" in md and "| oracle |" in md


def test_rig_capacity_answers_the_free_hover_question():
    """The criterion is the question: 1.5 kg below the PID's rig capacity a free hover (altitude hold, no gusts)
    climbs back once its loop is on the clamp; 1.5 kg above it sinks steadily."""
    from pipeline.control.pid import PidController
    from pipeline.closedloop.harness import Scenario, run_batch

    P = PlantParams()
    alt, temp = 4500.0, float(quasistatic.isa_environment(4500.0).temp_c)
    a_max = EV._a_max_mps2()

    def margin(m):
        sc = Scenario("rig", alt, temp, 4.0, mode="rig", mass_kg=m, step_at_s=0.0,
                      step_thrust_n=m * (G0_MPS2 + a_max) / 6, gust_sigma_mps=0.0, tether_voltage_v=44.4)
        return EV.capacity_margin(run_batch(sc, [(PidController(P, 80.0), 0)], P, model_params=P), m, 2.5)

    m_lo, m_hi = 84.0, 90.0
    cap = m_lo + (m_hi - m_lo) * margin(m_lo) / (margin(m_lo) - margin(m_hi))
    for m, sign in ((cap - 1.5, 1.0), (cap + 1.5, -1.0)):
        sc = Scenario("hover", alt, temp, 40.0, mass_kg=m, gust_sigma_mps=0.0, tether_voltage_v=44.4)
        r = run_batch(sc, [(PidController(P, 80.0), 0)], P, model_params=P)[0]
        climb = EM._climb_rate(r.ticks[r.ticks.t_s >= 25.0])
        assert sign * climb > 0.05, (m, cap, climb)


def test_the_thermal_rule_is_counted_at_every_envelope_point(monkeypatch):
    """``envelope._grid.<ctrl>.<figure>.thermal_steer_ticks``: per grid point, the sum over the seeds of the runs'
    ``thermal_steer_ticks`` (review 11c: haarn's rule acted in the thermal-mass hovers, uncounted)."""
    import pandas as pd
    from pipeline.closedloop import envelope as CE
    from pipeline.closedloop.harness import RunResult, Scenario

    pts = [(k, x, Scenario(f"{k}_{x}", 4500.0, 5.0, 10.0, mass_kg=50.0)) for k in EV.KEYS for x in (1.0, 2.0)]
    monkeypatch.setattr(CE, "envelope_points", lambda static, ecfg, cfg: pts)
    t = np.arange(0.0, 3.0, 0.05)
    ticks = pd.DataFrame({"t_s": t, "thrust_n": 60.0 * G0_MPS2, "leap": False, "alt_m": 4500.0,
                          "surface_meas_c": 70.0})

    def run_units(units):
        out = []
        for sc, members in units:
            steer = 7 if sc.name.startswith("thermal") else 0
            out.append([RunResult(sc.name, c, s, ticks, None, {}, {}, [], 0.0, False,
                                  conflicts=({"thermal_steer_ticks": steer * (1 + (sc.name[-3:] == "2.0"))}
                                             if c == "haarn_fp32" else {}))
                        for c, s in members])
        return out

    cfg = ES.stage_config({}, overrides={"seeds": 2})
    ecfg = CE.EnvelopeConfig.from_dict(cfg.get("envelope"))
    _, detail = CE.closed_loop_envelope(("haarn_fp32", "pid"), {}, run_units, ecfg, cfg, [1, 2])
    th = "thermal_mass_kg_4500m_5c"
    seeds = max(1, min(ecfg.thermal_seeds, 2))                     # the thermal hovers fly the first thermal_seeds
    assert detail["haarn_fp32"][th]["thermal_steer_ticks"] == [7 * seeds, 14 * seeds]
    assert detail["pid"][th]["thermal_steer_ticks"] == [0, 0]
    assert detail["haarn_fp32"]["mtom_kg_at_4500m"]["thermal_steer_ticks"] == [0, 0]
