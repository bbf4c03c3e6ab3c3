"""The road (SPEC §1): lane centre lines and which lane a lateral position lies in."""

from __future__ import annotations

import jax.numpy as jnp

LANES = (-10.0, -6.0, -2.0)   # m, centre lines of lanes 0 (right) .. 2 (left)
LANE_WIDTH = 4.0              # m, the paper's road (and highway-env's)


def lane_index(y, lanes=LANES):
    """Index of the lane centre nearest to y (m; any shape) among the lanes sorted from right
    to left (0 = the lowest y); ties go to the lower lane. Traceable."""
    return jnp.argmin(jnp.abs(jnp.asarray(y)[..., None] - jnp.sort(jnp.asarray(lanes))), axis=-1)


def nearest_lane_centre(y, lanes=LANES):
    """The lane centre (m) nearest to y (any shape), ties to the lower lane. Traceable."""
    return jnp.sort(jnp.asarray(lanes))[lane_index(y, lanes)]


def lane_edges(lanes=LANES):
    """The right and left edges (m), each (L,), of the lanes with these centres, sorted from
    right to left: a lane ends halfway to the next centre, and an outer lane as far beyond its
    centre as it reaches inwards (LANE_WIDTH / 2 for a single lane). Traceable."""
    centres = jnp.sort(jnp.asarray(lanes))
    if centres.size == 1:
        return centres - 0.5 * LANE_WIDTH, centres + 0.5 * LANE_WIDTH
    half = 0.5 * jnp.diff(centres)                                        # (L - 1,)
    right = centres - jnp.concatenate([half[:1], half])
    left = centres + jnp.concatenate([half, half[-1:]])
    return right, left
