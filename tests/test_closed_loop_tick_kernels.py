"""The compiled per-tick pieces of the batched closed loop (issue 15, closed loop >= 1,000 simulated s per s) give the
bits of the numpy / scalar computations they replace: the air of every vehicle, the barometric altitude, the EKF
read-out, the speed loop on the member arrays. The whole loop's equality with one-member batches is
tests/test_control_haarn.py::test_batched_runs_equal_the_per_run_loop; the fused tick's with the per-step loop
tests/test_closed_loop_batch.py."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pipeline.closedloop import harness as S
from pipeline.control import Observation
from pipeline.control.pid import SpeedLoop, speed_duty_rows
from pipeline.physics import air_batch, atmosphere
from pipeline.physics.params import PlantParams
from pipeline.prep.fusion import AltitudeEKF, AltitudeEKFBatch

P = PlantParams()


@pytest.mark.parametrize("temp_c, rh", [(80.0, 100.0), (95.0, 150.0), (10.0, -5.0), (-30.0, 100.0)])
def test_air_density_kernel_equals_air_density_per_vehicle_also_where_the_vapour_is_clamped(temp_c, rh):
    """Hot saturated air at altitude (e_sat > 0.99 p: the clamp), RH outside 0..100 % (the clip)."""
    rng = np.random.default_rng(5)
    h = np.concatenate([rng.uniform(-1000.0, atmosphere.TROPOPAUSE_M, 2000), [-1000.0, 11000.0]])
    p, rho = air_batch.isa_air(h, temp_c, rh)
    ref = np.array([float(atmosphere.air_density(float(x), temp_c, rh)) for x in p])
    assert rho.tobytes() == ref.tobytes()
    assert rho.tobytes() == atmosphere.air_density(p, temp_c, rh).tobytes()
    if temp_c == 95.0:     # the clamp is exercised: e_sat is above 0.99 p at the top of the range
        assert float(atmosphere.saturation_vapour_pressure_pa(temp_c)) > 0.99 * p.min()
    p_out, rho_out = np.empty(len(h)), np.empty(len(h))
    p2, rho2 = air_batch.isa_air(h, temp_c, rh, p_out, rho_out)
    assert p2 is p_out and rho2 is rho_out and p_out.tobytes() == p.tobytes() and rho_out.tobytes() == rho.tobytes()


def test_pressure_altitude_kernel_equals_the_scalar_formula_at_the_edges():
    c, e = atmosphere.T0_K / atmosphere.LAPSE_K_PER_M, 1.0 / atmosphere.PRESSURE_EXPONENT
    p = np.array([0.0, -0.0, -1.0, np.inf, np.nan, 1e-300, 101325.0, 5e5, 61640.0])
    ref = np.array([c * (1.0 - math.pow(x, e)) if x >= 0.0 else math.nan for x in (p / atmosphere.P0_PA).tolist()])
    assert air_batch.pressure_altitude(p).tobytes() == ref.tobytes()


def test_speed_loop_on_member_rows_equals_each_members_speed_loop():
    rng = np.random.default_rng(6)
    b = 11
    loops = [SpeedLoop(P) for _ in range(b)]
    kt = np.array([lp.kt * (1.0 + 0.01 * j) for j, lp in enumerate(loops)])
    for j, lp in enumerate(loops):
        lp.kt = float(kt[j])
    md = np.array([lp.max_duty for lp in loops])
    cmd, integral = np.full((4, b), np.nan), np.zeros(b)
    for step in range(200):
        rows = np.sort(rng.choice(b, size=rng.integers(1, b + 1), replace=False)).astype(np.int64)
        cmd[0] = rng.uniform(0, 7000, b)
        v = rng.choice([44.4, 0.5, np.nan, 40.0], len(rows))
        w = np.where(rng.random(len(rows)) < 0.1, np.nan, rng.uniform(0, 7000, len(rows)))
        ref = [loops[j].duty(float(cmd[0, j]), Observation(1.0, 4000.0, 0.0, 61640.0, 16.0, 10.0, 40.0, float(wq),
                                                             50.0, float(vq), 40.0, 0.0), 0.05)
               for j, vq, wq in zip(rows.tolist(), v, w)]
        speed_duty_rows(loops[0].g, kt, md, cmd, rows, v, w, integral, 0.05)
        assert np.array(ref).tobytes() == cmd[3, rows].tobytes()
        assert integral.tobytes() == np.array([lp.integral for lp in loops]).tobytes()


def test_estimate_kernel_equals_the_filters_step_and_the_loops_read_out():
    """_Batch._estimate (its kernel _estimate_kernel = fusion._batch_estimate) = one AltitudeEKF.step per member (the
    buffer-based ``_step``, not the batch's scalar ``_step_s``) + the read-out the loop applies to it (the barometer's
    altitude while the filter gives none, v = 0 until it is initialised), the filters' buffers bit for bit; the inputs
    as ``_sense`` gives them (rows of the sensed array) and strided (a layout the kernel must read as well)."""
    rng = np.random.default_rng(7)
    b = 6
    ref, got = [AltitudeEKF() for _ in range(b)], AltitudeEKFBatch(b)
    loop = SimpleNamespace(ekf=got, rows=None, sc=SimpleNamespace(dt_ctrl_s=0.05))
    waiting = diverged = 0
    for step in range(400):
        rows = np.sort(rng.choice(b, size=rng.integers(1, b + 1), replace=False)).astype(np.int64)
        sensed = np.full((S._N_SENSED, 2 * len(rows)), np.nan)
        zb = 4000.0 + rng.normal(0, 2, len(rows))
        late = step < 20 or 200 <= step < 210                 # filters still waiting for a first measurement
        zb[rng.random(len(rows)) < (0.7 if late else 0.05)] = np.nan
        if step == 380:
            zb[-1] = -np.inf      # pressure_altitude(inf): that filter's state is no longer finite from here on
        sensed[2, ::2] = np.where(rng.random(len(rows)) < (0.1 if late else 0.3), 4000.0 + rng.normal(0, 3, len(rows)),
                                  np.nan)
        sensed[3, ::2] = rng.uniform(0.6, 2.0, len(rows))
        zg, hd = (sensed[2, ::2], sensed[3, ::2]) if step % 2 else (sensed[2, ::2].copy(), sensed[3, ::2].copy())
        if step in (50, 200):
            ref[int(rows[0])] = AltitudeEKF(baro_bias_m=1.5)
            got.reset(int(rows[0]), 1.5)
        h_ref = np.array([ref[j].step(zb[q], zg[q], hd[q], 0.05) for q, j in enumerate(rows.tolist())])
        v_ref = np.array([ref[j].x[1] if ref[j].initialized else 0.0 for j in rows.tolist()])
        waiting += sum(not ref[j].initialized for j in rows.tolist())
        diverged += int((~np.isfinite(h_ref) & np.isfinite(zb)).sum())
        h_ref = np.where(np.isfinite(h_ref), h_ref, zb)
        loop.rows = rows
        h, v = S._Batch._estimate(loop, dict(z_baro=zb, gps_alt=zg, hdop=hd))
        assert h.tobytes() == h_ref.tobytes() and v.tobytes() == v_ref.tobytes(), step
        assert got._bufs.tobytes() == np.stack([f._buf for f in ref]).tobytes(), step
    assert waiting > 5 and diverged > 5          # both read-out fallbacks were exercised
    h, v = np.empty(1), np.empty(1)
    assert S._estimate_kernel(got._bufs, np.array([b], dtype=np.int64), zb[:1], zg[:1], hd[:1], 0.05, h, v) == 0
    loop.rows = np.array([0, b], dtype=np.int64)
    with pytest.raises(IndexError, match=f"row {b} is not a filter"):
        S._Batch._estimate(loop, dict(z_baro=zb[:2], gps_alt=zg[:2], hdop=hd[:2]))
