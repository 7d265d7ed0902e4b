"""Stage ``train``: fit HAARN with the hybrid thermal loss of the paper's §3.4, tracked in MLflow.

Loss (paper symbols), computed on the *normalised* outputs so that rpm does not dominate degrees and amps:

    L      = L_ETE + λ_H · L_Heat + λ_T · L_Thrust
    L_ETE  = (1/N) Σ_i ‖Y_pred,i − Y_true,i‖²_w        over (ω_n, δ_n, u), each on a [0, 1] target scale
    L_Heat = (1/N) Σ_i max(0, u_pred,i − u_safe,i)²
    L_Thrust = (1/N) Σ_i (ΔT_i / T_ref,i)²              (issue 11; not in the paper: λ_T = 0 is its loss)

L_Thrust is the thrust consistency of the predicted (ω, δ) pair on the calibrated rotor (``pipeline.learn.thrust``):
ΔT_i = T_ω Δω + T_δ Δδ + ½ (T_ωω Δω² + 2 T_ωδ Δω Δδ + T_δδ Δδ²), the second-order Taylor model of the thrust about
the label point (ω_opt, δ_pitch) in the row's sensed air, Δ = prediction − label in physical units, and
T_ref,i = max(T(ω_opt, δ_pitch), ``thrust_ref_floor_n``). An error along the iso-thrust curve (where the ETE optimum
is flat) costs ~0 in L_Thrust; an error across it costs its relative thrust squared. λ_T (``lambda_thrust``) acts on
the variants in ``thrust_variants`` (default: ``haarn`` only; ``haarn_paper`` keeps the paper's loss as printed).
‖e‖²_w = e_ω² + e_δ² + w_I · e_u²: w_I (``current_weight``, 1 in the paper) weighs the current output's squared
error for the same variants (λ_T = 10 weighs a normalised ω error ~125 times its squared error here, and the
current output, a readout of the same features, generalises worse: docs/model.md, 2026-12-24; default 1).

with ω_n, δ_n min-max normalised by the training split, and currents in *normalised current units*
u = (I − I_min)/(I_max − I_min), the same band the I_limit sigmoid spans (``Haarn.normalised_outputs``).
In amps, λ_H · L_Heat = λ_H/(I_max − I_min)² · mean(max(0, I_limit,pred − I_safe,model)²): e.g. with
λ_H = 10 and a 70 A band, one amp of overshoot costs 10/4900 ≈ 2·10⁻³, as much as a 4.5 % error in one
normalised target. I_safe,model is the dataset's ``current_safe_a`` (the calibrated thermal model).

Determinism: ``torch.manual_seed(seed)``, ``torch.use_deterministic_algorithms(True)``, a fixed number of
threads and a seeded ``torch.Generator`` for the mini-batch permutation: the same seed on CPU gives
bit-identical weights. Early stopping keeps the weights of the epoch with the lowest validation loss.

``python -m pipeline.stages.train`` reads ``params.yaml`` (``seed``, ``train``) and
``data/processed/dataset/{train,val,test}.parquet``, and writes ``models/haarn_fp32.pt``,
``models/haarn_run.json`` (the MLflow run id for the quantize and evaluate stages),
``reports/metrics/train.json`` and ``reports/figures/train/loss.png``.
"""
from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from .. import atomicio, tracking
from . import thrust as thrust_model
from ..progress import progress as _progress
from ..config import Paths
from ..labels.problem import LabelConfig
from ..labels.table import stage_table
from ..vehicles import calibrated_path
from .augment import AugmentConfig, augment
from .model import (DEFAULT_VARIANT, add_derived_inputs, INPUT_COLUMNS, LAYER_SIZES, SAFE_CURRENT_COLUMN, TARGET_COLUMNS, VARIANTS,
                    Haarn, Normaliser, build_haarn, count_macs, count_parameters, fit_support,
                    folded_parameter_count, output_errors, save_haarn, support_dims)

SPLITS = ("train", "val", "test")
REQUIRED_COLUMNS = (*dict.fromkeys(c for cols in VARIANTS.values() for c in cols), *TARGET_COLUMNS,
                    SAFE_CURRENT_COLUMN)
# Model file of each variant (the default is the one quantize, codegen and the registry take).
MODEL_FILES = {"haarn": "haarn_fp32.pt", "haarn_paper": "haarn_paper_fp32.pt"}
REGISTERED_MODEL = "haarn"
MODEL_ALIAS = "champion"


