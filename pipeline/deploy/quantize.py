"""Stage ``quantize``: INT8 post-training static quantization of HAARN, an integer-only reference and C.

Recipe (torch.ao.quantization, eager mode): BatchNorm folded into the preceding Linear (fuse Linear+BN),
then Linear+ReLU fused; weights int8 per output channel symmetric (``PerChannelMinMaxObserver``),
activations 8-bit per tensor asymmetric with the full 0..255 range (``MinMaxObserver``, no reduce_range),
calibrated on the *training* split's normalised inputs; the ``qnnpack`` engine (no int16 saturation, so
full-range activations are safe). Torch's uint8 activation codes map onto CMSIS-NN's int8 ones by
q_s8 = q_u8 − 128 and z_s8 = z_u8 − 128 (same real values). The integer parameters are then extracted
into :class:`~pipeline.deploy.int8_reference.Int8Model`: b_q = round(b / (s_in·s_w[c])) and the requantisation
multiplier M[c] = s_in·s_w[c]/s_out as Q31 mantissa + shift (see that module for the arithmetic). The output
layer is then requantised per output channel (s_out[c], z_out[c] from each output's own range over the
calibration rows, :func:`output_ranges`): torch's per-tensor output scale is set by the I_limit logit's range
and gave δ_pitch 0.75° and ω 225 rpm per code on the committed model, the main INT8 error.

``quantize.method: qat`` (:func:`qat_core`; default ``ptq``): quantization-aware fine-tuning before the same
convert. BatchNorm is folded first (so the fine-tuned weights are the deployed ones), the dropout removed, and the
PTQ observers above, inside FakeQuantize modules, are calibrated on the same rows and then frozen (every scale and
zero point is PTQ's; epoch 0 is the PTQ model). The weights and biases are then fine-tuned with fake quantization
on the training split's normalised inputs against a **distillation** loss: the mean squared difference of
(ω_n, δ_n, σ(z_2)) to the FP32 network's own outputs on the same rows (INT8 must match the FP32 network; the labels
are not read). The output layer's activation fake-quant is off while training (the deployed output is requantised
per channel, far finer than torch's per-tensor code). Adam (``quantize.qat``: epochs, learning_rate, batch_size),
seeded by ``quantize.seed``, one thread, deterministic algorithms; the epoch with the lowest validation-split loss
is kept. Then ``tq.convert`` → :func:`extract_int8_model` (the per-channel output range from the fine-tuned
network's own outputs) → integer reference → C, checked exactly as PTQ's. ``quantize.json`` gains ``method`` and
``qat`` (loss, epochs, the validation loss per epoch, CPU s) only for ``qat``: PTQ's metrics keep their keys.

What is compared on the test set:
* FP32 (``Haarn``), torch INT8 (quantized core + float head) and the integer reference: per-output RMSE and
  thermal-violation rate (I_limit,pred > I_safe);
* the integer reference against torch INT8: max |Δ code| of the last hidden layer's int8 codes (torch
  requantises in float, CMSIS in fixed point, and its bias is float: codes may differ by a few LSB) and max |Δ|
  per output (torch's per-tensor output layer against the per-channel one);
* the same integer core with torch's per-tensor output scale (``int8_per_tensor_output``), and the RMS
  difference of each against FP32 (``int8_vs_fp32_rms_diff``, ``int8_per_tensor_output_vs_fp32_rms_diff``);
* the compiled C against the numpy reference: int8 input codes, int8 output codes and the float32 outputs'
  bit patterns, all rows (``c_vs_numpy_bit_identical``).

``python -m pipeline.stages.quantize`` reads ``params.yaml: quantize``, ``models/haarn_fp32.pt`` and the dataset, and
writes ``models/haarn_int8/`` (``haarn_int8_torch.pt`` state_dict, ``haarn_int8.npz``, ``haarn_int8.h/.c``),
``reports/metrics/quantize.json`` and ``reports/quantization.md``; MLflow: a child run of the training run.
"""
from __future__ import annotations

import copy
import io
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd
import torch
from torch.ao import quantization as tq

from .. import atomicio, paper, tracking
from . import codegen, mcu
from ..config import Paths, dataclass_from_dict
from .int8_reference import NPZ_NAME, Int8Layer, Int8Model, Int8Reference, quantize_multiplier, save_int8_model
from ..paper import num
from ..learn.model import (layer_sizes, TARGET_COLUMNS, Haarn, HaarnCore, count_macs, count_parameters,
                    folded_parameter_count, load_haarn_module, output_errors, Normaliser)
from ..learn.train import load_splits

LINEAR_LAYERS = ("fc1", "fc2", "fc3", "out")
RELU_LAYERS = ("fc1", "fc2", "fc3")
TORCH_INT8_NAME = "haarn_int8_torch.pt"
OUTPUT_KEYS = ("omega_rpm", "pitch_deg", "current_limit_a")
# Stated tolerance of the integer reference against torch's quantized model, in int8 output codes: torch
# requantises each layer in float with a float bias, CMSIS in Q31 fixed point with an int32 bias, so an
# activation code can differ by one LSB at a rounding boundary and that difference propagates through the
# three later layers. Measured on trained models: ≤ 2; stated bound: 3 codes (= 3·s_out in z).
TORCH_CODE_TOLERANCE = 3


QUANT_METHODS = ("ptq", "qat")


@dataclass(frozen=True)
class QatConfig:
    """``params.yaml: quantize.qat``: the fake-quant fine-tuning of ``method: qat`` (:func:`qat_core`)."""

    epochs: int = 10                   # fine-tuning epochs; the best by validation distillation loss is kept
    learning_rate: float = 1e-5        # Adam
    batch_size: int = 256

    def __post_init__(self):
        if not isinstance(self.epochs, int) or isinstance(self.epochs, bool) or self.epochs < 1:
            raise ValueError(f"params.yaml quantize.qat.epochs: {self.epochs!r} must be an integer >= 1")
        if not isinstance(self.batch_size, int) or isinstance(self.batch_size, bool) or self.batch_size < 1:
            raise ValueError(f"params.yaml quantize.qat.batch_size: {self.batch_size!r} must be an integer >= 1")
        if not isinstance(self.learning_rate, (int, float)) or not 0 < float(self.learning_rate) < 1:
            raise ValueError(f"params.yaml quantize.qat.learning_rate: {self.learning_rate!r} must be in (0, 1)")


