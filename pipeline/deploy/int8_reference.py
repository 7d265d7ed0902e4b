"""Integer-only HAARN INT8 inference in numpy, bit for bit what the generated C (and CMSIS-NN) computes.

Quantized tensors follow the TFLite/CMSIS-NN convention ``real = scale · (q − zero_point)``:

* activations int8, per-tensor asymmetric (scale s_a, zero point z_a ∈ [−128, 127]);
* weights int8, per output channel symmetric (scale s_w[c], zero point 0), BatchNorm folded in;
* biases int32 at scale s_in · s_w[c] (zero point 0).

One fully connected layer (``arm_fully_connected_per_channel_s8``), for output channel c:

    acc[c] = b_q[c] + Σ_k W_q[c,k] · (x_q[k] − z_in)                      int32 accumulator
    y_q[c] = clamp(requantize(acc[c], M0[c], n[c]) + z_out, act_min, 127)  int8

where the real multiplier M[c] = s_in·s_w[c]/s_out = M0[c]·2^(n[c]−31), M0 ∈ [2³⁰, 2³¹) a Q31 integer
(TFLite ``QuantizeMultiplier``), and ``requantize`` is CMSIS-NN's ``arm_nn_requantize`` without
``CMSIS_NN_USE_SINGLE_ROUNDING``: ``divide_by_power_of_two(doubling_high_mult_no_sat(acc·2^max(n,0), M0),
max(−n,0))`` — a rounding (ties up) high multiply followed by a rounding (ties away from zero) shift. A
fused ReLU is the clamp at act_min = z_out.

Around the integer core, two float32 steps run on the Cortex-M7's FPU (identical IEEE single ops, in the
same order, in numpy and in C; C compiled without FMA contraction, which ``-std=c99`` implies in GCC):

* input: t = (x − x_min)·a with a = 1/((x_max − x_min)·s_in) (min-max normalisation and quantisation in one
  scale), clamped to [−512, 512] (NaN → −512), rounded half away from zero, + z_in, clamped to int8;
* output: ω_opt and δ_pitch = float32(y_q[c] − z_out[c])·k[c] + y_min[c] with k[c] = s_out[c]·(y_max − y_min)[c];
  I_limit = LUT[y_q[2] + 128], a 256-entry float32 table of I_min + (I_max − I_min)·σ(s_out[2]·(q − z_out[2]))
  (so no ``expf`` is needed and the sigmoid is exact to float32 rounding).

The output layer is quantised **per output channel** (scale s_out[c] and zero point z_out[c] of its own
calibration range): its three outputs have unrelated ranges (the I_limit logit spans several units, the
normalised ω and δ about one), and one per-tensor scale would give δ_pitch the resolution of the logit's range
(measured on the committed model: 0.75° per code, the main INT8 error). The kernel stays the per-channel one
above with output offset 0: the zero point is folded into the int32 bias, b_q[c] = round((b[c] + z_out[c]·
s_out[c]) / (s_in·s_w[c])) (the bias in real units shifted by z_out[c] codes, exact to one accumulator LSB,
i.e. to s_in·s_w[c]/s_out[c] ≪ 1 code). ``Int8Model.output_zero_point`` / ``output_scale`` are then arrays of
n_out values (a scalar, the per-tensor case, is broadcast).

``load_int8_reference(folder)`` returns a callable (N,7) float -> (N,3) float64 physical outputs; its
``.codes(x)`` gives the int8 input and output codes. The parameters live in ``haarn_int8.npz``.
"""
from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import atomicio

NPZ_NAME = "haarn_int8.npz"
INPUT_CLAMP = 512.0


@dataclass(frozen=True)
class Int8Layer:
    weight: np.ndarray        # int8 (out, in)
    bias: np.ndarray          # int32 (out,)
    multiplier: np.ndarray    # int32 (out,) Q31 M0
    shift: np.ndarray         # int32 (out,) n (left shift if > 0, right shift −n if < 0)
    input_zero_point: int
    output_zero_point: int
    act_min: int
    act_max: int


