"""HAARN: the High-Altitude Adaptive Regulation Network of the paper's §3.3, with its normaliser.

Mathematics (paper symbols)
---------------------------
Inputs X = (H_fusion, T_env, P_abs, RH, I_motor, ω_motor, T_surface) are min-max normalised with the
minimum and maximum of the *training split only*:

    x_n = (x − x_min) / (x_max − x_min)                          (a constant feature gets range 1)

The network is the 7-128-64-32-3 fully connected topology of Figure 3:

    h1 = ReLU(BN1(W1 x_n + b1))          128   (BatchNorm after hidden layer 1)
    h2 = Dropout_0.2(ReLU(W2 h1 + b2))    64   (Dropout p = 0.2 at hidden layer 2)
    h3 = ReLU(BN3(W3 h2 + b3))            32   (BatchNorm after hidden layer 3)
    z  = W4 h3 + b4                        3

Outputs: ω_opt and δ_pitch are linear in z (de-normalised with the training-split min-max of the targets),
I_limit is a sigmoid scaled to the motor's safe operating band [I_min, I_max] (params
``train.current_limit_min_a / current_limit_max_a``):

    ω_opt   = ω_min + (ω_max − ω_min) · z_0
    δ_pitch = δ_min + (δ_max − δ_min) · z_1
    I_limit = I_min + (I_max − I_min) · σ(z_2)

so the *normalised* outputs used by the loss are (z_0, z_1, σ(z_2)), each on the [0, 1] scale of its target.

``HaarnCore`` maps normalised inputs to z (it carries ``QuantStub``/``DeQuantStub`` so that eager-mode
post-training quantization can convert it unchanged); ``Haarn`` wraps it with the normaliser (buffers,
saved with the weights) and the output head, and takes and returns physical units.
"""
from __future__ import annotations

import io
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import nn

from .. import atomicio

# The paper's seven inputs as printed (Table/§3.3). The paper's I_motor is, in its data, ESC telemetry (flights)
# and the stand's supply current (chamber): the ESC *input* (bus-side) current ``esc_input_current_a``, never the
# motor phase current ``motor_phase_current_a``.
PAPER_INPUT_COLUMNS: tuple[str, ...] = ("alt_fused_m", "amb_temp_c", "pressure_pa", "rh_pct", "esc_input_current_a",
                                        "omega_rpm", "motor_temp_c")
# The default variant (issue 11): inputs that do not close a loop through the plant — the per-rotor thrust
# demand (label: T_req; in flight: the altitude loop's demand), the air state and the motor temperature.
HAARN_INPUT_COLUMNS: tuple[str, ...] = ("thrust_req_n", "pressure_pa", "amb_temp_c", "rh_pct", "motor_temp_c")
VARIANTS: dict[str, tuple[str, ...]] = {"haarn": HAARN_INPUT_COLUMNS, "haarn_paper": PAPER_INPUT_COLUMNS}
# The inputs the guard's support distance is measured on: the ones that set the operating point (demand or
# telemetry, and the air). Humidity and motor temperature are left to their own checks: the sessions of a
# campaign each have their own (a validation flight is "far" in them while its air and thrust are well covered),
# and their effect on the set-point is small; the I_limit they drive is floored at the need in flight.
SUPPORT_COLUMNS: dict[str, tuple[str, ...]] = {
    "haarn": ("thrust_req_n", "pressure_pa", "amb_temp_c"),
    "haarn_paper": ("alt_fused_m", "amb_temp_c", "pressure_pa", "esc_input_current_a", "omega_rpm")}
DEFAULT_VARIANT = "haarn"
# Inputs derived from the sensed ones by physics (computed the same way in the dataset splits — train.load_splits —
# and in flight from the Observation — control.haarn.DERIVED_QUANTITIES; never from truth):
#   air_density_kgm3      ρ = ρ(P_abs, T_env, RH), humid air (atmosphere.air_density, the formula of the labels)
#   induced_velocity_mps  v_h = sqrt(T / (2 ρ A)), the ideal hover induced velocity of one rotor (A: disk area of the
#                         rotor geometry): the speed a rotor needs scales with it, so the network interpolates across
#                         warm and cold air at one thrust instead of learning sqrt(T/ρ) from sparse (T, P, T_env) points.
ROTOR_DISK_AREA_M2: float = math.pi * (0.5 * 0.8128) ** 2       # 32-in rotor (physics.params.RotorParams geometry)
DERIVED_INPUTS: dict[str, tuple[str, ...]] = {"air_density_kgm3": ("pressure_pa", "amb_temp_c", "rh_pct"),
                                              "induced_velocity_mps": ("thrust_req_n", "pressure_pa", "amb_temp_c",
                                                                       "rh_pct")}


