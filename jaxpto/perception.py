"""Perception: what the planner sees of the SVs.

`perceive`: the `n_perceived` SVs nearest to the EV (SPEC §3), for the paper's formulation.
`perceive_lanes`: each lane's leader and follower, for the safe formulation.
"""

from __future__ import annotations

import jax.numpy as jnp

from .geometry import WIDTH
from .road import lane_edges, lane_index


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


def perceive_lanes(x, svs, lanes, valid=None):
    """Each lane's leader and follower: per lane centre of `lanes` (sorted right to left), the
    nearest real SV ahead of the EV (ox > px) and the nearest behind it (ox <= px) among the
    SVs whose footprint (WIDTH across) overlaps the lane between its edges (`road.lane_edges`:
    halfway to the next centre; |oy - y_lane| < 3 m on the paper's 4 m lanes); one that
    straddles two lanes counts in both.

    x: (5,) EV state; svs: (n, 4); valid: optional (n,) bool. Returns (perceived (2L, 4),
    mask (2L,) bool, index (2L,) int (-1: none), side (2L,) float) with the slots lane by lane,
    leader then follower; side is +1 for a leader, -1 for a follower in another lane than the
    EV's, 0 for the follower in the EV's lane (`jaxpto.separation` reads it).
    """
    n = svs.shape[0]
    lanes = jnp.sort(jnp.asarray(lanes, svs.dtype))
    valid = jnp.ones((n,), bool) if valid is None else valid
    right, left = lane_edges(lanes)
    oy = svs[None, :, 1]
    in_lane = (oy + 0.5 * WIDTH > right[:, None]) & (oy - 0.5 * WIDTH < left[:, None]) & valid[None, :]   # (L, n)
    offset = svs[None, :, 0] - x[0]
    ahead = jnp.where(in_lane & (offset > 0), offset, jnp.inf)
    behind = jnp.where(in_lane & (offset <= 0), -offset, jnp.inf)
    distance = jnp.stack([ahead, behind], axis=1).reshape(2 * lanes.size, n) if n else jnp.full((2 * lanes.size, 0), jnp.inf)
    index = jnp.argmin(jnp.concatenate([distance, jnp.full((2 * lanes.size, 1), jnp.inf)], axis=1), axis=1)
    mask = jnp.isfinite(jnp.min(distance, axis=1, initial=jnp.inf))
    padded = jnp.concatenate([svs, jnp.zeros((1, 4), svs.dtype)])
    perceived = jnp.where(mask[:, None], padded[index], 0.0)
    own_lane = lane_index(x[1], lanes)
    follower_side = jnp.where(jnp.arange(lanes.size) == own_lane, 0.0, -1.0)
    side = jnp.stack([jnp.ones(lanes.size), follower_side], axis=1).ravel()
    return perceived, mask, jnp.where(mask, index, -1), jnp.where(mask, side, 0.0)
