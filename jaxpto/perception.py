"""Perception: the planner sees the `n_perceived` SVs nearest to the EV (SPEC §3)."""

from __future__ import annotations

import jax.numpy as jnp


def perceive(x, svs, n_perceived: int, valid=None):
    """The `n_perceived` SVs nearest to the EV by centre distance, with a mask.

    x: (5,) EV state; svs: (n, 4) [ox, oy, vx, vy], any n >= 0; valid: optional (n,) bool
    marking which rows are real vehicles (default all).
    Returns (perceived (M, 4), mask (M,) bool, index (M,) int) with M = n_perceived, nearest
    first. Missing vehicles (n < M, or invalid rows) are padded with zero rows whose mask is
    False and index is -1; the safety cost of a masked entry is exactly zero.
    """
    n = svs.shape[0]
    valid = jnp.ones((n,), bool) if valid is None else valid
    pad = max(n_perceived - n, 0)
    svs_padded = jnp.concatenate([svs, jnp.zeros((pad, 4), svs.dtype)])
    valid_padded = jnp.concatenate([valid, jnp.zeros((pad,), bool)])
    dist2 = jnp.sum((svs_padded[:, :2] - x[None, :2]) ** 2, axis=-1)
    dist2 = jnp.where(valid_padded, dist2, jnp.inf)
    index = jnp.argsort(dist2, stable=True)[:n_perceived]
    mask = valid_padded[index]
    perceived = jnp.where(mask[:, None], svs_padded[index], 0.0)
    return perceived, mask, jnp.where(mask, index, -1)
