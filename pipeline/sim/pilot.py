"""The simulator's pilot: mission profiles and an altitude-hold loop flying the plant on its true state.

Not the project's controller (that lives in ``pipeline/control``): the pilot only has to fly missions that
cover many operating points. Collective duty comes from a cascaded altitude/velocity PI loop,

    v_cmd = v_ref(t) + K_h (h_ref(t) - h),   |v_cmd| <= v_max
    u     = u_0 + K_p e_v + K_i ∫ e_v dt,     e_v = v_cmd - v_z,     u clipped to [0.05, 0.95]

(``u_0`` the trim duty of the first hover); the collective pitch follows a per-segment schedule drawn
from the campaign's pitch range, so that the same thrust is produced at many (ω, δ) pairs; the current
limit is fixed. Per-rotor attitude-control activity is a small zero-sum duty perturbation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .campaigns import FlightCampaign
from .sensors import gauss_markov, poisson_windows


@dataclass(frozen=True)
class Mission:
    """Reference profiles on the simulation grid ``t_s``."""

    t_s: np.ndarray
    alt_ref_m: np.ndarray
    vz_ref_mps: np.ndarray
    pitch_cmd_deg: np.ndarray
    tilt_deg: np.ndarray
    gust_mps: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    segment: np.ndarray          # segment kind per sample


def plan_mission(spec: FlightCampaign, t_s: np.ndarray, rng: np.random.Generator) -> Mission:
    """Repeat the campaign's mission segments, each pass in a shuffled order (durations ×U(0.7, 1.3), a new pitch for each half
    segment) over the whole time grid; gusts: light turbulence everywhere, strong Gauss–Markov gusts plus
    discrete 1-cos gusts in ``gusts`` segments; horizontal drift in ``transport`` segments."""
    n = len(t_s)
    dt = float(t_s[1] - t_s[0]) if n > 1 else 0.01
    h0 = float(spec.site["alt_m"]) + spec.hover_agl_m
    alt = np.empty(n)
    vz = np.zeros(n)
    pitch = np.empty(n)
    tilt = np.zeros(n)
    seg = np.empty(n, dtype=object)
    strong = np.zeros(n, dtype=bool)
    lo, hi = spec.pitch_range_deg
    k, h = 0, h0
    order: list[str] = []
    while k < n:
        if not order:           # each pass through the mission in a new order: short flights see all kinds
            order = [spec.mission[i] for i in rng.permutation(len(spec.mission))]
        kind = order.pop(0)
        if kind in ("climb", "descent"):
            v = spec.climb_mps * rng.uniform(0.7, 1.3) * (1 if kind == "climb" else -1)
            dur = spec.climb_m * rng.uniform(0.7, 1.3) / abs(v)
        else:
            v, dur = 0.0, spec.segment_s * rng.uniform(0.7, 1.3)
        m = min(n - k, max(1, int(round(dur / dt))))
        sl = slice(k, k + m)
        if kind == "descent":                 # never descend below the hover height above ground
            v = max(v, (h0 - h) / (m * dt)) if h > h0 else 0.0
        alt[sl] = h + v * dt * np.arange(1, m + 1)
        vz[sl] = v
        h = float(alt[k + m - 1])
        half = max(1, m // 2)
        pitch[k:k + half] = rng.uniform(lo, hi)
        pitch[k + half:k + m] = rng.uniform(lo, hi)
        if kind == "transport":
            peak = spec.tilt_max_deg * rng.uniform(0.6, 1.0) * rng.choice([-1.0, 1.0])
            ramp = np.clip(np.minimum(np.arange(m), m - 1 - np.arange(m)) * dt / 3.0, 0.0, 1.0)
            tilt[sl] = peak * ramp
        strong[sl] = kind == "gusts"
        seg[sl] = kind
        k += m
    gust = gauss_markov(t_s, 0.3, 2.0, rng) + strong * gauss_markov(t_s, spec.gust_sigma_mps, 3.0, rng)
    for a, b in poisson_windows(float(t_s[0]), float(t_s[-1]) + dt, 1 / 8.0, (1.5, 3.0), rng):
        inside = (t_s >= a) & (t_s < b) & strong
        phase = (t_s[inside] - a) / (b - a)
        gust[inside] += rng.uniform(1.5, 3.5) * rng.choice([-1, 1]) * 0.5 * (1 - np.cos(2 * np.pi * phase))
    heading = np.radians(rng.uniform(0, 360))
    speed = 8.0 * np.sin(np.radians(np.abs(tilt))) / np.sin(np.radians(15.0))
    north = np.cumsum(speed * np.cos(heading) * dt)
    east = np.cumsum(speed * np.sin(heading) * dt)
    return Mission(t_s, alt, vz, pitch, tilt, gust, north, east, seg.astype(str))


@dataclass
class AltitudeHold:
    """Cascaded altitude/velocity PI loop on duty (see module docstring)."""

    trim_duty: float
    k_h: float = 0.8
    v_max: float = 4.0
    k_p: float = 0.06
    k_i: float = 0.03
    integral: float = 0.0

    def duty(self, alt_ref: float, vz_ref: float, alt: float, vz: float, dt_s: float) -> float:
        v_cmd = min(max(vz_ref + self.k_h * (alt_ref - alt), -self.v_max), self.v_max)
        e = v_cmd - vz
        u = self.trim_duty + self.k_p * e + self.k_i * self.integral
        if 0.05 < u < 0.95 or (u >= 0.95 and e < 0) or (u <= 0.05 and e > 0):   # anti-windup
            self.integral += e * dt_s
        return min(max(u, 0.05), 0.95)