@dataclass(frozen=True)
class QuantizeConfig:
    """``params.yaml: quantize``."""

    engine: str = "qnnpack"
    calibration_rows: int = 0          # 0: the whole training split
    seed: int = 389                    # subsampling of the calibration rows when calibration_rows > 0; QAT's seed
    check_c: bool = True               # compile the generated C with the host gcc and compare to numpy
    method: str = "ptq"                # ptq: post-training static; qat: the same, fine-tuned with fake quantization
    qat: QatConfig = QatConfig()

    def __post_init__(self):
        if self.method not in QUANT_METHODS:
            raise ValueError(f"params.yaml quantize.method: {self.method!r} is not one of {', '.join(QUANT_METHODS)}")

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> "QuantizeConfig":
        section = dict(params.get("quantize") or {})
        if "seed" in params:
            section.setdefault("seed", params["seed"])
        return dataclass_from_dict(cls, section, "params.yaml quantize")


# ----------------------------------------------------------------------------------------- torch PTQ

def _qconfig():
    return tq.QConfig(
        activation=tq.MinMaxObserver.with_args(dtype=torch.quint8, qscheme=torch.per_tensor_affine, reduce_range=False),
        weight=tq.PerChannelMinMaxObserver.with_args(dtype=torch.qint8, qscheme=torch.per_channel_symmetric))


def _bn_folded_core(core: HaarnCore, engine: str) -> HaarnCore:
    """A copy of ``core`` on the quantized ``engine`` with Linear+BN folded (eval-mode statistics): the start of
    both the PTQ and the QAT preparation."""
    if engine not in torch.backends.quantized.supported_engines:
        raise ValueError(f"params.yaml: quantize.engine {engine!r} not supported here "
                         f"({torch.backends.quantized.supported_engines})")
    torch.backends.quantized.engine = engine
    core = copy.deepcopy(core).eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tq.fuse_modules(core, [["fc1", "bn1"], ["fc3", "bn3"]], inplace=True)
    return core


def _prepared_core(core: HaarnCore, engine: str) -> HaarnCore:
    core = _bn_folded_core(core, engine)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tq.fuse_modules(core, [[name, f"relu{name[-1]}"] for name in RELU_LAYERS], inplace=True)
        core.qconfig = _qconfig()
        tq.prepare(core, inplace=True)
    return core


def quantize_core(model: Haarn, calibration_x: np.ndarray, engine: str = "qnnpack") -> HaarnCore:
    """Static PTQ of ``model.core``, observers calibrated on ``calibration_x`` (physical inputs)."""
    core = _prepared_core(model.core, engine)
    x = torch.from_numpy(np.array(calibration_x, np.float32, copy=True))
    with torch.no_grad():
        xn = model.normalise(x)
        for start in range(0, len(xn), 8192):
            core(xn[start:start + 8192])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tq.convert(core, inplace=True)
    return core.eval()


# ----------------------------------------------------------------------------------------- torch QAT

def _qat_qconfig():
    """:func:`_qconfig`'s observers inside FakeQuantize modules (the same qparams from the same min/max)."""
    return tq.QConfig(
        activation=tq.FakeQuantize.with_args(observer=tq.MinMaxObserver, dtype=torch.quint8,
                                             qscheme=torch.per_tensor_affine, reduce_range=False),
        weight=tq.FakeQuantize.with_args(observer=tq.PerChannelMinMaxObserver, dtype=torch.qint8,
                                         qscheme=torch.per_channel_symmetric, ch_axis=0))


def _prepared_qat_core(core: HaarnCore, engine: str) -> HaarnCore:
    """The PTQ path's structure for fake-quant training: Linear+BN folded first (eval-mode statistics, as
    :func:`_prepared_core` folds them), so the weights fine-tuned are the ones deployed; then Linear+ReLU fused,
    FakeQuantize on every weight and activation. The dropout is removed: the deployed network has none."""
    core = _bn_folded_core(core, engine)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        core.drop2 = torch.nn.Identity()
        core.train()
        tq.fuse_modules_qat(core, [[name, f"relu{name[-1]}"] for name in RELU_LAYERS], inplace=True)
        core.qconfig = _qat_qconfig()
        tq.prepare_qat(core, inplace=True)
    return core


def _distill_targets(core: torch.nn.Module, xn: torch.Tensor) -> torch.Tensor:
    """(ω_n, δ_n, σ(z_2)) of ``core`` on normalised inputs: the outputs on the targets' [0, 1] scales."""
    z = core(xn)
    return torch.cat([z[:, :2], torch.sigmoid(z[:, 2:3])], dim=1)


def _batched_loss(core, xn: torch.Tensor, teacher: torch.Tensor) -> float:
    with torch.no_grad():
        return float(sum(((_distill_targets(core, xn[i:i + 8192]) - teacher[i:i + 8192]) ** 2).sum()
                         for i in range(0, len(xn), 8192)) / teacher.numel())


@dataclass
class QatResult:
    core: HaarnCore                  # the converted (quantized) core
    fake_quant_core: torch.nn.Module  # the fine-tuned fake-quant core at the epoch kept (float, for ranges)
    info: dict[str, Any]


