"""Input checks shared by all modules.  Messages follow one pattern:
``Input <name> must be <expected>; instead received <value>``."""
from __future__ import annotations

import numpy as np

from .errors import MagflexInputError


def fail(name: str, expected: str, received) -> None:
    raise MagflexInputError(f"Input {name} must be {expected}; instead received {received!r}")


def array(value, name: str, shape: tuple, dtype=float) -> np.ndarray:
    """Convert to an array of ``shape`` (``-1`` = any length) with finite entries."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        fail(name, f"an array of numbers with shape {_fmt(shape)}", value)
    if arr.ndim != len(shape) or any(s != -1 and s != a for s, a in zip(shape, arr.shape)):
        fail(name, f"an array with shape {_fmt(shape)}", f"shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        fail(name, "finite (no NaN or inf)", value)
    return arr


def unit_vector(value, name: str) -> np.ndarray:
    v = array(value, name, (3,))
    big = float(np.max(np.abs(v)))
    if big == 0.0:
        fail(name, "a non-zero 3-vector (a direction)", value)
    v = v / big                     # (scaled first: the norm's square must not overflow)
    return v / np.linalg.norm(v)


def positive(value: float, name: str) -> float:
    if not np.isfinite(value) or value <= 0:
        fail(name, "a positive finite number", value)
    return float(value)


def _fmt(shape):
    return "(" + ", ".join("N" if s == -1 else str(s) for s in shape) + ")"