@dataclass(frozen=True)
class TrainConfig:
    """``params.yaml: train`` (+ the top-level ``seed``)."""

    seed: int = 389
    lambda_heat: float = 10.0
    learning_rate: float = 1e-3
    weight_decay: float = 0.0
    batch_size: int = 256
    epochs: int = 60
    early_stopping_patience: int = 8
    early_stopping_min_delta: float = 1e-6
    num_threads: int = 1
    current_limit_min_a: float = 10.0
    current_limit_max_a: float = 80.0
    register_alias: str = MODEL_ALIAS
    variants: tuple = ("haarn", "haarn_paper")   # model.VARIANTS trained (haarn: the default, deployed)
    support_points: int = 4000       # guard support: training inputs kept (seeded subsample)
    support_quantile: float = 0.99   # ... threshold = factor x this quantile of validation distances
    support_factor: float = 1.5
    # Learning-rate schedule over ``epochs``: "constant" (Adam at ``learning_rate``) or "cosine" (from
    # ``learning_rate`` down to ``learning_rate * lr_final_frac`` at the last epoch, per epoch).
    lr_schedule: str = "constant"
    lr_final_frac: float = 0.01
    # Training-time Gaussian noise on inputs, σ in the input's physical units, e.g. {motor_temp_c: 10.0}, seeded (the
    # mini-batch generator). Motivation: the labels' ω hardly depends on the motor temperature (~0.5 rpm/°C on the
    # calibrated plant at hover) while the trained network's answer moves by 100-300 rpm over 10-20 °C of it. Measured
    # (issue 11): σ = 10 or 20 °C did NOT remove that sensitivity on this dataset; off by default.
    input_noise: dict = field(default_factory=dict)
    # Thrust consistency (issue 11, item 2; module docstring): λ_T, the variants it acts on, and T_ref's floor [N]
    # (rows at idle thrust would otherwise weigh their relative error without bound). 0: the paper's loss.
    lambda_thrust: float = 0.0
    thrust_variants: tuple = ("haarn",)
    thrust_ref_floor_n: float = 10.0
    # ... and, for the same variants, up to this many epochs after the main phase with the dropout OFF (from the
    # main phase's best weights, Adam at learning_rate * dropout_off_lr_frac, the same early stopping). Why
    # (measured, docs/model.md): Dropout(0.2) sits before fc3 + BN3, so BN3's running variance is that of
    # dropout-noised activations; in eval mode (no dropout) the shift moved the thrust of the network's (ω, δ) by
    # -3 % (median, training rows) although the training-mode loss had it at 0. 0: off.
    dropout_off_epochs: int = 0
    dropout_off_lr_frac: float = 0.1
    # ... and w_I, the weight of the current output's squared error in L_ETE (module docstring), for the same
    # variants: 1 is the paper's sum. Measured (docs/model.md, 2026-12-24): λ_T = 10 doubles the validation I_limit
    # RMSE from the first epoch on (not a late drift); w_I = 10 takes it 3.6 -> 2.1 A (4 seeds) but raises the rows
    # over I_safe: not set.
    current_weight: float = 1.0
    # ... and in every epoch of both phases, λ_T · L_Thrust also on one copy of each row with its motor temperature
    # redrawn over the training range (temperature_copies; the validation loss likewise): the thrust of the network's
    # (ω, δ) at a demand must not move with the motor temperature (after a leap it jumps). False: off.
    thrust_temp_copies: bool = False
    # Label-function augmentation of the training split for the variants it names (pipeline.learn.augment,
    # AugmentConfig: copies, permute, thrust_scale, variants): copies of the logged rows with RH and the motor's
    # temperature rise permuted across rows and the thrust scaled, each relabelled by the same search. {}: off.
    augment: dict = field(default_factory=dict)

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> "TrainConfig":
        section = dict(params.get("train") or {})
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(section) - known - {"seed"})
        if unknown:
            raise ValueError(f"params.yaml: train: unknown keys {unknown} (known: {sorted(known)})")
        if "seed" in params:
            section.setdefault("seed", params["seed"])
        if section.get("lr_schedule", "constant") not in ("constant", "cosine"):
            raise ValueError(f"params.yaml: train.lr_schedule: {section['lr_schedule']!r} is not 'constant' or "
                             f"'cosine'")
        if "input_noise" in section:
            noise = dict(section["input_noise"] or {})
            known_inputs = {c for cols in VARIANTS.values() for c in cols}
            bad = sorted(set(noise) - known_inputs)
            if bad or any(not (float(v) >= 0.0) for v in noise.values()):
                raise ValueError(f"params.yaml: train.input_noise: {noise} must map model inputs "
                                 f"({sorted(known_inputs)}) to standard deviations >= 0 (unknown: {bad})")
            section["input_noise"] = {k: float(v) for k, v in noise.items()}
        if "thrust_variants" in section:
            section["thrust_variants"] = tuple(section["thrust_variants"] or ())
            bad = [v for v in section["thrust_variants"] if v not in VARIANTS]
            if bad:
                raise ValueError(f"params.yaml: train.thrust_variants: {bad} are not variants ({sorted(VARIANTS)})")
        if "dropout_off_epochs" in section and not (int(section["dropout_off_epochs"]) == section["dropout_off_epochs"]
                                                    and int(section["dropout_off_epochs"]) >= 0):
            raise ValueError(f"params.yaml: train.dropout_off_epochs: {section['dropout_off_epochs']!r} must be a "
                             f"whole number >= 0")
        if "thrust_temp_copies" in section and not isinstance(section["thrust_temp_copies"], bool):
            raise ValueError(f"params.yaml: train.thrust_temp_copies: {section['thrust_temp_copies']!r} must be true "
                             f"or false")
        for key in ("lambda_thrust", "thrust_ref_floor_n", "dropout_off_lr_frac", "current_weight"):
            if key in section and not (float(section[key]) >= 0.0 and np.isfinite(float(section[key]))):
                raise ValueError(f"params.yaml: train.{key}: {section[key]!r} must be a finite number >= 0")
        if "augment" in section:
            section["augment"] = asdict(AugmentConfig.from_dict(section["augment"], VARIANTS))
        if "variants" in section:
            section["variants"] = tuple(section["variants"])
            bad = [v for v in section["variants"] if v not in VARIANTS]
            if bad or DEFAULT_VARIANT not in section["variants"]:
                raise ValueError(f"params.yaml: train.variants: {list(section['variants'])} must include "
                                 f"{DEFAULT_VARIANT!r} and only {sorted(VARIANTS)}")
        return cls(**section)


