"""Input checks at the public boundary: clear `ValueError`s before anything is traced."""

from __future__ import annotations

import math

import numpy as np


def as_array(value, shape: tuple, name: str) -> np.ndarray:
    """`value` as a finite float64 array of `shape` (None in `shape` matches any size)."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a numeric array of shape {_fmt(shape)}: {err}") from None
    if array.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, array.shape)):
        raise ValueError(f"{name} must have shape {_fmt(shape)}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0]
        raise ValueError(f"{name} contains NaN or inf (first at index {tuple(int(i) for i in bad)})")
    return array


def as_mask(value, n: int, name: str) -> np.ndarray:
    """value as an (n,) bool array, all true for None (every row real: calls with and without
    a mask then share one compiled program); ValueError naming it if its shape is not (n,)."""
    mask = np.ones(n, bool) if value is None else np.asarray(value, bool)
    if mask.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {mask.shape}")
    return mask


def as_scalar(value, name: str) -> float:
    return float(as_array(value, (), name))


def is_number(value) -> bool:
    """A finite Python int or float, not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_positive(name: str, value: float) -> None:
    """ValueError naming `name` unless value is a finite number > 0 (bool excluded)."""
    if not (is_number(value) and value > 0):
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")


def check_nonnegative(name: str, value: float) -> None:
    """ValueError naming `name` unless value is a finite number >= 0 (bool excluded)."""
    if not (is_number(value) and value >= 0):
        raise ValueError(f"{name} must be a finite non-negative number, got {value!r}")


def as_floats(name: str, values) -> tuple[float, ...]:
    """A sequence of numbers as a tuple of floats; ValueError naming `name` otherwise."""
    if isinstance(values, (str, bytes)):
        raise ValueError(f"{name} must be a sequence of numbers, got {values!r}")
    try:
        return tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of numbers, got {values!r}") from None


def _fmt(shape: tuple) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