def qat_core(model: Haarn, train_x: np.ndarray, val_x: np.ndarray, cfg: QatConfig, engine: str = "qnnpack",
             seed: int = 389) -> QatResult:
    """Quantization-aware fine-tuning of ``model.core`` from its FP32 weights, then the PTQ path's convert.

    1. :func:`_prepared_qat_core` (BN folded, the PTQ observers in FakeQuantize); the observers are calibrated on
       ``train_x`` with fake quantization off, exactly as PTQ calibrates, and then frozen: every scale and zero
       point is PTQ's, and epoch 0 is the PTQ model.
    2. Fake-quant fine-tuning on ``train_x`` (physical inputs, normalised by the model): a **distillation** loss, the
       mean squared difference of (ω_n, δ_n, σ(z_2)) to the FP32 network's own on the same rows (the FP32 network is
       what INT8 must match; the labels are not read). The output layer's activation fake-quant is off while
       training: the deployed output is requantised per channel (:func:`extract_int8_model`), far finer than
       torch's per-tensor output code. Adam, shuffled mini-batches from ``seed``, one thread, deterministic
       algorithms; after each epoch the loss on ``val_x``; the epoch with the lowest one is kept (0 = PTQ).
    3. ``tq.convert``: the same quantized modules as :func:`quantize_core` (the same state_dict layout)."""
    prev_threads, prev_det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    t0 = time.process_time()
    try:
        torch.manual_seed(int(seed))
        core = _prepared_qat_core(model.core, engine)
        with torch.no_grad():
            xt = model.normalise(torch.from_numpy(np.array(train_x, np.float32, copy=True)))
            xv = model.normalise(torch.from_numpy(np.array(val_x, np.float32, copy=True)))
            teacher_core = model.core.eval()
            yt, yv = _distill_targets(teacher_core, xt), _distill_targets(teacher_core, xv)
            core.apply(tq.disable_fake_quant)
            for i in range(0, len(xt), 8192):          # calibration: PTQ's observers on PTQ's rows
                core(xt[i:i + 8192])
        core.apply(tq.disable_observer)
        core.apply(tq.enable_fake_quant)
        core.out.activation_post_process.disable_fake_quant()
        history, best = _fine_tune(core, (xt, yt), (xv, yv), cfg, int(seed))
        core.load_state_dict(best["state"])
        fake_quant = copy.deepcopy(core).eval()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            converted = tq.convert(core.eval(), inplace=False).eval()
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)
    info = {"loss": "distillation: MSE of (omega_n, delta_n, sigmoid(z_2)) to the FP32 network's, fake-quant",
            "epochs": cfg.epochs, "best_epoch": best["epoch"], "learning_rate": float(cfg.learning_rate),
            "batch_size": cfg.batch_size, "rows": int(len(xt)), "val_rows": int(len(xv)),
            "val_loss_ptq": history[0], "val_loss_best": best["loss"], "val_loss_history": history,
            "cpu_s": time.process_time() - t0}
    return QatResult(converted, fake_quant, info)


def _fine_tune(core, train: tuple, val: tuple, cfg: QatConfig, seed: int) -> tuple[list, dict]:
    """Adam on the distillation loss; the validation loss before the first step (epoch 0) and after each epoch;
    returns that history and the best epoch's state."""
    (xt, yt), (xv, yv) = train, val
    history = [_batched_loss(core, xv, yv)]
    best = {"epoch": 0, "loss": history[0], "state": copy.deepcopy(core.state_dict())}
    opt = torch.optim.Adam([p for p in core.parameters() if p.requires_grad], lr=float(cfg.learning_rate))
    gen = torch.Generator().manual_seed(seed)
    core.train()
    for epoch in range(1, cfg.epochs + 1):
        order = torch.randperm(len(xt), generator=gen)
        for i in range(0, len(xt), cfg.batch_size):
            idx = order[i:i + cfg.batch_size]
            opt.zero_grad()
            loss = ((_distill_targets(core, xt[idx]) - yt[idx]) ** 2).mean()
            loss.backward()
            opt.step()
        history.append(_batched_loss(core, xv, yv))
        if history[-1] < best["loss"]:
            best = {"epoch": epoch, "loss": history[-1], "state": copy.deepcopy(core.state_dict())}
    return history, best


def save_torch_int8(qcore: HaarnCore, model: Haarn, path: Path, engine: str) -> Path:
    buf = io.BytesIO()
    torch.save({"format": "haarn_int8_torch/1", "engine": engine, "state_dict": qcore.state_dict(),
                "normaliser": model.normaliser.to_dict()}, buf)
    return atomicio.write_bytes(path, buf.getvalue())


def load_torch_int8(path: str | Path) -> "TorchInt8":
    """Rebuild the converted torch model from :func:`save_torch_int8` (skeleton + state_dict)."""
    path = Path(path)
    if path.is_dir():
        path = path / TORCH_INT8_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no torch INT8 model (run `dvc repro quantize`)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")       # quantized-tensor creation is deprecated in torch 2.13
        blob = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != "haarn_int8_torch/1":
        raise ValueError(f"{path}: not a HAARN torch INT8 file")
    model = Haarn(Normaliser.from_dict(blob["normaliser"])).eval()
    qcore = quantize_core(model, np.zeros((2, len(model.input_columns)), np.float32), blob["engine"])
    qcore.load_state_dict(blob["state_dict"])
    return TorchInt8(model, qcore)


class TorchInt8:
    """Torch INT8: float normalisation -> quantized core -> float head; (N,7) -> (N,3) physical."""

    def __init__(self, model: Haarn, qcore: HaarnCore):
        self.model, self.qcore = model.eval(), qcore.eval()

    def __call__(self, x) -> np.ndarray:
        with torch.inference_mode():
            xt = torch.from_numpy(np.array(x, np.float32, copy=True).reshape(-1, len(self.model.input_columns)))
            return self.model.head(self.qcore(self.model.normalise(xt))).numpy().astype(np.float64)

    def codes(self, x, layers: tuple[str, ...] = LINEAR_LAYERS) -> tuple[np.ndarray, np.ndarray]:
        """int8 (CMSIS convention) input codes and the codes after ``layers`` of torch's quantized core (all:
        its per-tensor output codes; ``LINEAR_LAYERS[:-1]``: the last hidden layer's)."""
        with torch.inference_mode():
            xt = torch.from_numpy(np.array(x, np.float32, copy=True).reshape(-1, len(self.model.input_columns)))
            q_in = self.qcore.quant(self.model.normalise(xt))
            h = q_in
            for name in layers:
                h = getattr(self.qcore, name)(h)
        to_s8 = lambda q: (q.int_repr().numpy().astype(np.int16) - 128).astype(np.int8)
        return to_s8(q_in), to_s8(h)