# ---------------------------------------------------------------------------------------------- data

def validate_split(df: pd.DataFrame, name: str) -> pd.DataFrame:
    """Check the columns HAARN needs exist and are finite; errors name the file, column and row."""
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"{name}: missing columns {missing} (CONTRACTS.md §6)")
    if len(df) == 0:
        raise ValueError(f"{name}: no rows")
    for col in REQUIRED_COLUMNS:
        values = pd.to_numeric(df[col], errors="coerce").to_numpy(np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            where = f"row {i}"
            if "session" in df.columns and "t_ns" in df.columns:
                where += f" (session {df['session'].iloc[i]!r}, t_ns {df['t_ns'].iloc[i]})"
            raise ValueError(f"{name}: column {col!r} has {int(bad.sum())} non-finite value(s), first at "
                             f"{where}: {df[col].iloc[i]!r}")
    return df


def load_splits(folder: str | Path) -> dict[str, pd.DataFrame]:
    folder = Path(folder)
    out = {}
    for split in SPLITS:
        path = folder / f"{split}.parquet"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: dataset split missing (run `dvc repro dataset`)")
        out[split] = validate_split(add_derived_inputs(pd.read_parquet(path)), str(path))
    return out


def synthetic_dataset(n_rows: int = 3000, seed: int = 0, current_min_a: float = 10.0,
                      current_max_a: float = 80.0) -> dict[str, pd.DataFrame]:
    """A plausible stand-in for ``data/processed/dataset`` (tests and benchmarks only, never the pipeline).

    ISA-like pressure/temperature over 0–5500 m; targets are smooth functions of the air-density ratio σ
    and the motor temperature, in the ranges of CONTRACTS.md §6; I_safe falls with temperature and σ,
    and the label I_limit sits 5 % under it, inside [I_min, I_max]. Split by session (60/20/20).
    """
    rng = np.random.default_rng(seed)
    n = int(n_rows)
    alt = rng.uniform(0.0, 5500.0, n)
    pressure = np.clip(101325.0 * (1 - 2.25577e-5 * alt) ** 5.25588 + rng.normal(0, 150, n), 50_000, 101_000)
    temp = np.clip(15.0 - 0.0065 * alt + rng.normal(0, 3, n), -10.0, 20.0)
    rh = rng.uniform(10, 90, n)
    current = rng.uniform(5, 60, n)
    omega = rng.uniform(1500, 4000, n)
    thrust = rng.uniform(40, 120, n)
    motor_temp = rng.uniform(0, 100, n)
    sigma = pressure / (287.05 * (temp + 273.15)) / 1.225
    omega_opt = np.clip(2300.0 / np.sqrt(sigma) * np.sqrt(thrust / 80.0) + 8.0 * (current - 30.0), 1500, 4000)
    pitch_opt = np.clip(12.0 + 14.0 * (1.0 - sigma) + 0.002 * (omega - 2750.0), 5, 30)
    band = current_max_a - current_min_a
    safe = current_min_a + band * np.clip((115.0 - motor_temp) / 115.0 * sigma ** 0.3, 0.02, 1.05)
    limit = np.clip(0.95 * safe, current_min_a, current_max_a)
    session = np.array([f"syn_{i % 10:02d}" for i in range(n)])
    df = pd.DataFrame({"alt_fused_m": alt, "amb_temp_c": temp, "pressure_pa": pressure, "rh_pct": rh,
                       "esc_input_current_a": current, "omega_rpm": omega, "motor_temp_c": motor_temp,
                       "thrust_req_n": thrust,
                       "omega_opt_rpm": omega_opt, "pitch_opt_deg": pitch_opt, "current_limit_a": limit,
                       "current_safe_a": safe, "campaign": "synthetic", "session": session,
                       "t_ns": np.arange(n, dtype=np.int64) * 50_000_000})
    df = add_derived_inputs(df)
    idx = np.arange(n) % 10
    return {"train": df[idx < 6].reset_index(drop=True), "val": df[(idx >= 6) & (idx < 8)].reset_index(drop=True),
            "test": df[idx >= 8].reset_index(drop=True)}


# ---------------------------------------------------------------------------------------------- loss

def hybrid_loss(pred_n: torch.Tensor, target_n: torch.Tensor, safe_n: torch.Tensor,
                lambda_heat: float, current_weight: float = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L, L_ETE, L_Heat) on normalised outputs; column 2 of ``pred_n``/``target_n`` is u = σ(z_2), its squared
    error weighted by ``current_weight`` in L_ETE (1: the paper's sum, computed as before)."""
    sq = (pred_n - target_n) ** 2
    if current_weight != 1.0:
        sq = sq * torch.tensor([1.0, 1.0, float(current_weight)], dtype=sq.dtype)
    mse = sq.sum(dim=1).mean()
    heat = torch.clamp(pred_n[:, 2] - safe_n, min=0.0).pow(2).mean()
    return mse + lambda_heat * heat, mse, heat


def thrust_loss(pred_n: torch.Tensor, target_n: torch.Tensor, coef_n: torch.Tensor) -> torch.Tensor:
    """L_Thrust = mean((ΔT/T_ref)²) on the normalised (ω_n, δ_n) error e = pred − target; ``coef_n`` (N,7) holds
    (T_ω, T_δ, T_ωω, T_ωδ, T_δδ) per T_ref in normalised output units and the Taylor model's radius (r_ω, r_δ)
    (:func:`thrust_coefficients`): the quadratic part takes e clamped to ±r, so that far from the label (early in
    training) the term is the linear one and the quadratic's far branch of zeros is no minimum."""
    e_w = pred_n[:, 0] - target_n[:, 0]
    e_d = pred_n[:, 1] - target_n[:, 1]
    c_w = torch.maximum(torch.minimum(e_w, coef_n[:, 5]), -coef_n[:, 5])
    c_d = torch.maximum(torch.minimum(e_d, coef_n[:, 6]), -coef_n[:, 6])
    rel = (coef_n[:, 0] * e_w + coef_n[:, 1] * e_d
           + 0.5 * (coef_n[:, 2] * c_w * c_w + 2.0 * coef_n[:, 3] * c_w * c_d + coef_n[:, 4] * c_d * c_d))
    return rel.pow(2).mean()


def thrust_coefficients(df: pd.DataFrame, norm: Normaliser, floor_n: float) -> np.ndarray:
    """(N,7) float32: the Taylor coefficients of ``thrust.THRUST_COLUMNS`` per T_ref = max(T_label, floor), with
    Δω = ω_range·Δω_n and Δδ = δ_range·Δδ_n (the normaliser's target ranges), and the model's radius
    (``thrust.TAYLOR_RADIUS_RPM``, ``TAYLOR_RADIUS_DEG``) in the same units."""
    missing = [c for c in thrust_model.THRUST_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"train.lambda_thrust > 0 needs the thrust columns {missing} (thrust.with_thrust_columns)")
    c = df[list(thrust_model.THRUST_COLUMNS)].to_numpy(np.float64)
    rw, rd = (float(v) for v in norm.y_range)
    ref = np.maximum(c[:, 0], float(floor_n))
    out = np.stack([c[:, 1] * rw, c[:, 2] * rd, c[:, 3] * rw * rw, c[:, 4] * rw * rd, c[:, 5] * rd * rd], axis=1)
    radius = np.broadcast_to([thrust_model.TAYLOR_RADIUS_RPM / rw, thrust_model.TAYLOR_RADIUS_DEG / rd], (len(c), 2))
    return np.concatenate([out / ref[:, None], radius], axis=1).astype(np.float32)


def temperature_copies(df: pd.DataFrame, copies: int, seed: int, span: tuple | None = None) -> pd.DataFrame:
    """``copies`` copies of ``df`` with ``motor_temp_c`` redrawn uniformly over ``df``'s range (seeded), every other
    column kept: the labels' (ω, δ) and their thrust hardly depend on the motor temperature (the rotor's thrust does
    not), so the thrust term about the same label point applies to them. ``span``: (lo, hi) instead of df's range."""
    if copies <= 0:
        return df.iloc[:0]
    rng = np.random.default_rng(int(seed))
    lo, hi = span or (float(df["motor_temp_c"].min()), float(df["motor_temp_c"].max()))
    out = pd.concat([df] * int(copies), ignore_index=True)
    out["motor_temp_c"] = rng.uniform(lo, hi, len(out))
    return out


def full_loss(pred_n, target_n, safe_n, coef_n, lambda_heat: float, lambda_thrust: float, current_weight: float = 1.0):
    """(L, L_ETE, L_Heat, L_Thrust): :func:`hybrid_loss` (w_I = ``current_weight``) plus λ_T · :func:`thrust_loss`
    (``coef_n`` None: 0)."""
    total, mse, heat = hybrid_loss(pred_n, target_n, safe_n, lambda_heat, current_weight)
    if coef_n is None or lambda_thrust == 0.0:
        return total, mse, heat, torch.zeros(())
    thr = thrust_loss(pred_n, target_n, coef_n)
    return total + lambda_thrust * thr, mse, heat, thr


@dataclass
class TrainResult:
    model: Haarn
    history: list[dict[str, float]] = field(default_factory=list)
    best_epoch: int = 0
    best_val_loss: float = float("inf")
    epochs_run: int = 0
    seconds: float = 0.0
    main_best_epoch: int | None = None    # the main phase's best epoch when a dropout-off phase followed


def _tensors(df: pd.DataFrame, norm: Normaliser) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    x = torch.from_numpy(np.array(df[list(norm.input_columns)].to_numpy(np.float32), copy=True))
    y = torch.from_numpy(norm.normalise_targets(df[list(TARGET_COLUMNS)].to_numpy(np.float64)))
    s = torch.from_numpy(norm.normalise_current(df[SAFE_CURRENT_COLUMN].to_numpy(np.float64)).astype(np.float32))
    return x, y, s


def _coef_tensor(df: pd.DataFrame, norm: Normaliser, cfg: TrainConfig, lam_t: float) -> torch.Tensor | None:
    return torch.from_numpy(thrust_coefficients(df, norm, cfg.thrust_ref_floor_n)) if lam_t > 0.0 else None


def _evaluate_loss(model: Haarn, x, y, s, lam: float, c=None, lam_t: float = 0.0,
                   w_i: float = 1.0) -> tuple[float, ...]:
    model.eval()
    with torch.no_grad():
        return tuple(float(v) for v in full_loss(model.normalised_outputs(x), y, s, c, lam, lam_t, w_i))


def _epoch(model: Haarn, opt, tensors, gen, cfg: TrainConfig, lam_t: float, noise_sd: torch.Tensor,
           w_i: float = 1.0, copies: torch.Tensor | None = None) -> np.ndarray:
    """One pass over the training tensors (x, y, s, c) in a seeded permutation; the mean (L, L_ETE, L_Heat, L_Thrust).
    ``copies``: the inputs of the rows' motor-temperature copies (row-aligned): each batch adds λ_T · their
    :func:`thrust_loss` against the same rows' labels and coefficients (one forward pass for both)."""
    xt, yt, st, ct = tensors
    model.train()
    n = len(xt)
    perm = torch.randperm(n, generator=gen)
    sums = np.zeros(4)
    seen = 0
    for start in range(0, n, int(cfg.batch_size)):
        idx = perm[start:start + int(cfg.batch_size)]
        if len(idx) < 2:       # BatchNorm needs two samples in training mode
            continue
        xb = xt[idx]
        if bool((noise_sd > 0).any()):
            xb = xb + torch.randn(xb.shape, generator=gen) * noise_sd
        if copies is None:
            losses = full_loss(model.normalised_outputs(xb), yt[idx], st[idx], None if ct is None else ct[idx],
                               cfg.lambda_heat, lam_t, w_i)
        else:
            out = model.normalised_outputs(torch.cat([xb, copies[idx]]))
            losses = list(full_loss(out[:len(idx)], yt[idx], st[idx], ct[idx], cfg.lambda_heat, lam_t, w_i))
            extra = lam_t * thrust_loss(out[len(idx):], yt[idx], ct[idx])
            losses[0] = losses[0] + extra
            losses[3] = losses[3] + extra / lam_t
        opt.zero_grad(set_to_none=True)
        losses[0].backward()
        opt.step()
        k = len(idx)
        sums += k * np.array([float(v.detach()) for v in losses])
        seen += k
    return sums / max(seen, 1)


def _copy_tensors(train_df, val_df, norm: Normaliser, cfg: TrainConfig, lam_t: float) -> dict:
    """{"copies", "val_copies"}: the inputs of one motor-temperature copy of each training / validation row
    (:func:`temperature_copies` over the training split's range), when ``cfg.thrust_temp_copies`` and λ_T > 0."""
    if not cfg.thrust_temp_copies or lam_t <= 0.0 or "motor_temp_c" not in norm.input_columns:
        return {}
    span = (float(train_df["motor_temp_c"].min()), float(train_df["motor_temp_c"].max()))
    out = {}
    for key, df, k in (("copies", train_df, 0), ("val_copies", val_df, 1)):
        c = temperature_copies(df, 1, cfg.seed + k, span)
        out[key] = torch.from_numpy(np.array(c[list(norm.input_columns)].to_numpy(np.float32), copy=True))
    return out


def _lr(cfg: TrainConfig, epoch: int, phase: str) -> float | None:
    if phase == "dropout_off":
        return cfg.learning_rate * cfg.dropout_off_lr_frac
    if cfg.lr_schedule == "cosine":
        frac = (epoch - 1) / max(int(cfg.epochs) - 1, 1)
        return cfg.learning_rate * (cfg.lr_final_frac + (1 - cfg.lr_final_frac) * 0.5 * (1 + np.cos(np.pi * frac)))
    return None


def _phase(model: Haarn, opt, tensors, val, gen, cfg: TrainConfig, lam_t: float, noise_sd, result: "TrainResult",
           state: dict, epochs: int, phase: str, progress) -> None:
    """Epochs of one phase with early stopping on the validation loss (``state["best"]``: the best weights so far,
    over every phase; ``state["w_i"]``: the fit's ``current_weight``)."""
    w_i = float(state.get("w_i", 1.0))
    stale = 0
    first = result.epochs_run + 1
    bar = _progress(range(first, first + int(epochs)), desc=f"train {model.core_sizes[0]}-input HAARN epoch",
                    enabled=progress)
    for epoch in bar:
        lr = _lr(cfg, epoch, phase)
        if lr is not None:
            for g in opt.param_groups:
                g["lr"] = lr
        extra = {"copies": state["copies"]} if state.get("copies") is not None else {}
        tr = _epoch(model, opt, tensors, gen, cfg, lam_t, noise_sd, w_i, **extra)
        va = _evaluate_loss(model, *val[:3], cfg.lambda_heat, val[3], lam_t, w_i)
        if state.get("val_copies") is not None:
            model.eval()
            with torch.no_grad():
                extra = float(thrust_loss(model.normalised_outputs(state["val_copies"]), val[1], val[3]))
            va = (va[0] + lam_t * extra, va[1], va[2], va[3] + extra)
        result.history.append({"epoch": epoch, "train_loss": float(tr[0]), "train_mse": float(tr[1]), "train_heat": float(tr[2]),
                               "train_thrust": float(tr[3]), "val_loss": va[0], "val_mse": va[1], "val_heat": va[2],
                               "val_thrust": va[3], **({"dropout_off": 1.0} if phase == "dropout_off" else {})})
        result.epochs_run = epoch
        bar.set_postfix(train=f"{tr[0]:.4g}", val=f"{va[0]:.4g}")
        if va[0] < result.best_val_loss - cfg.early_stopping_min_delta:
            result.best_val_loss, result.best_epoch, stale = va[0], epoch, 0
            state["best"] = copy.deepcopy(model.state_dict())
        else:
            stale += 1
            if stale >= int(cfg.early_stopping_patience):
                break


def train_haarn(train_df: pd.DataFrame, val_df: pd.DataFrame, cfg: TrainConfig,
                progress: bool | None = None, input_columns=INPUT_COLUMNS,
                lambda_thrust: float | None = None, dropout_off_epochs: int | None = None,
                current_weight: float | None = None) -> TrainResult:
    """Fit HAARN (Adam, mini-batches, early stopping on the validation loss); deterministic for a seed.
    ``input_columns``: the variant's inputs (default: the deployed ``haarn``). ``lambda_thrust``: λ_T of this fit
    (None: ``cfg.lambda_thrust``; > 0 needs the splits' ``thrust.THRUST_COLUMNS``). ``dropout_off_epochs`` (None:
    ``cfg.dropout_off_epochs``): after the main phase, continue from its best weights for up to this many epochs
    with the dropout off (``TrainConfig.dropout_off_epochs``). ``current_weight``: w_I of this fit (None:
    ``cfg.current_weight``). The fitted model carries the guard's training
    support (:func:`pipeline.learn.model.fit_support`)."""
    lam_t = float(cfg.lambda_thrust if lambda_thrust is None else lambda_thrust)
    off_epochs = int(cfg.dropout_off_epochs if dropout_off_epochs is None else dropout_off_epochs)
    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(int(cfg.num_threads))
    torch.use_deterministic_algorithms(True)
    try:
        t0 = time.perf_counter()
        norm = Normaliser.fit(train_df, cfg.current_limit_min_a, cfg.current_limit_max_a, input_columns)
        model = build_haarn(norm, seed=cfg.seed)
        # training-time input noise (physical units), only on this variant's inputs
        noise_sd = torch.tensor([float(cfg.input_noise.get(c, 0.0)) for c in input_columns], dtype=torch.float32)
        gen = torch.Generator().manual_seed(int(cfg.seed))
        tensors = (*_tensors(train_df, norm), _coef_tensor(train_df, norm, cfg, lam_t))
        val = (*_tensors(val_df, norm), _coef_tensor(val_df, norm, cfg, lam_t))
        opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        result = TrainResult(model=model)
        state = {"best": copy.deepcopy(model.state_dict()), **_copy_tensors(train_df, val_df, norm, cfg, lam_t),
                 "w_i": float(cfg.current_weight if current_weight is None else current_weight)}
        _phase(model, opt, tensors, val, gen, cfg, lam_t, noise_sd, result, state, int(cfg.epochs), "main", progress)
        if off_epochs > 0:
            model.load_state_dict(state["best"])
            p_drop, model.core.drop2.p = model.core.drop2.p, 0.0
            result.main_best_epoch = result.best_epoch
            _phase(model, opt, tensors, val, gen, cfg, lam_t, noise_sd, result, state, off_epochs, "dropout_off",
                   progress)
            model.core.drop2.p = p_drop
        model.load_state_dict(state["best"])
        model.eval()
        model.support = fit_support(norm.normalise_inputs(train_df[list(input_columns)].to_numpy(np.float64)),
                                    norm.normalise_inputs(val_df[list(input_columns)].to_numpy(np.float64)),
                                    cfg.support_points, cfg.support_quantile, cfg.support_factor, cfg.seed,
                                    support_dims(tuple(input_columns)))
        result.seconds = time.perf_counter() - t0
        return result
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)


def predict(model: Haarn, df: pd.DataFrame) -> np.ndarray:
    model.eval()
    with torch.inference_mode():
        return model(torch.from_numpy(np.array(df[list(model.input_columns)].to_numpy(np.float32), copy=True))).numpy().astype(np.float64)


def current_limit_by_session(pred: np.ndarray, df: pd.DataFrame, top: int = 5) -> dict[str, dict[str, float]]:
    """The ``top`` sessions of ``df`` with the largest I_limit RMSE: rows, RMSE [A], mean label and prediction [A]
    and the motor-temperature range [°C] (where a split's I_limit error comes from)."""
    err = np.asarray(pred, np.float64)[:, 2] - df["current_limit_a"].to_numpy(np.float64)
    keys = (df["campaign"].astype(str) + "/" + df["session"].astype(str)).to_numpy() if "session" in df else \
        np.full(len(df), "all")
    out = {}
    for k in np.unique(keys):
        m = keys == k
        out[str(k)] = {"rows": int(m.sum()), "rmse_a": float(np.sqrt(np.mean(err[m] ** 2))),
                       "label_mean_a": float(df["current_limit_a"].to_numpy(np.float64)[m].mean()),
                       "pred_mean_a": float(np.asarray(pred, np.float64)[m, 2].mean()),
                       "motor_temp_min_c": float(df["motor_temp_c"].to_numpy(np.float64)[m].min()),
                       "motor_temp_max_c": float(df["motor_temp_c"].to_numpy(np.float64)[m].max())}
    return dict(sorted(out.items(), key=lambda kv: -kv[1]["rmse_a"])[:top])


def labels_below_band(df: pd.DataFrame, cfg: TrainConfig) -> int:
    """Rows whose I_limit label lies below I_min: the sigmoid band cannot reach them (an irreducible error)."""
    return int(np.sum(df["current_limit_a"].to_numpy(np.float64) < cfg.current_limit_min_a - 1e-9))


def unavoidable_violation_rate(df: pd.DataFrame, cfg: TrainConfig) -> float:
    """Share of samples whose I_safe lies below I_min: no I_limit in the sigmoid band can respect them."""
    return float(np.mean(df[SAFE_CURRENT_COLUMN].to_numpy(np.float64) < cfg.current_limit_min_a))


def plot_history(history: list[dict[str, float]], best_epoch: int):
    import matplotlib  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

    h = pd.DataFrame(history)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for key, style in (("train_loss", "-"), ("val_loss", "-"), ("train_mse", "--"), ("val_mse", "--")):
        axes[0].plot(h["epoch"], h[key], style, label=key)
    axes[0].set_yscale("log")
    axes[0].set_xlabel("epoch")
    axes[0].set_ylabel("loss (normalised units, log)")
    axes[0].set_title("hybrid loss L and L_ETE (normalised units)")
    axes[1].plot(h["epoch"], h["train_heat"], label="train L_Heat")
    axes[1].plot(h["epoch"], h["val_heat"], label="val L_Heat")
    axes[1].set_xlabel("epoch")
    axes[1].set_ylabel("L_Heat (normalised units)")
    axes[1].set_title("thermal penalty (before λ_H)")
    for ax in axes:
        ax.axvline(best_epoch, color="grey", lw=0.8, ls=":")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    return fig


# ---------------------------------------------------------------------------------------------- MLflow

def log_training_run(result: TrainResult, splits: dict[str, pd.DataFrame], cfg: TrainConfig, metrics: dict,
                     root: Path, dataset_folder: Path, artifacts: list[Path], **kwargs) -> dict[str, Any]:
    """The MLflow runs of a training (``pipeline.tracking.log_training_run``)."""
    return tracking.log_training_run(result, splits, cfg, metrics, root, dataset_folder, artifacts, **kwargs)


# ---------------------------------------------------------------------------------------------- stage

def calibrated_rotors(root: Path, params: dict[str, Any], splits: dict[str, pd.DataFrame],
                      required: bool) -> tuple[dict, str | None]:
    """(vehicle -> calibrated rotor of ``models/vehicles/<vehicle>.json``, None) for every vehicle in the splits.
    A missing file is an error when ``required`` (λ_T > 0), else ``({}, why)``: the consistency figures are left
    out (test roots without a calibrated vehicle)."""
    names = {str(v) for df in splits.values() if "vehicle" in df.columns for v in df["vehicle"].unique()}
    names |= {str(v) for v in ((params.get("dataset") or {}).get("vehicles") or [DEFAULT_VEHICLE])}
    missing = [calibrated_path(n, root) for n in sorted(names) if not calibrated_path(n, root).is_file()]
    if missing and not required:
        return {}, f"{missing[0]} missing"
    return {n: thrust_model.load_rotor(calibrated_path(n, root)) for n in sorted(names)}, None


def augmented_train(root: Path, params: dict[str, Any], train_df: pd.DataFrame, cfg: TrainConfig
                    ) -> tuple[pd.DataFrame, dict]:
    """The training split with ``train.augment``'s relabelled copies (pipeline.learn.augment), made with each
    vehicle's calibrated plant (``models/vehicles/<vehicle>.json``) and its label_table@ rotor table."""
    acfg = AugmentConfig.from_dict(cfg.augment, VARIANTS)
    if acfg.copies == 0:
        return train_df, {"copies": 0}
    paths = Paths(root)
    label_config = LabelConfig.from_params(params.get("labels"))
    plants, tables = {}, {}
    for name in sorted(train_df["vehicle"].astype(str).unique()):
        plants[name] = thrust_model.load_plant(calibrated_path(name, paths.root))
        tables[name], _ = stage_table(paths, name, plants[name], label_config)
    t0 = time.perf_counter()
    out, stats = augment(train_df, plants, tables, label_config, acfg, cfg.seed,
                         where=paths.rel(paths.dataset / "train.parquet"))
    stats.update(variants=list(acfg.variants), seconds=time.perf_counter() - t0)
    return out, stats


def thrust_consistency(model: Haarn, splits: dict[str, pd.DataFrame], rotors: dict) -> dict[str, dict]:
    """Per split: the thrust error of the model's own (ω, δ) on the calibrated rotor (``thrust.consistency``)."""
    out = {}
    for name in ("train", "test"):
        pred = predict(model, splits[name])
        out[name] = thrust_model.consistency(pred[:, 0], pred[:, 1], splits[name], rotors, DEFAULT_VEHICLE)
    return out


DEFAULT_VEHICLE = "haarn-hex-50kg"


def run_stage(root: Path, params: dict[str, Any], splits: dict[str, pd.DataFrame] | None = None,
              track: bool = True) -> dict[str, Any]:
    """Train, evaluate, write the stage outputs under ``root``; return the train.json metrics."""
    paths = Paths(root)
    cfg = TrainConfig.from_params(params)
    if track:   # tags now, before DVC rewrites dvc.lock; a bad `tracking` section fails before training
        tracking.TrackingConfig.from_params(params)
        tags = tracking.run_tags("train", paths.root, params, ("seed", "train", "tracking"))
        # issue 12: the vehicle(s) whose labels the model learned (dataset.vehicles)
        tags["vehicle"] = ",".join(str(v) for v in ((params.get("dataset") or {}).get("vehicles") or ["haarn-hex-50kg"]))
    dataset_folder = paths.dataset
    splits = splits if splits is not None else load_splits(dataset_folder)
    needs_rotor = any(cfg.lambda_thrust > 0 and name in cfg.thrust_variants for name in cfg.variants)
    rotors, no_rotor = calibrated_rotors(paths.root, params, splits, needs_rotor)
    logged_splits = splits        # MLflow logs the dataset files' columns, not the per-run thrust columns
    train_aug, aug_stats = augmented_train(paths.root, params, splits["train"], cfg)
    if rotors:
        splits = {k: thrust_model.split_with_thrust_columns(v, rotors, DEFAULT_VEHICLE) for k, v in splits.items()}
        if aug_stats["copies"]:
            train_aug = thrust_model.split_with_thrust_columns(train_aug, rotors, DEFAULT_VEHICLE)
    aug_variants = set(aug_stats.get("variants", ()))
    variants: dict[str, dict[str, Any]] = {}
    results: dict[str, TrainResult] = {}
    for name in cfg.variants:          # the default first: its figures are the stage's top-level contract keys
        fix = name in cfg.thrust_variants      # the thrust-consistency fix (λ_T, dropout-off epochs): haarn only
        lam_t = cfg.lambda_thrust if fix else 0.0
        train_df = train_aug if name in aug_variants else splits["train"]
        res = train_haarn(train_df, splits["val"], cfg, input_columns=VARIANTS[name], lambda_thrust=lam_t,
                          dropout_off_epochs=cfg.dropout_off_epochs if fix else 0,
                          current_weight=cfg.current_weight if fix else 1.0)
        results[name] = res
        variants[name] = {
            "input_columns": list(VARIANTS[name]), "architecture": "-".join(map(str, res.model.core_sizes)),
            "test": output_errors(predict(res.model, splits["test"]), splits["test"]),
            "val": output_errors(predict(res.model, splits["val"]), splits["val"]),
            "epochs_run": res.epochs_run, "best_epoch": res.best_epoch, "best_val_loss": res.best_val_loss,
            "lambda_thrust": lam_t, "dropout_off_epochs": cfg.dropout_off_epochs if fix else 0,
            "current_weight": cfg.current_weight if fix else 1.0,
            "augment": aug_stats if name in aug_variants else {"copies": 0}, "train_rows": int(len(train_df)),
            "main_best_epoch": res.main_best_epoch, "thrust_consistency": (thrust_consistency(res.model, splits, rotors) if rotors
                                                       else {"skipped": no_rotor}),
            "train_seconds": res.seconds, "support_threshold": res.model.support["threshold"],
            "support_points": int(len(res.model.support["points"])), "model_file": paths.rel(paths.models / MODEL_FILES[name])}
        save_haarn(res.model, paths.models / MODEL_FILES[name],
                   {"seed": cfg.seed, "variant": name, "epochs_run": res.epochs_run, "best_epoch": res.best_epoch,
                    "lambda_thrust": lam_t, "train_config": asdict(cfg)})
    result = results[DEFAULT_VARIANT]
    d = variants[DEFAULT_VARIANT]
    metrics = {
        "params": count_parameters(result.model), "params_folded": folded_parameter_count(),
        "macs": count_macs(), "architecture": "-".join(map(str, LAYER_SIZES)),
        "test": d["test"], "val": d["val"], "epochs_run": result.epochs_run, "best_epoch": result.best_epoch,
        "best_val_loss": result.best_val_loss, "lambda_heat": cfg.lambda_heat, "seed": cfg.seed,
        "lambda_thrust": d["lambda_thrust"], "thrust_consistency": d["thrust_consistency"],
        "rows": {s: len(df) for s, df in splits.items()}, "augment": d["augment"],
        "test_unavoidable_violation_rate": unavoidable_violation_rate(splits["test"], cfg),
        "current_limit_labels_below_band": {s: labels_below_band(df, cfg) for s, df in splits.items()},
        "test_current_limit_worst_sessions": current_limit_by_session(predict(result.model, splits["test"]),
                                                                      splits["test"]),
        "loss_units": "normalised (min-max targets; currents in (I-I_min)/(I_max-I_min))",
        "variant": DEFAULT_VARIANT, "variants": variants,
    }
    model_path = paths.models / MODEL_FILES[DEFAULT_VARIANT]
    fig_dir = paths.figures / "train"
    atomicio.save_figure(fig_dir / "loss.png", plot_history(result.history, result.best_epoch))
    metrics_path = paths.metrics("train")
    atomicio.write_json(metrics_path, metrics)
    run_info: dict[str, Any] = {"run_id": None}
    if track:
        run_info = log_training_run(result, logged_splits, cfg, metrics, paths.root, dataset_folder,
                                    [metrics_path, fig_dir, model_path], tags=tags, params=params,
                                    model_path=model_path)
    atomicio.write_json(paths.models / "haarn_run.json", run_info)
    return metrics