def air_density_kgm3(pressure_pa, amb_temp_c, rh_pct):
    from ..physics import atmosphere  # lazy: physics.atmosphere pulls numba at import; only this path needs it
    return atmosphere.air_density(pressure_pa, amb_temp_c, rh_pct)


def induced_velocity_mps(thrust_n, density_kgm3):
    return np.sqrt(np.maximum(np.asarray(thrust_n, float), 0.0) / (2.0 * np.asarray(density_kgm3, float)
                                                                    * ROTOR_DISK_AREA_M2))


def add_derived_inputs(df):
    """``df`` with the DERIVED_INPUTS columns computed from its sensed ones (a copy; unchanged if present)."""
    missing = [c for c in DERIVED_INPUTS if c not in df.columns]
    if not missing or not all(c in df.columns for c in ("pressure_pa", "amb_temp_c", "rh_pct", "thrust_req_n")):
        return df
    df = df.copy()
    rho = air_density_kgm3(df["pressure_pa"].to_numpy(float), df["amb_temp_c"].to_numpy(float),
                           df["rh_pct"].to_numpy(float))
    df["air_density_kgm3"] = rho
    df["induced_velocity_mps"] = induced_velocity_mps(df["thrust_req_n"].to_numpy(float), rho)
    return df
INPUT_COLUMNS: tuple[str, ...] = VARIANTS[DEFAULT_VARIANT]     # the deployed (default) model's inputs
# The physical quantity of each dataset input column, named as the controller's Observation names it. One
# vocabulary: a current column has the same name in the data and in the Observation (``esc_input_current_a``,
# ``motor_phase_current_a``); a model trained on the ESC input current is fed the ESC input current
# (tests/test_control_haarn.py). The other names differ only where the frame says where a value comes from.
INPUT_QUANTITIES: dict[str, str] = {"alt_fused_m": "alt_m", "amb_temp_c": "amb_temp_c", "pressure_pa": "pressure_pa",
                                    "rh_pct": "rh_pct", "esc_input_current_a": "esc_input_current_a",
                                    "motor_phase_current_a": "motor_phase_current_a", "omega_rpm": "omega_rpm",
                                    "motor_temp_c": "motor_temp_c", "thrust_req_n": "thrust_demand_n",
                                    "air_density_kgm3": "air_density_kgm3", "induced_velocity_mps": "induced_velocity_mps"}
TARGET_COLUMNS: tuple[str, ...] = ("omega_opt_rpm", "pitch_opt_deg", "current_limit_a")
SAFE_CURRENT_COLUMN = "current_safe_a"
HIDDEN_SIZES: tuple[int, ...] = (128, 64, 32)
LAYER_SIZES: tuple[int, ...] = (len(INPUT_COLUMNS), *HIDDEN_SIZES, 3)


def layer_sizes(input_columns: Sequence[str] = INPUT_COLUMNS) -> tuple[int, ...]:
    return (len(input_columns), *HIDDEN_SIZES, 3)


def input_quantities(input_columns: Sequence[str]) -> tuple[str, ...]:
    """The Observation field of each input column; an unknown column is an error, never a guess."""
    unknown = [c for c in input_columns if c not in INPUT_QUANTITIES]
    if unknown:
        raise ValueError(f"HAARN input columns {unknown} have no declared physical quantity (model.INPUT_QUANTITIES)")
    return tuple(INPUT_QUANTITIES[c] for c in input_columns)
DROPOUT_P = 0.2
FORMAT = "haarn_fp32/1"
# Input column names of model files written before the data side named its currents: their ``current_a`` was the
# dataset's ESC input current (such files also declare ``input_quantities``, which load_haarn_module checks).
LEGACY_INPUT_COLUMNS: dict[str, str] = {"current_a": "esc_input_current_a"}