@dataclass(frozen=True)
class Int8Model:
    layers: tuple[Int8Layer, ...]
    input_min: np.ndarray      # float32 (7,)  x_min
    input_gain: np.ndarray     # float32 (7,)  a = 1/((x_max − x_min)·s_in)
    input_zero_point: int
    input_scale: float         # s_in (for documentation / torch comparison)
    output_scale: Any          # s_out of the last layer: float (per tensor) or (n_out,) float64 (per channel)
    output_zero_point: Any     # z_out of the last layer: int (per tensor) or (n_out,) int32 (per channel)
    output_gain: np.ndarray    # float32 (2,)  k = s_out[c]·(y_max − y_min)[c]
    output_offset: np.ndarray  # float32 (2,)  y_min
    current_lut: np.ndarray    # float32 (256,) I_limit for q = −128..127
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_inputs(self) -> int:
        return int(self.layers[0].weight.shape[1])

    @property
    def n_outputs(self) -> int:
        return int(self.layers[-1].weight.shape[0])

    @property
    def output_zero_points(self) -> np.ndarray:
        """(n_out,) int32 z_out[c] of the output codes (a per-tensor zero point broadcast)."""
        return np.broadcast_to(np.asarray(self.output_zero_point, np.int32).reshape(-1), (self.n_outputs,)).copy()

    @property
    def output_scales(self) -> np.ndarray:
        """(n_out,) float64 s_out[c] of the output codes (a per-tensor scale broadcast)."""
        return np.broadcast_to(np.asarray(self.output_scale, np.float64).reshape(-1), (self.n_outputs,)).copy()

    def weight_bytes(self) -> int:
        return int(sum(l.weight.size for l in self.layers))

    def constant_bytes(self) -> dict[str, int]:
        """Bytes of every constant table the C artifact stores in flash."""
        return {"weights_int8": self.weight_bytes(),
                "biases_int32": int(sum(4 * l.bias.size for l in self.layers)),
                "requant_multiplier_shift_int32": int(sum(8 * l.multiplier.size for l in self.layers)),
                "io_scaling_float32": int(4 * (self.input_min.size + self.input_gain.size
                                               + self.output_gain.size + self.output_offset.size)),
                "output_zero_points_int32": int(4 * self.output_gain.size),
                "current_lut_float32": int(4 * self.current_lut.size)}


def quantize_multiplier(real: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TFLite ``QuantizeMultiplier``: real = M0·2^(n−31), M0 ∈ [2³⁰, 2³¹) (int32), n integer."""
    real = np.asarray(real, np.float64)
    if np.any(real < 0) or not np.all(np.isfinite(real)):
        raise ValueError("requantisation multipliers must be finite and non-negative")
    mant, exp = np.frexp(real)
    q = np.round(mant * (1 << 31)).astype(np.int64)
    carry = q == (1 << 31)
    q = np.where(carry, q // 2, q)
    exp = np.where(carry, exp + 1, exp)
    tiny = (exp < -31) | (real == 0)
    q = np.where(tiny, 0, q)
    exp = np.where(tiny, 0, exp)
    return q.astype(np.int32), exp.astype(np.int32)


def requantize(acc: np.ndarray, multiplier: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Vectorised ``arm_nn_requantize`` (double rounding), int32 in, int32 out."""
    acc = np.asarray(acc, np.int64)
    left = np.maximum(shift, 0).astype(np.int64)
    right = np.maximum(-shift, 0).astype(np.int64)
    val = (acc << left).astype(np.int32).astype(np.int64)          # C: val * (1 << LEFT_SHIFT(shift)), int32
    high = ((val * multiplier.astype(np.int64) + (1 << 30)) >> 31).astype(np.int32).astype(np.int64)
    mask = (np.int64(1) << right) - 1
    remainder = high & mask
    result = high >> right
    threshold = (mask >> 1) + (result < 0)
    return (result + (remainder > threshold)).astype(np.int32)


def fully_connected(x_q: np.ndarray, layer: Int8Layer) -> np.ndarray:
    """(N, in) int8 -> (N, out) int8, int32 accumulation (``arm_fully_connected_per_channel_s8``)."""
    x = x_q.astype(np.int32) - np.int32(layer.input_zero_point)
    acc = x @ layer.weight.astype(np.int32).T + layer.bias.astype(np.int32)
    y = requantize(acc, layer.multiplier, layer.shift) + np.int32(layer.output_zero_point)
    return np.clip(y, layer.act_min, layer.act_max).astype(np.int8)


def quantize_inputs(x: np.ndarray, model: Int8Model) -> np.ndarray:
    """float32 physical inputs -> int8 codes (min-max normalisation folded into the input scale)."""
    x = np.asarray(x, np.float32)
    t = (x - model.input_min) * model.input_gain                         # float32, two roundings, as C
    t = np.where(t > np.float32(-INPUT_CLAMP), t, np.float32(-INPUT_CLAMP))   # NaN -> -INPUT_CLAMP
    t = np.where(t < np.float32(INPUT_CLAMP), t, np.float32(INPUT_CLAMP))
    half = np.where(t >= 0, np.float32(0.5), np.float32(-0.5))
    r = np.trunc(t + half).astype(np.int32)                              # C: (int32_t)(t ± 0.5f)
    return np.clip(r + np.int32(model.input_zero_point), -128, 127).astype(np.int8)


def core_codes(x_q: np.ndarray, model: Int8Model) -> np.ndarray:
    h = np.asarray(x_q, np.int8)
    for layer in model.layers:
        h = fully_connected(h, layer)
    return h


def dequantize_outputs(y_q: np.ndarray, model: Int8Model) -> np.ndarray:
    """int8 output codes -> float32 physical (ω_opt rpm, δ_pitch deg, I_limit A)."""
    y_q = np.asarray(y_q, np.int8)
    centred = (y_q[:, :2].astype(np.int32) - model.output_zero_points[:2]).astype(np.float32)
    lin = centred * model.output_gain + model.output_offset
    current = model.current_lut[y_q[:, 2].astype(np.int32) + 128]
    return np.concatenate([lin, current[:, None]], axis=1).astype(np.float32)


def save_int8_model(model: Int8Model, path: str | Path) -> Path:


    arrays: dict[str, np.ndarray] = {
        "input_min": model.input_min, "input_gain": model.input_gain, "output_gain": model.output_gain,
        "output_offset": model.output_offset, "current_lut": model.current_lut,
        "scalars": np.array([model.input_zero_point, int(model.output_zero_points[0]), len(model.layers)], np.int32),
        "scales": np.array([model.input_scale, float(model.output_scales[0])], np.float64),
        "output_zero_points": model.output_zero_points, "output_scales": model.output_scales,
        "meta_json": np.frombuffer(json.dumps(model.meta, sort_keys=True).encode(), np.uint8)}
    for i, l in enumerate(model.layers):
        arrays[f"l{i}_weight"] = l.weight
        arrays[f"l{i}_bias"] = l.bias
        arrays[f"l{i}_multiplier"] = l.multiplier
        arrays[f"l{i}_shift"] = l.shift
        arrays[f"l{i}_params"] = np.array([l.input_zero_point, l.output_zero_point, l.act_min, l.act_max], np.int32)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomicio.write_bytes(path, buf.getvalue())


def load_int8_model(path: str | Path) -> Int8Model:
    path = Path(path)
    if path.is_dir() or path.suffix != ".npz":
        path = path / NPZ_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no HAARN INT8 parameters (run `dvc repro quantize`)")
    with np.load(path, allow_pickle=False) as z:
        need = ["input_min", "input_gain", "output_gain", "output_offset", "current_lut", "scalars", "scales"]
        missing = [k for k in need if k not in z.files]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing}")
        in_zp, out_zp, n_layers = (int(v) for v in z["scalars"])
        layers = []
        for i in range(n_layers):
            izp, ozp, amin, amax = (int(v) for v in z[f"l{i}_params"])
            layers.append(Int8Layer(z[f"l{i}_weight"].astype(np.int8), z[f"l{i}_bias"].astype(np.int32),
                                    z[f"l{i}_multiplier"].astype(np.int32), z[f"l{i}_shift"].astype(np.int32),
                                    izp, ozp, amin, amax))
        meta = json.loads(bytes(z["meta_json"]).decode()) if "meta_json" in z.files else {}
        out_scale: Any = float(z["scales"][1])
        if "output_zero_points" in z.files:          # per-channel output (files before it: one zero point)
            out_zp = z["output_zero_points"].astype(np.int32)
            out_scale = z["output_scales"].astype(np.float64)
        return Int8Model(tuple(layers), z["input_min"].astype(np.float32), z["input_gain"].astype(np.float32),
                         in_zp, float(z["scales"][0]), out_scale, out_zp,
                         z["output_gain"].astype(np.float32), z["output_offset"].astype(np.float32),
                         z["current_lut"].astype(np.float32), meta)


