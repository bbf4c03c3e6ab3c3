"""Vehicle footprints and their overlap (SPEC §2-§3, §8).

Every vehicle is a LENGTH x WIDTH = 5.6 m x 2.0 m rectangle centred on its position: the EV
is rotated by its heading theta, the SVs are axis-aligned (they keep their lane). Overlap
is decided by the separating-axis theorem: two convex rectangles are disjoint exactly when
their projections onto one of the four edge normals (the EV's two axes, the world x and y
axes) are disjoint. Touching (projections sharing one end point) counts as no overlap.

All functions are branch-free JAX and broadcast, so they jit and vmap.
"""

from __future__ import annotations

import jax.numpy as jnp

LENGTH = 5.6   # m, every vehicle (SPEC §2, §3)
WIDTH = 2.0    # m


def half_extents(theta, length: float = LENGTH, width: float = WIDTH, abs=jnp.abs):
    """Half the extents along the road (x) and across it (y) of a length x width rectangle at
    heading theta (rad): (L/2 |cos theta| + W/2 |sin theta|, L/2 |sin theta| + W/2 |cos theta|),
    each of theta's shape (m). abs: the absolute value (a smooth one where it is
    differentiated)."""
    c, s = abs(jnp.cos(theta)), abs(jnp.sin(theta))
    return 0.5 * length * c + 0.5 * width * s, 0.5 * length * s + 0.5 * width * c


def footprint_corners(px, py, theta, length: float = LENGTH, width: float = WIDTH):
    """Corners of a length x width rectangle centred on (px, py), heading theta (rad).

    px, py, theta: arrays of one broadcast shape (...) -> (..., 4, 2) corners [x, y] in m,
    counter-clockwise: front-left, rear-left, rear-right, front-right (as seen driving).
    """
    px, py, theta = jnp.broadcast_arrays(*(jnp.asarray(a, float) for a in (px, py, theta)))
    c, s = jnp.cos(theta)[..., None], jnp.sin(theta)[..., None]
    along = 0.5 * length * jnp.array([1.0, -1.0, -1.0, 1.0])     # (4,) body-frame x
    across = 0.5 * width * jnp.array([1.0, 1.0, -1.0, -1.0])     # (4,) body-frame y
    x = px[..., None] + c * along - s * across
    y = py[..., None] + s * along + c * across
    return jnp.stack([x, y], axis=-1)


def footprints_overlap(ego_state, svs, length: float = LENGTH, width: float = WIDTH,
                       sv_length: float = LENGTH, sv_width: float = WIDTH):
    """Whether the EV's footprint overlaps each SV's footprint (strictly: touching is False).

    ego_state: (5,) [px, py, theta, v, omega] (only px, py, theta are used);
    svs: (n, 4) [ox, oy, vx, vy], any n >= 0 -> (n,) bool.
    length, width: the EV's rectangle (m); sv_length, sv_width: every SV's (m).
    """
    dx = svs[..., 0] - ego_state[0]
    dy = svs[..., 1] - ego_state[1]
    cos, sin = jnp.cos(ego_state[2]), jnp.sin(ego_state[2])
    c, s = jnp.abs(cos), jnp.abs(sin)
    hl, hw = 0.5 * length, 0.5 * width            # EV half extents
    sl, sw = 0.5 * sv_length, 0.5 * sv_width      # SV half extents
    # |centre offset projected on the axis| < sum of the two half projections, per axis
    ex, ey = half_extents(ego_state[2], length, width)
    on_x = jnp.abs(dx) < ex + sl
    on_y = jnp.abs(dy) < ey + sw
    on_heading = jnp.abs(dx * cos + dy * sin) < hl + (sl * c + sw * s)
    on_normal = jnp.abs(-dx * sin + dy * cos) < hw + (sl * s + sw * c)
    return on_x & on_y & on_heading & on_normal


def sv_overlap_matrix(svs, length: float = LENGTH, width: float = WIDTH):
    """Pairwise strict overlap of axis-aligned SV footprints: svs (n, 4) -> (n, n) bool,
    False on the diagonal (a vehicle does not overlap itself)."""
    dx = jnp.abs(svs[:, None, 0] - svs[None, :, 0])
    dy = jnp.abs(svs[:, None, 1] - svs[None, :, 1])
    n = svs.shape[0]
    return (dx < length) & (dy < width) & ~jnp.eye(n, dtype=bool)


def sv_overlaps(svs, length: float = LENGTH, width: float = WIDTH):
    """Whether any two SVs' footprints overlap: svs (n, 4) -> () bool (False for n < 2)."""
    return jnp.any(sv_overlap_matrix(svs, length, width))
