"""ONE capacity rule for every variable-pitch controller that flies a set-point search or a learned map (`haarn`,
the oracle): when the thrust demand is more than the vehicle can deliver, fly the MAX-THRUST set-point.

    T_dem > T_cap  →  (ω_sp, δ) = argmax_{ω, δ feasible} T(ω, δ)   (physics.quasistatic.max_thrust_point)

on the controller's OWN plant model, in its OWN estimate of the air, at its motor-temperature reading, bus voltage
and current limit — the same function, the same grid, the same binning for every controller; what differs is only
what each controller knows:

* `haarn` — the CALIBRATED plant (models/plant_calibrated.json) and the SENSED air (barometer pressure, ambient
  temperature and humidity: ``HaarnController.sensed_air``), the PT1000 reading: no truth;
* the oracle — the TRUE plant and the true air, motor temperature and voltage (it is the truth-fed reference: its
  set-point search sees the same truth).

Why the max-thrust point and not the demand capped at T_cap: a demand beyond the plant has no ETE optimum (no point
delivers it); the least-power point of the search at T_cap, or a learned collective for T_cap, is not the point
that gives the most thrust under the current limit. At 4500 m the most thrust sits on a sharp corner where the
current limit meets the tip-Mach limit (true plant, −14 °C, 80 A: 148.1 N at 7.5° / 4491 rpm; 143.8 N at 8.25°,
where `haarn`'s network put the collective for the capped demand; measured, docs/evaluation.md). The rule knows the
corner from the plant model; the network, trained on ETE-optimal labels of feasible demands, does not.

Binning (memoised): density 1e-3 kg/m³, air temperature 1 °C, motor temperature 5 °C, voltage 1 V; the current limit
is the controller's static one. The search is the refined one (1 rpm, 0.05° around the 25 rpm × 0.5° best point).
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile

import numpy as np

from ..physics import plant, quasistatic
from ..physics.params import NOMINAL_BUS_V, PlantParams

_MEMO: dict = {}
_MEMO_MAX = 200_000
# The directory the processes of one worker pool share their memo misses in (:func:`shared_memo`), or None.
_SHARED_DIR: list = [None]
_PREFIX = "haarn_capacity_"


@contextlib.contextmanager
def shared_memo():
    """While open, :meth:`CapacityRule.point`'s memo misses are also kept in a fresh temporary directory that the
    processes forked meanwhile (the evaluation's worker pool, ``evaluation.runner.run_units``) read before they
    compute one: a point is computed about once per pool, not once per worker (the search is a deterministic
    function of its key, so a point read is the bits its computation gives). Removed on exit; one left by a process
    that was killed (no exit) is removed by the next call once that process is gone."""
    base = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()
    _remove_orphans(base)
    d = tempfile.mkdtemp(prefix=f"{_PREFIX}{os.getpid()}_", dir=base)
    prev, _SHARED_DIR[0] = _SHARED_DIR[0], d
    try:
        yield d
    finally:
        _SHARED_DIR[0] = prev
        shutil.rmtree(d, ignore_errors=True)


def _remove_orphans(base: str) -> None:
    """Remove the :func:`shared_memo` directories under ``base`` whose creating process no longer exists."""
    for name in os.listdir(base):
        pid = name[len(_PREFIX):].split("_")[0]
        if name.startswith(_PREFIX) and pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(os.path.join(base, name), ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True                                                         # exists, not ours to signal
    return True


def _shared_path(params: PlantParams, current_limit_a: float, k: tuple) -> str | None:
    d = _SHARED_DIR[0]
    if d is None:
        return None
    name = hashlib.sha1(repr((params, current_limit_a, k)).encode()).hexdigest()   # repr: floats exactly
    return os.path.join(d, name)


def _shared_read(path: str | None):
    if path is None:
        return None
    try:
        with open(path) as f:
            return tuple(float(x) for x in f.read().split())
    except (OSError, ValueError):
        return None


def _shared_write(path: str | None, point: tuple) -> None:
    if path is None:
        return
    with contextlib.suppress(OSError):
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "w") as f:
            f.write(" ".join(repr(float(x)) for x in point))
        os.replace(tmp, path)                                                          # atomic: whole or absent


class CapacityRule:
    """The max-thrust set-point of ``params`` at ``current_limit_a`` (see the module docstring)."""

    def __init__(self, params: PlantParams, current_limit_a: float):
        self.params = params
        self.current_limit_a = float(current_limit_a)

    @staticmethod
    def key(density_kgm3: float, temp_c: float, motor_temp_c: float, voltage_v: float) -> tuple:
        tm = motor_temp_c if np.isfinite(motor_temp_c) else temp_c
        v = voltage_v if np.isfinite(voltage_v) and voltage_v > 1.0 else NOMINAL_BUS_V
        return (round(float(density_kgm3), 3), round(float(temp_c)), round(float(tm) / 5.0), round(float(v)))

    def point(self, density_kgm3: float, temp_c: float, motor_temp_c: float,
              voltage_v: float) -> tuple[float, float, float]:
        """(T_cap N per rotor, ω rpm, δ °): the max-thrust set-point in these conditions (binned); NaNs if the air
        is unknown or no point is feasible."""
        if not (np.isfinite(density_kgm3) and density_kgm3 > 0 and np.isfinite(temp_c)):
            return float("nan"), float("nan"), float("nan")
        k = self.key(density_kgm3, temp_c, motor_temp_c, voltage_v)
        mk = (id(self.params), self.current_limit_a) + k
        hit = _MEMO.get(mk)
        if hit is None:
            path = _shared_path(self.params, self.current_limit_a, k)
            got = _shared_read(path)
            if got is None or len(got) != 3:
                env = plant.Environment(k[0], float(k[1]), float("nan"))
                t, w, d = quasistatic.max_thrust_point(env, self.params, self.current_limit_a, float(k[3]),
                                                        motor_temp_c=k[2] * 5.0)
                got = (t, w, d) if t > 0.0 else (float("nan"),) * 3
                _shared_write(path, got)
            hit = (got, self.params)                                       # keep the params alive with their id
            if len(_MEMO) < _MEMO_MAX:
                _MEMO[mk] = hit
        return hit[0]

    def setpoint(self, density_kgm3: float, temp_c: float, motor_temp_c: float,
                 voltage_v: float) -> tuple[float, float]:
        """(ω_sp, δ) to fly at capacity: the binned :meth:`point`'s collective, and its speed lowered in 1-rpm steps
        (up to 30) to the first one feasible in the EXACT conditions (the point sits on the current and tip-Mach
        limits, which a binned density or temperature can move by a few rpm)."""
        t, w, d = self.point(density_kgm3, temp_c, motor_temp_c, voltage_v)
        if not np.isfinite(t):
            return float("nan"), float("nan")
        tm = motor_temp_c if np.isfinite(motor_temp_c) else temp_c
        v = voltage_v if np.isfinite(voltage_v) and voltage_v > 1.0 else NOMINAL_BUS_V
        air = (float(density_kgm3), float(temp_c), float(tm), float(v))
        # the 31 speeds w, w-1, …, w-30 in two calls: the binned point's own speed first (feasible in most ticks:
        # one element instead of 31), the other 30 only when it is not. steady_state is elementwise (the same
        # bits for an element alone or in any array: tests/test_capacity_setpoint.py), so the first feasible
        # speed is the one the 31-speed call finds.
        for ws in (w - np.arange(0.0, 1.0), w - np.arange(1.0, 31.0)):
            ok = self._feasible(ws, d, air)
            if ok.any():
                return float(ws[int(np.argmax(ok))]), d
        return w, d

    def _feasible(self, omega_rpm: np.ndarray, pitch_deg: float, air: tuple) -> np.ndarray:
        """The steady-state feasibility of the speeds ``omega_rpm`` at ``pitch_deg`` in ``air`` (ρ, T_air, T_motor,
        V_bus) at the rule's current limit."""
        return np.asarray(plant.steady_state(omega_rpm, pitch_deg, *air, self.params,
                                             current_limit_a=self.current_limit_a).feasible, bool)

    def at_capacity(self, thrust_demand_n: float, density_kgm3: float, temp_c: float, motor_temp_c: float,
                    voltage_v: float) -> tuple[float, float] | None:
        """(ω_sp, δ) of the max-thrust set-point (:meth:`setpoint`) if the demand exceeds the capacity T_cap,
        else None."""
        t = self.point(density_kgm3, temp_c, motor_temp_c, voltage_v)[0]
        if np.isfinite(t) and np.isfinite(thrust_demand_n) and thrust_demand_n > t:
            return self.setpoint(density_kgm3, temp_c, motor_temp_c, voltage_v)
        return None
