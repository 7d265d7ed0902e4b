"""The optimality audit of the labels (paper §3.2): a continuous optimizer independent of the grid search
(bounded Brent in δ, ω by ``brentq`` to machine precision) re-checks a sample of labels; the metrics carry the
largest ETE gap (``optimality_gap_max_pct``) and the infeasible flags it disagrees with."""
from __future__ import annotations

import numpy as np

from ..physics import plant, rotor
from ..physics.params import G0_MPS2, PlantParams
from .problem import LabelInputs


def continuous_best_power(k: int, inp: LabelInputs, params: PlantParams, n_starts: int = 6,
                          current_cap_a: float = np.inf) -> float:
    """Least bus power delivering exactly T_req for sample ``k``, by a continuous optimizer independent of the
    grid search: bounded Brent in delta from ``n_starts`` sub-intervals of the pitch range, omega solved by
    ``brentq`` to machine precision at each delta; an infeasible point costs +1e9 (so >= 1e9 means none)."""
    # lazy: scipy.optimize costs ~0.7 s to import; label_table imports this module (through labels.run) and
    # never audits
    from scipy import optimize

    treq, rho, tc = float(inp.thrust_req_n[k]), float(inp.density_kgm3[k]), float(inp.temp_c[k])

    def cost(d):
        f = lambda w: float(rotor.rotor_loads(w, d, rho, tc, params.rotor).thrust_n) - treq
        if f(12000.0) < 0:
            return 2e9
        w = optimize.brentq(f, 100.0, 12000.0, xtol=1e-10, rtol=1e-13)
        op = plant.steady_state(w, d, rho, tc, inp.motor_temp_c[k], inp.bus_voltage_v[k], params,
                                current_limit_a=current_cap_a)
        return float(op.p_elec_w) + (0.0 if bool(op.feasible) else 1e9)

    edges = np.linspace(params.rotor.pitch_min_deg, params.rotor.pitch_max_deg, n_starts + 1)
    return min(optimize.minimize_scalar(cost, bounds=(a, b), method="bounded", options={"xatol": 1e-5}).fun
               for a, b in zip(edges[:-1], edges[1:]))


def optimality_gaps(inp: LabelInputs, out: dict, params: PlantParams, idx) -> dict:
    """ETE gap (%) of the continuous optimizer over the label at samples ``idx`` (positive: label beaten);
    and whether the optimizer agrees with every infeasible flag."""
    gaps, disagree, errors = [], 0, {}
    reasons = out.get("label_reason")
    for k in idx:
        # a label the thermal limit bound is audited under the same cap
        cap = float(out["current_limit_a"][k]) if reasons is not None and reasons[k] == "thermal_bound" else np.inf
        try:
            best = continuous_best_power(int(k), inp, params, current_cap_a=cap)
        except (ValueError, ArithmeticError) as exc:   # e.g. brentq: f(a) and f(b) must have different signs
            reason = f"{type(exc).__name__}: {str(exc)[:80]}"
            errors[reason] = errors.get(reason, 0) + 1
            continue
        if not out["label_feasible"][k]:
            disagree += int(best < 1e9)
            continue
        ete = inp.thrust_req_n[k] / G0_MPS2 * 1000.0 / best
        gaps.append((ete / out["ete_opt_g_per_w"][k] - 1.0) * 100.0)
    return {"checked": len(idx) - sum(errors.values()), "gaps_pct": gaps, "max_pct": max(gaps) if gaps else None,
            "infeasible_disagreements": disagree, "audit_errors": errors}
