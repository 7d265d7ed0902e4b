"""The flight envelope (issue 11): per controller the closed-loop ceiling at 50 kg, MTOM at 4000 / 4500 m and the
30-min thermal mass beside the static bound of its pitch policy (``pipeline.closedloop.envelope``), the MTOM
gain at 4500 m over the best fixed-pitch baseline, the method in words, the grid's margins and the cost."""
from __future__ import annotations

import resource
import time

import numpy as np

from ..closedloop import envelope as EV
from ..physics.params import NOMINAL_BUS_V, PlantParams
from . import runner
from .controllers import Models
from .schedule import CONTROLLERS, HAARN_CONTROLLERS, run_seeds


def envelope(cfg: dict, calibrated: PlantParams, true_params: PlantParams, models: Models, base_seed: int,
             fusion: dict | None, workers: int, controllers=CONTROLLERS) -> dict:
    """``evaluate.json.envelope.<controller>.{closed_loop, static}`` (pipeline.closedloop.envelope), the MTOM
    gain at 4500 m over the best fixed-pitch baseline, the method, the grid's margins and the wall time."""

    t0, c0 = time.perf_counter(), _cpu_s()
    ecfg = EV.EnvelopeConfig.from_dict(cfg.get("envelope"))
    names = [c for c in controllers if c not in HAARN_CONTROLLERS or getattr(models, c) is not None]
    thr = float(cfg["table3"]["threshold_c"])
    ilim = float(cfg["static_current_limit_a"])
    by_policy = {}      # the static figures depend only on the pitch policy: fixed or variable
    for c in names:
        pol = c in EV.FIXED_PITCH
        if pol not in by_policy:
            by_policy[pol] = EV.static_envelope(c, true_params, ecfg, thr, ilim)
    static = {c: dict(by_policy[c in EV.FIXED_PITCH]) for c in names}
    cl = {c: {k: float("nan") for k in EV.KEYS} for c in names}
    detail: dict = {}
    seeds = run_seeds(base_seed, max(1, min(ecfg.seeds, int(cfg["seeds"]))))
    if ecfg.closed_loop:
        def pool(units):
            """All test points in one pool, longest first (the thermal hovers), results in the given order."""
            runner.share(cfg, calibrated, true_params, models, fusion)
            return runner.run_batches(units, "evaluate envelope batch", 10, workers)
        cl, detail = EV.closed_loop_envelope(names, static, pool, ecfg, cfg, seeds)
    out: dict = {c: {"closed_loop": cl[c], "static": static[c]} for c in names}
    fixed = [c for c in names if c in EV.FIXED_PITCH]
    out["_method"] = (
        "Closed loop: can the controller hold altitude at this mass? At the envelope's edge the altitude hold sits "
        "on its clamp and demands m(g + a_max)/n; the vehicle holds iff the thrust the controller then delivers "
        "covers the weight. Each test point is that situation in the harness's rig mode (vehicle clamped, v_z = 0, "
        "full loop otherwise: sensors, EKF, controller built for m, speed loop, true plant), demand stepped at "
        f"t = 0, mean thrust over {ecfg.rig_steady_from_s:g}-{ecfg.rig_s:g} s, {len(seeds)} common-random-number "
        f"seed(s), gusts σ = {ecfg.gust_sigma_mps:g} m/s (capacity, not gust rejection); the figure is the zero of "
        "the margin n·T/(m g) − 1, interpolated linearly on a grid shared by all controllers "
        f"({ecfg.mass_step_kg:g} kg; {ecfg.alt_step_m:g} m from {ecfg.alt_min_m:g} m to 11 000 m). Thermal mass: "
        f"{ecfg.thermal_duration_s / 60:g}-min free hovers with quasi-static leaps ({ecfg.leap['settle_s']:g} s "
        f"settle, {ecfg.leap['leap_s']:g} s leaps, {ecfg.leap['burst_s']:g} s bursts), "
        f"{max(1, min(ecfg.thermal_seeds, len(seeds)))} seed(s), {ecfg.thermal_mass_step_kg:g} kg grid, the peak "
        f"PT1000 reading interpolated to {thr:g} °C (a run that ends more than {ecfg.thermal_alt_band_m:g} m below "
        "its start cannot hover there and fails). All test points of all controllers run in one pool of batches "
        "(one batch of vehicles per point), no bisection. Static: the steady-state capability of each pitch policy "
        f"on the true plant. ISA air, tether {NOMINAL_BUS_V:g} V (pipeline/closedloop/envelope.py)." if ecfg.closed_loop else
        "Static only (evaluate.envelope.closed_loop: false): the steady-state capability of each pitch policy on "
        f"the true plant, ISA air, tether {NOMINAL_BUS_V:g} V (pipeline/closedloop/envelope.py).")
    out["_grid"] = detail
    # what `haarn` flies at the clamped demand of the envelope's test points (the reports say whose set-point it is)
    out["_haarn_demand_cap"] = cfg.get("haarn_demand_cap")
    if fixed:
        for mode in ("closed_loop", "static"):
            vals = {c: out[c][mode]["mtom_kg_at_4500m"] for c in fixed}
            best = max(vals, key=lambda c: vals[c] if np.isfinite(vals[c]) else -1.0)
            base = vals[best]
            gain = {c: out[c][mode]["mtom_kg_at_4500m"] - base for c in names if c not in fixed}
            og = gain.get("oracle", float("nan"))
            share = {c: (100.0 * g / og if np.isfinite(og) and og > 0 else float("nan")) for c, g in gain.items()}
            out.setdefault("_mtom_gain_4500m", {})[mode] = {
                "best_fixed": best, "best_fixed_mtom_kg": base, "gain_kg": gain, "share_of_oracle_gain_pct": share,
                "haarn_share_of_oracle_gain_pct": share.get("haarn_fp32", float("nan"))}
        out["_mtom_gain_4500m"].update(out["_mtom_gain_4500m"]["closed_loop"])
    out["_wall_s"] = time.perf_counter() - t0
    out["_cpu_s"] = _cpu_s() - c0          # this process and its (reaped) pool workers: load-independent cost
    return out


def _cpu_s() -> float:

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime
