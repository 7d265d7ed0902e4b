"""Units of measure: parse the spellings real files use and convert to the canonical unit of a column.

A canonical column carries its unit in its suffix (docs/CONTRACTS.md section 2): ``pressure_pa`` is in Pa,
``temp_c`` in degrees Celsius, ``thrust_n`` in newtons. A source unit converts to the canonical one by an
affine map ``canonical = scale * value + offset`` (offset only for kelvin -> degC); a source unit of another
dimension than the column's is an error, never a silent guess.
"""
from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass

import numpy as np

# standard gravity, m/s^2 (home: physics/atmosphere): gram-force and kilogram-force are defined with it
from ..physics.atmosphere import G0


class UnitError(ValueError):
    """A unit that is unknown or does not fit the column it is meant for."""


@dataclass(frozen=True)
class Unit:
    name: str          # canonical spelling
    dimension: str     # pressure, length, temperature, ...
    scale: float       # value in the dimension's base unit = scale * value + offset
    offset: float = 0.0


# One row per unit; the base unit of each dimension has scale 1.
_UNIT_TABLE: tuple[Unit, ...] = (
    Unit("Pa", "pressure", 1.0), Unit("hPa", "pressure", 100.0), Unit("kPa", "pressure", 1000.0),
    Unit("mbar", "pressure", 100.0), Unit("bar", "pressure", 1e5),
    Unit("m", "length", 1.0), Unit("mm", "length", 1e-3), Unit("cm", "length", 1e-2), Unit("km", "length", 1e3),
    Unit("degC", "temperature", 1.0), Unit("K", "temperature", 1.0, -273.15),
    Unit("A", "current", 1.0), Unit("mA", "current", 1e-3), Unit("cA", "current", 1e-2),
    Unit("V", "voltage", 1.0), Unit("mV", "voltage", 1e-3), Unit("cV", "voltage", 1e-2),
    Unit("rpm", "angular_speed", 1.0), Unit("rad/s", "angular_speed", 60.0 / (2.0 * np.pi)),
    Unit("deg", "angle", 1.0), Unit("rad", "angle", 180.0 / np.pi), Unit("cdeg", "angle", 1e-2),
    Unit("N", "force", 1.0), Unit("gf", "force", G0 * 1e-3), Unit("kgf", "force", G0),
    Unit("N·m", "torque", 1.0),
    Unit("W", "power", 1.0), Unit("kW", "power", 1e3),
    Unit("%", "fraction", 1.0), Unit("frac", "fraction", 100.0),
    # Pressure altitude in the ISA (QNH 1013.25 hPa) that old PX4 logs give instead of pressure
    # (sensor_combined.baro_alt_meter): converted back to pressure by the ISA law (not affine).
    Unit("m_isa", "pressure", float("nan")),
    Unit("s", "time", 1.0), Unit("ms", "time", 1e-3), Unit("us", "time", 1e-6), Unit("ns", "time", 1e-9),
    Unit("m/s", "speed", 1.0), Unit("m/s2", "acceleration", 1.0), Unit("kg/m3", "density", 1.0),
    Unit("1", "count", 1.0),
)
UNITS: dict[str, Unit] = {u.name: u for u in _UNIT_TABLE}

# Other spellings seen in real files (ArduPilot UNIT records, RCbenchmark headers, PX4 docs).
_ALIASES: dict[str, str] = {
    "pa": "Pa", "hpa": "hPa", "kpa": "kPa", "mbar": "mbar", "millibar": "mbar", "bar": "bar",
    "meter": "m", "meters": "m", "metre": "m",
    "°c": "degC", "ºc": "degC", "degc": "degC", "deg c": "degC", "celsius": "degC", "c": "degC",
    "kelvin": "K", "k": "K",
    "amp": "A", "amps": "A", "ampere": "A", "ma": "mA", "ca": "cA",
    "volt": "V", "volts": "V", "mv": "mV", "cv": "cV",
    "rpm": "rpm", "rev/min": "rpm", "1/min": "rpm", "rad/s": "rad/s", "rads": "rad/s", "rad s-1": "rad/s",
    "deg": "deg", "°": "deg", "degree": "deg", "degrees": "deg", "rad": "rad", "cdeg": "cdeg", "centideg": "cdeg",
    "n": "N", "newton": "N", "gf": "gf", "g": "gf", "kgf": "kgf", "kg": "kgf",
    "n·m": "N·m", "n.m": "N·m", "nm": "N·m", "n m": "N·m", "n*m": "N·m", "n-m": "N·m",
    "w": "W", "watt": "W", "kw": "kW",
    "%": "%", "pct": "%", "percent": "%", "frac": "frac", "fraction": "frac", "ratio": "frac",
    "s": "s", "sec": "s", "ms": "ms", "us": "us", "µs": "us", "μs": "us", "ns": "ns",
    "m/s": "m/s", "m/s/s": "m/s2", "m/s2": "m/s2", "m/s^2": "m/s2", "kg/m3": "kg/m3", "kg/m^3": "kg/m3",
    "1": "1", "": "1", "-": "1", "m_isa": "m_isa", "m (isa)": "m_isa",
}

