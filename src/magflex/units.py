"""Units at the boundary: every user-facing quantity may be a number (SI) or a
string/pint quantity with units.  Inside magflex everything is SI floats.

>>> to_si("100 mT", "magnetic_flux_density")
0.1
>>> round(to_si("180 um", "length"), 12)
0.00018
"""
from __future__ import annotations

import math
import tokenize
from functools import lru_cache

import numpy as np
import pint

from .errors import MagflexInputError

MU0 = 4e-7 * math.pi  # vacuum permeability, H/m (the paper's value; SI 2019 differs by 1e-10)

ureg = pint.UnitRegistry()
Q_ = ureg.Quantity

#: What pint's string parser raises on text that is not a quantity: its own errors, the
#: tokenizer's, its parser's internal assertions ("1 +", "()"), arithmetic ("1 / 0") and
#: conversion errors (an integer too large for a float).  Anything else is a bug and propagates.
QUANTITY_PARSE_ERRORS = (pint.PintError, tokenize.TokenError, SyntaxError, AssertionError,
                         ValueError, TypeError, AttributeError, KeyError, IndexError,
                         ArithmeticError)

#: dimension name -> (pint dimensionality string, SI unit used internally)
DIMENSIONS = {
    "length": ("[length]", "m"),
    "magnetic_flux_density": ("[mass] / [current] / [time] ** 2", "T"),
    "magnetic_field_strength": ("[current] / [length]", "A/m"),
    "magnetization": ("[current] / [length]", "A/m"),
    "pressure": ("[mass] / [length] / [time] ** 2", "Pa"),
    "density": ("[mass] / [length] ** 3", "kg/m^3"),
    "field_gradient": ("[mass] / [current] / [time] ** 2 / [length]", "T/m"),
    "force": ("[length] * [mass] / [time] ** 2", "N"),
    "time": ("[time]", "s"),
    "current": ("[current]", "A"),
    "mass": ("[mass]", "kg"),
    "frequency": ("1 / [time]", "Hz"),
    "viscosity": ("[mass] / [length] / [time]", "Pa*s"),   # dynamic; also drag per length
    "velocity": ("[length] / [time]", "m/s"),
    "bending_stiffness": ("[mass] * [length] ** 3 / [time] ** 2", "N*m^2"),   # E I
    "dimensionless": ("", ""),
}


@lru_cache(maxsize=None)
def _dim(name: str):
    if name not in DIMENSIONS:
        raise KeyError(name)
    s = DIMENSIONS[name][0]
    return ureg.Quantity(1).dimensionality if s == "" else ureg.get_dimensionality(s)


def to_si(value, dimension: str, name: str = "value"):
    """Convert ``value`` to a float (or float array) in SI units of ``dimension``.

    ``value`` may be a number (taken as SI already), a sequence/array of numbers,
    a string such as ``"100 mT"`` or a pint Quantity.  A wrong dimension raises
    :class:`MagflexInputError` naming ``name``.
    """
    si_unit = DIMENSIONS[dimension][1]
    if isinstance(value, str):
        try:
            q = Q_(value.strip())
        except QUANTITY_PARSE_ERRORS as exc:
            raise MagflexInputError(
                f"Input {name} must be a quantity in {si_unit or 'dimensionless'} units "
                f"(e.g. '1 {si_unit}'); instead received {value!r} ({exc})") from None
    elif isinstance(value, pint.Quantity):
        q = value
    else:
        arr = np.asarray(value, dtype=float) if not isinstance(value, (int, float)) else float(value)
        _check_finite(arr, name)
        return arr
    if not isinstance(q, pint.Quantity):  # a bare number inside a string: SI
        q = Q_(float(q))
    if q.unitless and dimension != "dimensionless":
        mag = float(q.magnitude) if np.ndim(q.magnitude) == 0 else np.asarray(q.magnitude, float)
        _check_finite(mag, name)
        return mag          # a bare number inside a string ("5"): taken as SI, like a number
    if q.dimensionality != _dim(dimension):
        raise MagflexInputError(
            f"Input {name} must have dimension of {dimension.replace('_', ' ')} "
            f"(e.g. '{si_unit}'); instead received {value!r} with units '{q.units}'")
    mag = q.to(si_unit).magnitude if si_unit else q.to("").magnitude
    mag = np.asarray(mag, dtype=float) if np.ndim(mag) else float(mag)
    _check_finite(mag, name)
    return mag


def vector_to_si(value, dimension: str, name: str = "value", size: int = 3) -> np.ndarray:
    """A vector of ``size`` entries, each a number (SI) or a string with units
    (``["1 mm", 0, "2 mm"]``), in SI."""
    if isinstance(value, str) or np.ndim(value) != 1 or len(value) != size:
        raise MagflexInputError(f"Input {name} must be {size} values of {dimension.replace('_', ' ')} "
                                f"(numbers in SI or strings with units); instead received {value!r}")
    return np.array([float(to_si(v, dimension, f"{name}[{i}]")) for i, v in enumerate(value)])


def set_si_field(obj, attr, dimension):
    """Convert the field ``attr`` of a (frozen) dataclass, given as a number (SI) or a
    string with units (``"1.71 MA/m"``), to an SI float in place; non-scalars are refused."""
    v = getattr(obj, attr)
    if isinstance(v, bool) or np.ndim(v) != 0:
        raise MagflexInputError(f"Input {attr} must be a scalar {dimension.replace('_', ' ')} (a number "
                                f"in SI or a string with units); instead received {v!r}")
    object.__setattr__(obj, attr, float(to_si(v, dimension, attr)))


def _check_finite(x, name):
    if not np.all(np.isfinite(x)):
        raise MagflexInputError(f"Input {name} must be finite; instead received {x!r}")


def B_to_H(B):
    """Applied flux density in a non-magnetic medium (T) to field strength (A/m)."""
    return np.asarray(B) / MU0


def parse_sweep(text: str, dimension: str = "magnetic_flux_density", name: str = "field sweep"):
    """``"start:stop unit:count"`` (e.g. ``"0:250 mT:26"``) or a single value -> SI array."""
    parts = [p.strip() for p in str(text).split(":")]
    if len(parts) == 1:
        return np.array([to_si(parts[0], dimension, name)])
    if len(parts) != 3:
        raise MagflexInputError(f"Input {name} must look like 'start:stop unit:count' (e.g. '0:250 mT:26'); "
                                f"instead received {text!r}")
    start, stop_unit, count = parts
    toks = stop_unit.split(None, 1)
    unit = toks[1] if len(toks) == 2 else ""
    try:
        n = int(count)
    except ValueError:
        n = -1
    if n < 2:
        raise MagflexInputError(f"Input {name} must end with a point count >= 2; instead received {count!r}")
    lo = to_si(f"{start} {unit}".strip(), dimension, name)
    hi = to_si(stop_unit, dimension, name)
    if hi < lo:
        raise MagflexInputError(f"Input {name} must increase (start <= stop); instead received {text!r}")
    return np.linspace(lo, hi, n)
