"""Input checks at the public boundary: clear `ValueError`s before anything is traced."""

from __future__ import annotations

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


def as_scalar(value, name: str) -> float:
    return float(as_array(value, (), name))


def _fmt(shape: tuple) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