# ----------------------------------------------------------------------------------------- extraction

def output_ranges(model: Haarn, calibration_x: np.ndarray,
                  core: torch.nn.Module | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-output (min, max) of the FP32 core's pre-activation outputs z over ``calibration_x`` (physical inputs),
    widened to contain 0 (as torch's MinMaxObserver does): the calibration range of each output channel.
    ``core``: another core on the model's normalised inputs instead (QAT: the fine-tuned fake-quant core)."""
    x = torch.from_numpy(np.array(calibration_x, np.float32, copy=True))
    core = (model.core if core is None else core).eval()
    lo = hi = None
    with torch.no_grad():
        for start in range(0, len(x), 8192):
            z = core(model.normalise(x[start:start + 8192])).numpy().astype(np.float64)
            lo = z.min(0) if lo is None else np.minimum(lo, z.min(0))
            hi = z.max(0) if hi is None else np.maximum(hi, z.max(0))
    return np.minimum(lo, 0.0), np.maximum(hi, 0.0)


def per_channel_output_qparams(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int8 scale and zero point of each output channel for the real range [lo, hi] (0 inside it): the affine
    map of torch's MinMaxObserver (quint8, 0..255) shifted to CMSIS's int8 (z_s8 = z_u8 − 128)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    scale = np.maximum((hi - lo) / 255.0, np.finfo(np.float32).eps)
    zero = np.clip(-128 - np.round(lo / scale), -128, 127).astype(np.int32)
    return scale, zero


def extract_int8_model(qcore: HaarnCore, model: Haarn,
                       output_range: tuple[np.ndarray, np.ndarray] | None = None) -> Int8Model:
    """Integer parameters of the converted core in CMSIS-NN form, plus the float32 I/O scaling.

    ``output_range``: per-output calibration range (:func:`output_ranges`) — the output layer is then requantised
    per output channel (its own s_out[c], z_out[c]; the zero point folded into the int32 bias, kernel output
    offset 0). None: torch's per-tensor output scale (one scale for ω, δ and the I_limit logit)."""
    norm = model.normaliser
    s_in = float(qcore.quant.scale)
    z_in = int(qcore.quant.zero_point) - 128
    in_scale, in_zp = s_in, z_in
    layers = []
    for name in LINEAR_LAYERS:
        q = getattr(qcore, name)
        w = q.weight()
        if w.qscheme() not in (torch.per_channel_symmetric, torch.per_channel_affine):
            raise ValueError(f"{name}: expected per-channel weights, got {w.qscheme()}")
        if torch.any(w.q_per_channel_zero_points() != 0):
            raise ValueError(f"{name}: weight zero points must be 0 (symmetric)")
        w_q = w.int_repr().numpy().astype(np.int8)
        s_w = w.q_per_channel_scales().numpy().astype(np.float64)
        b = q.bias()
        b = np.zeros(w_q.shape[0]) if b is None else b.detach().numpy().astype(np.float64)
        s_out, z_out = float(q.scale), int(q.zero_point) - 128
        kernel_zp = z_out
        if name == "out" and output_range is not None:
            s_out, z_out = per_channel_output_qparams(*output_range)
            b = b + z_out * s_out                # the zero point in real units: requantised as part of the bias
            kernel_zp = 0
        bias_q = np.round(b / (in_scale * s_w))
        if np.abs(bias_q).max() >= 2 ** 31:
            raise OverflowError(f"{name}: int32 bias overflow")
        mult, shift = quantize_multiplier(in_scale * s_w / s_out)
        act_min = max(-128, kernel_zp) if name in RELU_LAYERS else -128
        layers.append(Int8Layer(w_q, bias_q.astype(np.int32), mult, shift, in_zp, kernel_zp, act_min, 127))
        in_scale, in_zp = s_out, z_out
    s_out, z_out = in_scale, in_zp
    s_vec = np.broadcast_to(np.asarray(s_out, np.float64).reshape(-1), (3,))
    z_vec = np.broadcast_to(np.asarray(z_out, np.int64).reshape(-1), (3,))
    codes = np.arange(-128, 128, dtype=np.float64)
    z = s_vec[2] * (codes - z_vec[2])
    lut = norm.current_min_a + (norm.current_max_a - norm.current_min_a) / (1.0 + np.exp(-z))
    per_channel = output_range is not None
    return Int8Model(
        layers=tuple(layers),
        input_min=np.asarray(norm.x_min, np.float32),
        input_gain=(1.0 / (norm.x_range * s_in)).astype(np.float32),
        input_zero_point=z_in, input_scale=s_in,
        output_scale=s_vec.astype(np.float64) if per_channel else float(s_out),
        output_zero_point=z_vec.astype(np.int32) if per_channel else int(z_out),
        output_gain=(s_vec[:2] * norm.y_range).astype(np.float32),
        output_offset=np.asarray(norm.y_min, np.float32),
        current_lut=lut.astype(np.float32),
        meta={"architecture": "-".join(map(str, layer_sizes(model.input_columns))), "input_columns": list(model.input_columns),
              "input_quantities": list(model.input_quantities), "output_quantisation": "per_channel" if per_channel
              else "per_tensor", "output_columns": list(TARGET_COLUMNS), "normaliser": norm.to_dict()})


# ----------------------------------------------------------------------------------------- comparisons

def c_vs_numpy(c_folder: Path, reference: Int8Reference, x: np.ndarray) -> dict[str, Any]:
    """Compile the generated C on the host and compare it with the numpy reference over all rows of ``x``."""
    with tempfile.TemporaryDirectory(prefix="haarn_c_") as tmp:
        codegen.compile_object(c_folder, tmp)
        exe = codegen.compile_harness(c_folder, tmp)
        c = codegen.run_harness(exe, x, tmp)
    x_q, y_q = reference.codes(x)
    y = reference.outputs_float32(x)
    same_in = bool(np.array_equal(c["input_codes"], x_q))
    same_codes = bool(np.array_equal(c["output_codes"], y_q))
    same_bits = bool(np.array_equal(c["outputs"].view(np.uint32), y.view(np.uint32)))
    return {"rows": int(len(x)), "input_codes_identical": same_in, "output_codes_identical": same_codes,
            "float32_outputs_bit_identical": same_bits, "bit_identical": same_in and same_codes and same_bits}


def _max_abs_diff(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    d = np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)).max(axis=0)
    return {k: float(v) for k, v in zip(OUTPUT_KEYS, d)}


def _rms_diff(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    d = np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2, axis=0))
    return {k: float(v) for k, v in zip(OUTPUT_KEYS, d)}


def median_call_us(fn: Callable[[np.ndarray], Any], x: np.ndarray, repeats: int = 7, min_seconds: float = 0.05) -> float:
    """Median wall time of one call of ``fn(x)`` in µs (each repeat loops until ``min_seconds``)."""
    fn(x)
    samples = []
    for _ in range(repeats):
        n, t0 = 0, time.perf_counter()
        while True:
            fn(x)
            n += 1
            dt = time.perf_counter() - t0
            if dt >= min_seconds:
                break
        samples.append(dt / n * 1e6)
    return float(np.median(samples))


def size_estimates(int8: Int8Model, c_folder: Path | None) -> dict[str, Any]:
    """Bytes of the C artifact: flash = constant tables + code, RAM = activations/stack (host estimates)."""
    const = int8.constant_bytes()
    out: dict[str, Any] = {"weight_bytes_int8": const["weights_int8"], "constant_bytes": const,
                           "constant_bytes_total": int(sum(const.values()))}
    sizes = None
    if c_folder is not None:
        try:
            with tempfile.TemporaryDirectory(prefix="haarn_size_") as tmp:
                sizes = codegen.object_sizes(c_folder, tmp)
        except codegen.HarnessError:
            sizes = None
    hidden = [int(l.weight.shape[0]) for l in int8.layers[:-1]]
    activation_bytes = max(hidden[0::2]) + (max(hidden[1::2]) if len(hidden) > 1 else 0) + 2 * int8.n_inputs + 2 * int8.n_outputs
    if sizes is not None:
        out["code_bytes_host_x86_64_Os"] = int(sizes["text"])
        out["flash_bytes"] = int(sizes["text"] + sizes["rodata"] + sizes["data"])
        out["ram_bytes"] = int(sizes["stack_bytes"] + sizes["data"] + sizes["bss"])
        out["ram_basis"] = "sum of gcc -fstack-usage over all functions (host -Os) + .data/.bss"
        out["flash_basis"] = "host -Os .text + .rodata + .data of haarn_int8.o"
    else:
        out["flash_bytes"] = int(sum(const.values()) + 2048)
        out["ram_bytes"] = int(activation_bytes + 64)
        out["ram_basis"] = "activation buffers + 64 B call overhead (no host compiler)"
        out["flash_basis"] = "constant tables + 2 kB code (no host compiler)"
    out["activation_bytes"] = int(activation_bytes)
    return out


def compare(model: Haarn, torch_int8: TorchInt8, reference: Int8Reference, test: pd.DataFrame,
            per_tensor: Int8Reference | None = None) -> dict[str, Any]:
    x = test[list(model.input_columns)].to_numpy(np.float32)
    fp32 = model(torch.from_numpy(np.array(x, copy=True))).detach().numpy().astype(np.float64)
    y_torch = torch_int8(x)
    y_ref = reference(x)
    # The integer core up to the output layer is torch's arithmetic (in fixed point): compare the last hidden
    # layer's codes. The output layer differs by design where the reference quantises it per channel.
    _, codes_torch = torch_int8.codes(x, LINEAR_LAYERS[:-1])
    codes_ref = reference.hidden_codes(x)
    code_diff = np.abs(codes_torch.astype(np.int16) - codes_ref.astype(np.int16))
    out: dict[str, Any] = {"int8_vs_fp32_rms_diff": _rms_diff(y_ref, fp32)}
    if per_tensor is not None:           # the same integer core with torch's per-tensor output scale
        y_pt = per_tensor(x)
        out["int8_per_tensor_output"] = output_errors(y_pt, test)
        out["int8_per_tensor_output_vs_fp32_rms_diff"] = _rms_diff(y_pt, fp32)
    return {
        "fp32": output_errors(fp32, test), "int8": output_errors(y_ref, test), **out,
        "int8_torch": output_errors(y_torch, test),
        "int8_vs_torch_max_abs_diff": _max_abs_diff(y_ref, y_torch),
        "int8_vs_fp32_max_abs_diff": _max_abs_diff(y_ref, fp32),
        "int8_vs_torch_max_code_diff": int(code_diff.max()),
        "int8_vs_torch_code_match_rate": float(np.mean(code_diff == 0)),
        "int8_vs_torch_tolerance_codes": TORCH_CODE_TOLERANCE,
        "int8_vs_torch_within_tolerance": bool(code_diff.max() <= TORCH_CODE_TOLERANCE),
    }


# ----------------------------------------------------------------------------------------- report

_PM, _P4 = paper.FIGURES["model"], paper.FIGURES["tables"]["table4"]     # pipeline/paper_figures.yaml
PAPER_TABLE4 = {"size_fp32": f"{num(_PM['size_fp32_mb'])} MB", "size_int8": f"{num(_PM['size_int8_mb'])} MB",
                "latency_fp32": f"{_P4['haarn_fp32']['inference_ms_median']} ms",
                "latency_int8": f"{_P4['haarn_int8']['inference_ms_median']} ms",
                "ram": f"{_PM['ram_kb']} kB", "flash": f"{_PM['flash_kb']} kB",
                "mcu_latency": "–".join(map(num, _PM["mcu_inference_ms"])) + " ms"}


def _fmt(v, d: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{d}f}"


def _mcu_cycle_estimate(macs: int) -> tuple[int, int]:
    """Cortex-M7 cycles of one inference: 1.3–4 cycles per MAC + ~10 per output channel (227 channels)."""
    return int(1.3 * macs + 10 * 227), int(4 * macs + 10 * 227)


def _table4_rows(m: dict[str, Any], fp32_file_bytes: int | None) -> tuple[list[tuple[str, str, str]], int, int]:
    """The rows beside the paper's Table 4, and the flash / RAM bytes quoted (target-measured when fresh)."""
    folded = m["params_folded"]
    fp32_bytes = 4 * folded
    int8_bytes = m["weight_bytes_int8"] + m["constant_bytes"]["biases_int32"]
    lat = m.get("latency_us_host", {})
    lo_cyc, hi_cyc = _mcu_cycle_estimate(m["macs"])
    rows = [
        ("Model size FP32", PAPER_TABLE4["size_fp32"],
         f"{fp32_bytes:,} B ({folded:,} weights+biases × 4 B, BN folded); file {fp32_file_bytes:,} B" if fp32_file_bytes else f"{fp32_bytes:,} B"),
        ("Model size INT8", PAPER_TABLE4["size_int8"],
         f"{int8_bytes:,} B ({m['weight_bytes_int8']:,} int8 weights + {m['constant_bytes']['biases_int32']:,} B int32 biases)"),
        ("Inference, single sample, FP32", PAPER_TABLE4["latency_fp32"], f"{_fmt(lat.get('torch_fp32'))} µs (torch, host CPU, measured)"),
        ("Inference, single sample, INT8", PAPER_TABLE4["latency_int8"],
         f"{_fmt(lat.get('torch_int8'))} µs torch / {_fmt(lat.get('c_int8_ref_host'))} µs generated C (host, measured)"),
        (f"Inference on Cortex-M7 @ {num(_PM['mcu_clock_mhz'])} MHz", PAPER_TABLE4["mcu_latency"],
         f"≈ {lo_cyc / (_PM['mcu_clock_mhz'] * 1e3):.3f}–{hi_cyc / (_PM['mcu_clock_mhz'] * 1e3):.3f} ms "
         f"({lo_cyc:,}–{hi_cyc:,} cycles, estimate)"),
        ("RAM", PAPER_TABLE4["ram"], f"{m['ram_bytes']:,} B ({m['ram_basis']})"),
        ("Flash", PAPER_TABLE4["flash"], f"{m['flash_bytes']:,} B ({m['flash_basis']})"),
    ]
    mcu_m = m.get("mcu")
    if mcu_m and mcu_m.get("fresh"):     # measured on the target (reports/metrics/mcu.json) beats host proxies
        rows[-3:] = mcu.quantization_rows(mcu_m)
        return rows, mcu_m["m7"]["flash_b"], mcu_m["m7"]["ram_b"]
    return rows, m["flash_bytes"], m["ram_bytes"]


def _accuracy_section(m: dict[str, Any]) -> list[str]:
    """The test-set accuracy table and the integer reference's agreement with the C and with torch."""
    groups = [("FP32", m["fp32"]), ("INT8 (torch, per-tensor output)", m["int8_torch"])]
    if "int8_per_tensor_output" in m:
        groups.append(("INT8 integer, per-tensor output", m["int8_per_tensor_output"]))
    groups.append(("INT8 (integer reference = C)", m["int8"]))
    acc = ["| metric | " + " | ".join(g for g, _ in groups) + " |", "|---" * (len(groups) + 1) + "|"]
    for key, label, unit in (("omega_rmse_rpm", "ω_opt RMSE", "rpm"), ("pitch_rmse_deg", "δ_pitch RMSE", "deg"),
                             ("current_limit_rmse_a", "I_limit RMSE", "A")):
        acc.append(f"| {label} [{unit}] | " + " | ".join(f"{g[key]:.3f}" for _, g in groups) + " |")
    acc.append("| thermal-violation rate (I_limit > I_safe) | "
               + " | ".join(f"{100*g['thermal_violation_rate']:.2f} %" for _, g in groups) + " |")
    c = m.get("c_vs_numpy") or {}
    c_line = ("not checked (no host compiler)" if not c else
              f"{'**bit-identical**' if c.get('bit_identical') else '**NOT bit-identical**'} over {c['rows']:,} test rows "
              f"(int8 input codes {c['input_codes_identical']}, int8 output codes {c['output_codes_identical']}, "
              f"float32 output bit patterns {c['float32_outputs_bit_identical']})")
    d = m["int8_vs_torch_max_abs_diff"]
    scales = ", ".join(f"{v:.5f}" for v in np.ravel(m["output_scale"]))
    return [
        "## Accuracy on the test set", "",
        f"Test rows: {m['fp32']['n_samples']:,}.", "",
        *acc, "",
        f"- Generated C vs numpy integer reference: {c_line}.",
        f"- Integer reference vs torch's quantized model, up to the output layer (the last hidden layer's int8 codes): "
        f"they differ by at most {m['int8_vs_torch_max_code_diff']} (stated tolerance {m['int8_vs_torch_tolerance_codes']} "
        f"codes; {100*m['int8_vs_torch_code_match_rate']:.2f} % identical). Torch requantises in float with a float "
        "bias; CMSIS-NN uses a Q31 multiplier and an int32 bias, so a code can move by one at a rounding boundary. "
        f"Outputs: max |Δ| ω {d['omega_rpm']:.2f} rpm, δ {d['pitch_deg']:.3f} deg, I_limit {d['current_limit_a']:.3f} A "
        "(torch's output layer has one per-tensor scale).",
        f"- Output quantisation: {m.get('output_quantisation', 'per_tensor').replace('_', ' ')}; s_out = {scales} in "
        f"normalised units; one code ≈ {m['output_lsb']['omega_rpm']:.1f} rpm, {m['output_lsb']['pitch_deg']:.3f} deg. "
        "One per-tensor scale for the three outputs gives ω and δ the resolution of the I_limit logit's range; "
        "per channel, each output has its own.", "",
    ]


def _limits_section(m: dict[str, Any], flash_b: int, ram_b: int) -> list[str]:
    """Why the paper's sizes and latencies cannot be this network's."""
    p, folded, macs = m["params"], m["params_folded"], m["macs"]
    fp32_bytes = 4 * folded
    lat = m.get("latency_us_host", {})
    lo_cyc, hi_cyc = _mcu_cycle_estimate(macs)
    clock_mhz = _PM["mcu_clock_mhz"]
    us_per_mac = 1e3 * _P4["haarn_fp32"]["inference_ms_median"] / macs          # the paper's FP32 latency per MAC
    mcu_cyc = [ms * clock_mhz * 1e3 for ms in _PM["mcu_inference_ms"]]           # §3.5's latency in cycles
    return [
        "## Where the paper's figures cannot hold", "",
        f"A 7-128-64-32-3 network has 7·128+128 + 128·64+64 + 64·32+32 + 32·3+3 = **{folded:,} weights and biases** "
        f"(+ {p - folded} BatchNorm γ/β, {p:,} trainable parameters). In FP32 that is ≈ {fp32_bytes/1000:.1f} kB and in "
        f"INT8 ≈ {m['weight_bytes_int8']/1000:.1f} kB of weights (+ {m['constant_bytes']['biases_int32']} B of int32 biases). "
        f"The paper's **{PAPER_TABLE4['size_fp32']} (FP32) and {PAPER_TABLE4['size_int8']} (INT8) cannot be this network**: "
        f"{PAPER_TABLE4['size_fp32']} of FP32 is ~300,000 parameters, "
        f"about 26× more. The 4:1 ratio is right; the absolute sizes are not.", "",
        f"One inference is **{macs:,} multiply-accumulates**. {PAPER_TABLE4['latency_fp32']} for that is "
        f"{us_per_mac:.1f} µs per MAC, ~{us_per_mac * 3e3:,.0f} cycles per MAC "
        f"on a 3 GHz CPU; the host measures {_fmt(lat.get('torch_fp32'))} µs per call in torch FP32 (almost all of it "
        f"framework call overhead) and {_fmt(lat.get('c_int8_ref_host'))} µs for the generated C. "
        f"On a {num(clock_mhz)} MHz Cortex-M7, {PAPER_TABLE4['mcu_latency']} is {mcu_cyc[0] / 1e6:.1f}–{mcu_cyc[1] / 1e6:.1f} M "
        f"cycles, i.e. ~{mcu_cyc[0] / macs:,.0f}–{mcu_cyc[1] / macs:,.0f} cycles per MAC; CMSIS-NN-style int8 "
        f"kernels need ~1–2 cycles per MAC with the DSP extension (~4 in plain C), plus ~10 cycles per output channel "
        f"for requantisation (227 channels), so ≈ {lo_cyc:,}–{hi_cyc:,} cycles ≈ {lo_cyc / (clock_mhz * 1e3):.2f}–"
        f"{hi_cyc / (clock_mhz * 1e3):.2f} ms "
        "(estimate, not measured on hardware). The paper's latency is 2 orders of magnitude too high for this topology; "
        f"likewise {PAPER_TABLE4['ram']} RAM and {PAPER_TABLE4['flash']} flash are far above what this network needs "
        f"(flash ≈ {flash_b/1000:.1f} kB incl. code, RAM ≈ {ram_b} B here).", "",
    ]


ARITHMETIC_SECTION = [
    "## Arithmetic (what is bit-identical)", "",
    "int8 activations with zero points, int8 per-channel symmetric weights, int32 bias and accumulators, "
    "requantisation `arm_nn_requantize` (Q31 doubling high multiply, rounding shift); ReLU as the clamp at the "
    "output zero point. The output layer is requantised per output channel (its own scale and zero point; the zero "
    "point folded into the int32 bias, so the kernel is the same). Input min-max normalisation is folded into one "
    "float32 gain per input (`(x − x_min)·a`, rounded half away from zero); ω_opt and δ_pitch are "
    "`float32(q − z[c])·k[c] + y_min[c]`; I_limit is a "
    "256-entry float32 table of the scaled sigmoid. The C and numpy perform the same IEEE float32 operations in "
    "the same order (no FMA contraction), so the int8 codes *and* the float32 outputs are bit-identical. "
    "The input quantiser was calibrated on the training split's normalised range [0, 1]: an input outside the "
    "training range saturates at the int8 limits (as it does in torch's quantized model).", ""]


def render_report(m: dict[str, Any], fp32_file_bytes: int | None) -> str:
    rows, flash_b, ram_b = _table4_rows(m, fp32_file_bytes)
    q = m.get("qat")
    qat_line = ([] if q is None else [
        f"Method: **quantization-aware training** (`quantize.method: qat`): the same observers and qparams, the weights "
        f"fine-tuned with fake quantization for {q['epochs']} epochs on a distillation loss to the FP32 outputs; epoch "
        f"{q['best_epoch']} kept (validation loss {q['val_loss_ptq']:.3g} at epoch 0 = PTQ, {q['val_loss_best']:.3g} "
        "kept).", ""])
    return "\n".join([
        "# HAARN INT8 quantization", "",
        "Post-training static quantization (BN folded, per-channel symmetric int8 weights, per-tensor int8 activations "
        "calibrated on the training split, the output layer per output channel), an integer-only numpy reference with "
        "CMSIS-NN arithmetic, and a generated "
        "dependency-free C implementation (`models/haarn_int8/haarn_int8.{h,c}`).", "",
        *qat_line,
        *_accuracy_section(m),
        "## Beside the paper's Table 4", "",
        "Host latencies below are single quick measurements taken by this stage; `make bench` "
        "(`latency_us` in `reports/benchmarks.json`) measures batch 1 and 1024 for every implementation.", "",
        "| figure | paper (Table 4 / §3.5) | this implementation |", "|---|---|---|",
        *[f"| {a} | {b} | {c_} |" for a, b, c_ in rows], "",
        *mcu.quantization_section(m.get("mcu")),
        *_limits_section(m, flash_b, ram_b),
        *ARITHMETIC_SECTION,
    ])


# ----------------------------------------------------------------------------------------- stage

def _quantized(model: Haarn, calib: np.ndarray, val_x: np.ndarray, cfg: QuantizeConfig):
    """The converted core by ``cfg.method``, the output layer's per-channel range, and QAT's record (PTQ: None)."""
    if cfg.method == "ptq":
        return quantize_core(model, calib, cfg.engine), output_ranges(model, calib), None
    res = qat_core(model, calib, val_x, cfg.qat, cfg.engine, cfg.seed)
    return res.core, output_ranges(model, calib, res.fake_quant_core), res.info


def run_stage(root: Path, params: dict[str, Any], splits: dict[str, pd.DataFrame] | None = None,
              track: bool = True) -> dict[str, Any]:
    paths = Paths(root)
    cfg = QuantizeConfig.from_params(params)
    model_path = paths.models / "haarn_fp32.pt"
    model, _meta = load_haarn_module(model_path)
    splits = splits if splits is not None else load_splits(paths.dataset)
    cols = list(model.input_columns)
    calib = splits["train"][cols].to_numpy(np.float32)
    if cfg.calibration_rows and cfg.calibration_rows < len(calib):
        idx = np.sort(np.random.default_rng(cfg.seed).choice(len(calib), cfg.calibration_rows, replace=False))
        calib = calib[idx]
    qcore, out_range, qat_info = _quantized(model, calib, splits["val"][cols].to_numpy(np.float32), cfg)
    int8 = extract_int8_model(qcore, model, out_range)
    reference = Int8Reference(int8)
    out_dir = paths.models / "haarn_int8"
    out_dir.mkdir(parents=True, exist_ok=True)
    save_torch_int8(qcore, model, out_dir / TORCH_INT8_NAME, cfg.engine)
    save_int8_model(int8, out_dir / NPZ_NAME)
    codegen.write_c(int8, out_dir, source=str(model_path.relative_to(paths.root)) if model_path.is_relative_to(paths.root) else str(model_path),
                    input_columns=cols, output_columns=TARGET_COLUMNS)
    torch_int8 = TorchInt8(model, qcore)
    test = splits["test"]
    metrics: dict[str, Any] = {"params": count_parameters(model), "params_folded": folded_parameter_count(),
                               "macs": count_macs(), "engine": cfg.engine, "calibration_rows": int(len(calib))}
    if qat_info is not None:                       # PTQ's metrics keep their keys and values
        metrics.update({"method": cfg.method, "qat": qat_info})
    metrics.update(compare(model, torch_int8, reference, test, Int8Reference(extract_int8_model(qcore, model))))
    c_ok = None
    if cfg.check_c:
        try:
            metrics["c_vs_numpy"] = c_vs_numpy(out_dir, reference, test[cols].to_numpy(np.float32))
            c_ok = metrics["c_vs_numpy"]["bit_identical"]
        except codegen.HarnessError as exc:
            metrics["c_vs_numpy"] = {"error": str(exc).splitlines()[0]}
    metrics["c_vs_numpy_bit_identical"] = c_ok
    if cfg.check_c and c_ok is not True:       # a C that was asked for and does not match is a failed stage
        atomicio.write_json(paths.metrics("quantize"), metrics)
        raise ValueError(f"quantize: the generated C is not bit-identical to the integer reference "
                         f"(c_vs_numpy: {metrics.get('c_vs_numpy')}); set quantize.check_c: false only where no "
                         f"host compiler exists")
    metrics.update(size_estimates(int8, out_dir if cfg.check_c else None))
    metrics["output_scale"] = [float(v) for v in int8.output_scales]
    metrics["output_quantisation"] = int8.meta["output_quantisation"]
    metrics["output_lsb"] = {"omega_rpm": float(int8.output_gain[0]), "pitch_deg": float(int8.output_gain[1])}
    metrics_path = paths.metrics("quantize")
    atomicio.write_json(metrics_path, metrics)
    # Latency goes into the report only (metrics stay deterministic); `make bench` is the benchmark proper.
    x1 = np.array(test[cols].to_numpy(np.float32)[:1], copy=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)      # a thread pool spinning on a shared 2-core machine distorts batch-1 timings
    try:
        with torch.inference_mode():
            fp32_us = median_call_us(lambda a: model(torch.from_numpy(a)), x1, 5, 0.03)
        lat = {"torch_fp32": fp32_us, "torch_int8": median_call_us(torch_int8, x1, 5, 0.03)}
    finally:
        torch.set_num_threads(threads)
    if c_ok is not None:
        try:
            with tempfile.TemporaryDirectory(prefix="haarn_bench_") as tmp:
                exe = codegen.compile_harness(out_dir, tmp)
                lat["c_int8_ref_host"] = codegen.bench_harness(exe, x1, tmp, repeats=5)["batch_1_ns"] / 1000.0
        except codegen.HarnessError:
            pass
    fp32_file = model_path.stat().st_size if model_path.is_file() else None
    report_path = paths.reports / "quantization.md"
    mcu_m = mcu.fresh_metrics(paths.metrics("mcu"), out_dir)
    atomicio.write_text(report_path, render_report({**metrics, "latency_us_host": lat, "mcu": mcu_m}, fp32_file))
    if track:
        log_quantize_run(metrics, cfg, paths, [metrics_path, report_path, out_dir])
    return metrics


def log_quantize_run(metrics: dict[str, Any], cfg: QuantizeConfig, paths: Paths, artifacts: list[Path]) -> str:
    """``quantize int8 <md5>``, a sibling of the FP32 run under the training's parent, registered as
    ``haarn_int8`` with its C sources (``pipeline.tracking.log_int8_run``)."""
    return tracking.log_int8_run(metrics, cfg, paths.root, artifacts, paths.models / "haarn_int8",
                                 run_file=paths.models / "haarn_run.json")