def check_accumulator_bounds(model: Int8Model) -> None:
    """Refuse a model whose int32 accumulator (or left-shifted value) could overflow for any int8 input."""
    for i, l in enumerate(model.layers):
        worst = np.abs(l.weight.astype(np.int64)).sum(1) * (127 + abs(l.input_zero_point) + 1) + np.abs(l.bias.astype(np.int64))
        worst = worst << np.maximum(l.shift, 0).astype(np.int64)
        if worst.max() >= 2 ** 31:
            raise OverflowError(f"layer {i}: int32 accumulator may overflow (bound {int(worst.max())})")


class Int8Reference:
    """Callable: (N,7) float array -> (N,3) float64 physical outputs, through the integer-only core."""

    def __init__(self, model: Int8Model):
        check_accumulator_bounds(model)
        self.model = model

    def codes_in(self, x) -> np.ndarray:
        """int8 input codes of (N, n_in) physical inputs."""
        arr = np.asarray(x, np.float32)
        if arr.ndim == 1:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != self.model.n_inputs:
            raise ValueError(f"HAARN INT8 expects an (N, {self.model.n_inputs}) array, got shape {arr.shape}")
        return quantize_inputs(arr, self.model)

    def codes(self, x) -> tuple[np.ndarray, np.ndarray]:
        x_q = self.codes_in(x)
        return x_q, core_codes(x_q, self.model)

    def hidden_codes(self, x) -> np.ndarray:
        """int8 codes of the last hidden layer (the input of the output layer)."""
        h = self.codes_in(x)
        for layer in self.model.layers[:-1]:
            h = fully_connected(h, layer)
        return h

    def outputs_float32(self, x) -> np.ndarray:
        return dequantize_outputs(self.codes(x)[1], self.model)

    def __call__(self, x) -> np.ndarray:
        return self.outputs_float32(x).astype(np.float64)


def load_int8_reference(folder: str | Path) -> Int8Reference:
    """Load ``models/haarn_int8/`` (or the .npz itself) as a callable (N,7) float -> (N,3) physical."""
    return Int8Reference(load_int8_model(folder))