# Canonical unit of a column, by its suffix (longest suffix first).
_SUFFIX_UNITS: tuple[tuple[str, str], ...] = (
    ("_kgm3", "kg/m3"), ("_mps2", "m/s2"), ("_mps", "m/s"), ("_rpm", "rpm"), ("_deg", "deg"),
    ("_pct", "%"), ("_nm", "N·m"), ("_ns", "ns"), ("_pa", "Pa"), ("_m", "m"), ("_a", "A"), ("_v", "V"),
    ("_c", "degC"), ("_k", "K"), ("_n", "N"), ("_w", "W"), ("_s", "s"),
)


def normalize_unit(text: str) -> str:
    """Return the canonical spelling of a unit string, or raise :class:`UnitError`.

    Handles the mojibake of µ that a Latin-1 file read as UTF-8 (or the reverse) produces
    (``Âµs``, ``\\ufffds``), NFKC forms (``μ`` vs ``µ``) and case (``RPM``).
    """
    raw = text
    t = str(text).replace("Âµ", "µ").replace("Î¼", "µ").replace("\ufffd", "µ")
    t = unicodedata.normalize("NFKC", t).replace("μ", "µ").strip()   # NFKC turns µ into Greek mu
    if t in UNITS:
        return t
    key = t.lower()
    if key in _ALIASES:
        return _ALIASES[key]
    if key.startswith("µ") and key[1:] in ("s", "sec"):
        return "us"
    raise UnitError(f"unit {raw!r} is not a known unit (known: {', '.join(UNITS)})")


def canonical_unit(column: str) -> str:
    """The unit a canonical column is stored in, from its suffix; dimensionless columns give ``'1'``."""
    for suffix, unit in _SUFFIX_UNITS:
        if column.endswith(suffix):
            return unit
    return "1"


def conversion(unit: str, column: str) -> tuple[float, float]:
    """Return ``(scale, offset)`` so that ``scale * value + offset`` is ``value`` in ``column``'s unit."""
    src = UNITS[normalize_unit(unit)]
    dst = UNITS[canonical_unit(column)]
    if src.name == "m_isa":
        if dst.name != "Pa":
            raise UnitError(f"unit 'm_isa' (ISA pressure altitude) converts to a pressure column only, not {column!r}")
        return float("nan"), float("nan")
    if src.dimension != dst.dimension:
        raise UnitError(f"unit {unit!r} ({src.dimension}) cannot be converted to {dst.name!r} "
                        f"({dst.dimension}) for column {column!r}")
    # base = src.scale * v + src.offset ; canonical = (base - dst.offset) / dst.scale
    return src.scale / dst.scale, (src.offset - dst.offset) / dst.scale


def convert(values, unit: str, column: str) -> np.ndarray:
    """Convert ``values`` given in ``unit`` into ``column``'s canonical unit (float64 array)."""
    scale, offset = conversion(unit, column)
    out = np.asarray(values, dtype=np.float64)
    if normalize_unit(unit) == "m_isa":
        from pipeline.physics.atmosphere import LAPSE_K_PER_M, P0_PA, PRESSURE_EXPONENT, T0_K  # lazy: physics.atmosphere pulls numba at import; only this path needs it
        with np.errstate(invalid="ignore"):
            return P0_PA * (1.0 - LAPSE_K_PER_M * out / T0_K) ** PRESSURE_EXPONENT
    if scale == 1.0 and offset == 0.0:
        return out
    return out * scale + offset


_HEADER_RE = re.compile(r"^\s*(?P<name>.*?)\s*[\(\[](?P<unit>[^\)\]]*)[\)\]]\s*$")


def split_header(header: str) -> tuple[str, str | None]:
    """Split ``'Thrust (kgf)'`` into ``('Thrust', 'kgf')``; a header without a unit gives ``(name, None)``."""
    m = _HEADER_RE.match(header)
    if not m:
        return header.strip(), None
    return m.group("name").strip(), m.group("unit").strip()