@dataclass(frozen=True)
class Normaliser:
    """Min-max constants fitted on the training split (inputs, ω_opt, δ_pitch) and the I_limit band."""

    x_min: tuple[float, ...]
    x_max: tuple[float, ...]
    y_min: tuple[float, float]          # ω_opt [rpm], δ_pitch [deg]
    y_max: tuple[float, float]
    current_min_a: float                # I_min
    current_max_a: float                # I_max
    input_columns: tuple[str, ...] = PAPER_INPUT_COLUMNS   # files written before variants had the paper's 7

    @classmethod
    def fit(cls, train_df, current_min_a: float, current_max_a: float,
            input_columns: Sequence[str] = INPUT_COLUMNS) -> "Normaliser":
        if not current_max_a > current_min_a:
            raise ValueError(f"train.current_limit_max_a ({current_max_a}) must exceed "
                             f"train.current_limit_min_a ({current_min_a})")
        input_quantities(input_columns)
        x = train_df[list(input_columns)].to_numpy(np.float64)
        y = train_df[list(TARGET_COLUMNS[:2])].to_numpy(np.float64)
        return cls(tuple(map(float, x.min(0))), tuple(map(float, x.max(0))),
                   tuple(map(float, y.min(0))), tuple(map(float, y.max(0))),
                   float(current_min_a), float(current_max_a), tuple(input_columns))

    @property
    def x_range(self) -> np.ndarray:
        r = np.asarray(self.x_max) - np.asarray(self.x_min)
        return np.where(r > 1e-12, r, 1.0)

    @property
    def y_range(self) -> np.ndarray:
        r = np.asarray(self.y_max) - np.asarray(self.y_min)
        return np.where(r > 1e-12, r, 1.0)

    def normalise_inputs(self, x: np.ndarray) -> np.ndarray:
        return ((np.asarray(x, np.float64) - np.asarray(self.x_min)) / self.x_range).astype(np.float32)

    def normalise_targets(self, y: np.ndarray) -> np.ndarray:
        """(N,3) physical targets -> (ω_n, δ_n, u) with u = (I − I_min)/(I_max − I_min)."""
        y = np.asarray(y, np.float64)
        out = np.empty_like(y)
        out[:, :2] = (y[:, :2] - np.asarray(self.y_min)) / self.y_range
        out[:, 2] = self.normalise_current(y[:, 2])
        return out.astype(np.float32)

    def normalise_current(self, current_a: np.ndarray) -> np.ndarray:
        return (np.asarray(current_a, np.float64) - self.current_min_a) / (self.current_max_a - self.current_min_a)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Normaliser":
        return cls(tuple(map(float, d["x_min"])), tuple(map(float, d["x_max"])),
                   tuple(map(float, d["y_min"])), tuple(map(float, d["y_max"])),
                   float(d["current_min_a"]), float(d["current_max_a"]),
                   tuple(LEGACY_INPUT_COLUMNS.get(c, c) for c in (d.get("input_columns") or PAPER_INPUT_COLUMNS)))


class HaarnCore(nn.Module):
    """Normalised inputs (N,n_in) -> pre-activation outputs z (N,3). Layer names are used by quantization."""

    def __init__(self, n_inputs: int = len(INPUT_COLUMNS)):
        super().__init__()
        n0, n1, n2, n3, n4 = (int(n_inputs), *HIDDEN_SIZES, 3)
        self.quant = torch.ao.quantization.QuantStub()
        self.fc1 = nn.Linear(n0, n1)
        self.bn1 = nn.BatchNorm1d(n1)
        self.relu1 = nn.ReLU()
        self.fc2 = nn.Linear(n1, n2)
        self.relu2 = nn.ReLU()
        self.drop2 = nn.Dropout(DROPOUT_P)
        self.fc3 = nn.Linear(n2, n3)
        self.bn3 = nn.BatchNorm1d(n3)
        self.relu3 = nn.ReLU()
        self.out = nn.Linear(n3, n4)
        self.dequant = torch.ao.quantization.DeQuantStub()

    def forward(self, x_n: torch.Tensor) -> torch.Tensor:
        x = self.quant(x_n)
        x = self.relu1(self.bn1(self.fc1(x)))
        x = self.drop2(self.relu2(self.fc2(x)))
        x = self.relu3(self.bn3(self.fc3(x)))
        return self.dequant(self.out(x))


