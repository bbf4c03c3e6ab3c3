"""The road (SPEC §1): lane centre lines and which lane a lateral position lies in."""

from __future__ import annotations

import jax.numpy as jnp

LANES = (-10.0, -6.0, -2.0)   # m, centre lines of lanes 0 (right) .. 2 (left)
LANE_WIDTH = 4.0              # m


def lane_index(y, lanes=LANES):
    """Index of the lane centre nearest to y (m; any shape) among the lanes sorted from right
    to left (0 = the lowest y); ties go to the lower lane. Traceable."""
    return jnp.argmin(jnp.abs(jnp.asarray(y)[..., None] - jnp.sort(jnp.asarray(lanes))), axis=-1)


def nearest_lane_centre(y, lanes=LANES):
    """The lane centre (m) nearest to y (any shape), ties to the lower lane. Traceable."""
    return jnp.sort(jnp.asarray(lanes))[lane_index(y, lanes)]