class Haarn(nn.Module):
    """Physical inputs (N,n_in) in ``normaliser.input_columns`` order -> physical outputs (N,3) in TARGET_COLUMNS
    order. ``support``: normalised training inputs and the distance threshold of the runtime guard (or None)."""

    def __init__(self, normaliser: Normaliser, core: nn.Module | None = None, support: dict | None = None):
        super().__init__()
        self.normaliser = normaliser
        self.input_columns = tuple(normaliser.input_columns)
        self.input_quantities = input_quantities(self.input_columns)
        self.support = support
        self.register_buffer("x_min", torch.tensor(normaliser.x_min, dtype=torch.float32))
        self.register_buffer("x_inv_range", torch.tensor(1.0 / normaliser.x_range, dtype=torch.float32))
        self.register_buffer("y_min", torch.tensor(normaliser.y_min, dtype=torch.float32))
        self.register_buffer("y_range", torch.tensor(normaliser.y_range, dtype=torch.float32))
        self.register_buffer("current_band", torch.tensor(
            [normaliser.current_min_a, normaliser.current_max_a - normaliser.current_min_a], dtype=torch.float32))
        self.core = core if core is not None else HaarnCore(len(self.input_columns))
        self.core_sizes = layer_sizes(self.input_columns)

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.x_min) * self.x_inv_range

    def normalised_outputs(self, x: torch.Tensor) -> torch.Tensor:
        """(ω_n, δ_n, σ(z_2)): the outputs on the targets' [0, 1] scales (what the loss compares)."""
        z = self.core(self.normalise(x))
        return torch.cat([z[:, :2], torch.sigmoid(z[:, 2:3])], dim=1)

    def head(self, z: torch.Tensor) -> torch.Tensor:
        """z -> physical (ω_opt, δ_pitch, I_limit)."""
        lin = self.y_min + self.y_range * z[:, :2]
        current = self.current_band[0] + self.current_band[1] * torch.sigmoid(z[:, 2:3])
        return torch.cat([lin, current], dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.core(self.normalise(x)))


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters (weights, biases, BN γ/β); BN running statistics are buffers, not counted."""
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))


def folded_parameter_count(sizes: Sequence[int] = LAYER_SIZES) -> int:
    """Weights + biases once BN is folded into the preceding Linear: what an inference engine stores."""
    return int(sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:])))


def count_macs(sizes: Sequence[int] = LAYER_SIZES) -> int:
    """Multiply-accumulates per inference of the fully connected layers (BN folded)."""
    return int(sum(a * b for a, b in zip(sizes[:-1], sizes[1:])))


# Inputs the support distance leaves to their own checks in any variant (see SUPPORT_COLUMNS; the induced velocity
# is a function of the thrust and the density, which are measured on).
NOT_SUPPORT_COLUMNS: frozenset = frozenset({"rh_pct", "motor_temp_c", "induced_velocity_mps"})


def support_dims(input_columns: Sequence[str]) -> tuple[int, ...]:
    """Indices of the support columns among ``input_columns``: SUPPORT_COLUMNS for a known variant, else every
    input but NOT_SUPPORT_COLUMNS (all of them if that leaves none)."""
    for cols in VARIANTS.values():
        if tuple(cols) == tuple(input_columns):
            name = [k for k, v in VARIANTS.items() if tuple(v) == tuple(input_columns)][0]
            return tuple(input_columns.index(c) for c in SUPPORT_COLUMNS[name])
    dims = tuple(i for i, c in enumerate(input_columns) if c not in NOT_SUPPORT_COLUMNS)
    return dims or tuple(range(len(input_columns)))


def fit_support(train_x_n: np.ndarray, val_x_n: np.ndarray, max_points: int = 4000, quantile: float = 0.99,
                factor: float = 1.5, seed: int = 0, dims: Sequence[int] | None = None) -> dict:
    """The guard's training support: up to ``max_points`` normalised training inputs (seeded subsample) and the
    distance threshold ``factor`` × the ``quantile`` of the validation rows' distances to their nearest support
    point (validation sessions are not in the training split: the distance a new session at familiar
    conditions has)."""
    from scipy.spatial import cKDTree  # lazy: scipy.spatial costs ~0.4 s to import; only the support check needs it

    dims = tuple(range(np.shape(train_x_n)[1])) if dims is None else tuple(int(d) for d in dims)
    x = np.asarray(train_x_n, np.float64)[:, list(dims)]
    val_x_n = np.asarray(val_x_n, np.float64)[:, list(dims)]
    rng = np.random.default_rng(seed)
    if len(x) > max_points:
        x = x[np.sort(rng.choice(len(x), max_points, replace=False))]
    d, _ = cKDTree(x).query(np.asarray(val_x_n, np.float64), k=1)
    q = float(np.quantile(d, quantile)) if len(d) else 0.0
    return {"points": x.astype(np.float32), "threshold": float(factor * q), "val_quantile": q,
            "quantile": float(quantile), "factor": float(factor), "dims": np.asarray(dims, np.float32)}


def build_haarn(normaliser: Normaliser, seed: int | None = None) -> Haarn:
    if seed is not None:
        torch.manual_seed(int(seed))
    return Haarn(normaliser)


def save_haarn(model: Haarn, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
    """Write state_dict + normaliser + metadata (a plain dict: loadable with ``weights_only=True``)."""

    buf = io.BytesIO()
    sup = None
    if model.support is not None:
        sup = {k: (torch.from_numpy(np.asarray(v, np.float32)) if np.ndim(v) else float(v))
               for k, v in model.support.items()}
    torch.save({"format": FORMAT, "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
                "normaliser": model.normaliser.to_dict(), "metadata": dict(metadata or {}),
                "input_columns": list(model.input_columns), "input_quantities": list(model.input_quantities),
                "target_columns": list(TARGET_COLUMNS), "support": sup}, buf)
    return atomicio.write_bytes(path, buf.getvalue())


def load_haarn_module(path: str | Path) -> tuple[Haarn, dict[str, Any]]:
    """The FP32 ``Haarn`` module (eval mode) and its metadata from a file written by :func:`save_haarn`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no HAARN model file (run `dvc repro train`)")
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not a HAARN FP32 model file (format {blob.get('format') if isinstance(blob, dict) else type(blob)!r}, expected {FORMAT!r})")
    sup = blob.get("support")
    if sup is not None:
        sup = {k: (v.numpy() if isinstance(v, torch.Tensor) else v) for k, v in sup.items()}
    model = Haarn(Normaliser.from_dict(blob["normaliser"]), support=sup)
    saved_q = blob.get("input_quantities")
    if saved_q is not None and tuple(saved_q) != model.input_quantities:
        raise ValueError(f"{path}: the file says its inputs are {saved_q}, the code maps its columns to "
                         f"{list(model.input_quantities)}: one vocabulary (model.INPUT_QUANTITIES)")
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model, dict(blob.get("metadata", {}))


class HaarnPredictor:
    """Callable: (N,n_in) float array in the model's input order -> (N,3) float64 (ω_opt rpm, δ_pitch deg,
    I_limit A). ``input_quantities`` names the Observation field of each input (the controller reads them)."""

    def __init__(self, model: Haarn, metadata: dict[str, Any] | None = None):
        self.model = model.eval()
        self.metadata = metadata or {}
        self.input_columns = model.input_columns
        self.input_quantities = model.input_quantities
        self.normaliser = model.normaliser
        self.support = model.support
        self.output_columns = TARGET_COLUMNS

    def __call__(self, x) -> np.ndarray:
        arr = np.asarray(x, dtype=np.float32)
        if arr.ndim == 1:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != len(self.input_columns):
            raise ValueError(f"HAARN expects an (N, {len(self.input_columns)}) array of {self.input_columns}, "
                             f"got shape {arr.shape}")
        with torch.inference_mode():
            return self.model(torch.from_numpy(np.ascontiguousarray(arr))).numpy().astype(np.float64)


def load_haarn(path: str | Path) -> Callable[[np.ndarray], np.ndarray]:
    """Load ``models/haarn_fp32.pt`` as a callable on an (N,7) float array returning (N,3) physical outputs."""
    model, meta = load_haarn_module(path)
    return HaarnPredictor(model, meta)


def output_errors(pred: np.ndarray, df) -> dict[str, float]:
    """Test errors per output and the thermal-violation rate.

    RMSE of ω_opt [rpm], δ_pitch [deg], I_limit [A] against the labels, and the share of samples with
    I_limit,pred > I_safe,model (the calibrated thermal model's safe current, column ``current_safe_a``).
    """
    pred = np.asarray(pred, np.float64)
    y = df[list(TARGET_COLUMNS)].to_numpy(np.float64)
    safe = df[SAFE_CURRENT_COLUMN].to_numpy(np.float64)
    rmse = np.sqrt(np.mean((pred - y) ** 2, axis=0))
    return {"omega_rmse_rpm": float(rmse[0]), "pitch_rmse_deg": float(rmse[1]),
            "current_limit_rmse_a": float(rmse[2]),
            "thermal_violation_rate": float(np.mean(pred[:, 2] > safe)),
            "n_samples": int(len(y))}
