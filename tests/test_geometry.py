"""Footprint overlap (sim/geometry.py) against hand-computed cases and an independent
polygon-clipping computation of the intersection area."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from jaxpto.geometry import footprint_corners, footprints_overlap, sv_overlap_matrix, sv_overlaps
from property_examples import examples

overlap_one = jax.jit(lambda ego, sv: footprints_overlap(ego, sv[None])[0])


def ev(px=0.0, py=0.0, theta=0.0):
    return jnp.array([px, py, theta, 10.0, 0.0])


def sv(ox, oy):
    return jnp.array([ox, oy, 8.0, 0.0])


# --------------------------------------------------------------------------- hand cases
@pytest.mark.parametrize("dx, dy, expected", [
    (5.5, 0.0, True), (5.7, 0.0, False), (-5.5, 0.0, True), (-5.7, 0.0, False),
    (0.0, 1.9, True), (0.0, 2.1, False), (0.0, -1.9, True),
    (5.5, 1.9, True), (5.5, 2.1, False), (5.7, 1.9, False),
    (0.0, 0.0, True), (0.0, 4.0, False),            # same spot; the next lane
])
def test_axis_aligned(dx, dy, expected):
    assert bool(overlap_one(ev(), sv(dx, dy))) is expected


def test_touching_is_not_overlap():
    # edges exactly on each other: 5.6 = 2 * 2.8 and 2.0 = 2 * 1.0 are exact in binary
    assert not bool(overlap_one(ev(), sv(5.6, 0.0)))
    assert not bool(overlap_one(ev(), sv(0.0, 2.0)))
    assert not bool(overlap_one(ev(), sv(-5.6, -2.0)))   # corner to corner


def test_rotated_front_corner_reaches_further():
    # theta = 0.2: the front-right corner lies at x = 2.8 cos 0.2 + 1.0 sin 0.2 = 2.9429 m
    # (y = 2.8 sin 0.2 - cos 0.2 = -0.424 m), the furthest point of the EV along x.
    corner_x = 2.8 * math.cos(0.2) + 1.0 * math.sin(0.2)
    assert corner_x == pytest.approx(2.9429, abs=1e-4)
    # an SV ahead spans x in [dx - 2.8, dx + 2.8], y in [-1, 1]
    assert bool(overlap_one(ev(theta=0.2), sv(5.7, 0.0)))       # 2.9 < 2.9429: the corner is in
    assert not bool(overlap_one(ev(theta=0.0), sv(5.7, 0.0)))   # unrotated: a 0.1 m gap
    assert not bool(overlap_one(ev(theta=0.2), sv(5.8, 0.0)))   # 3.0 > 2.9429
    # mirror: heading -0.2 with the SV mirrored across the EV's axis
    assert bool(overlap_one(ev(theta=-0.2), sv(5.7, 0.0)))


def test_rotated_bounding_boxes_overlap_but_cars_do_not():
    # theta = 0.2: the EV's axis-aligned box is [-2.943, 2.943] x [-1.536, 1.536]. An SV at
    # (5.0, -2.5) spans [2.2, 7.8] x [-3.5, -1.5]: the boxes overlap in [2.2, 2.943] x
    # [-1.536, -1.5], but there the EV's right edge is at y = -1.536 + (x + 2.546) * 0.2027
    # >= -0.57 > -1.5: the cars are apart (separated along the EV's lateral axis).
    assert not bool(overlap_one(ev(theta=0.2), sv(5.0, -2.5)))
    # moved 1 m up (y in [-2.5, -0.5]): the EV's right edge passes x = 2.5 at y = -0.514,
    # inside the SV's box: overlap.
    assert bool(overlap_one(ev(theta=0.2), sv(5.0, -1.5)))


def test_corners_hand_values():
    corners = np.asarray(footprint_corners(1.0, -6.0, 0.0))
    np.testing.assert_allclose(corners, [[3.8, -5.0], [-1.8, -5.0], [-1.8, -7.0], [3.8, -7.0]])
    c, s = math.cos(0.2), math.sin(0.2)
    corners = np.asarray(footprint_corners(0.0, 0.0, 0.2))
    np.testing.assert_allclose(corners[3], [2.8 * c + s, 2.8 * s - c])    # front-right
    headings = np.linspace(-0.2, 0.2, 7)
    batch = footprint_corners(jnp.zeros(7), jnp.zeros(7), jnp.asarray(headings))
    assert batch.shape == (7, 4, 2)
    for k, theta in enumerate(headings):       # batched corners are the unbatched ones
        np.testing.assert_allclose(batch[k], footprint_corners(0.0, 0.0, float(theta)), atol=1e-15)


def test_many_svs_and_none():
    svs = jnp.stack([sv(5.5, 0.0), sv(5.7, 0.0), sv(0.0, 4.0), sv(-3.0, 1.0)])
    np.testing.assert_array_equal(np.asarray(footprints_overlap(ev(), svs)),
                                  [True, False, False, True])
    assert footprints_overlap(ev(), jnp.zeros((0, 4))).shape == (0,)
    # vmap over EV states (the metrics do this over time)
    egos = jnp.stack([ev(0.0), ev(20.0)])
    np.testing.assert_array_equal(jax.vmap(footprints_overlap, in_axes=(0, None))(egos, svs),
                                  [[True, False, False, True], [False] * 4])    # 20 m on: clear of all


def test_sv_overlaps():
    assert not bool(sv_overlaps(jnp.zeros((0, 4))))
    assert not bool(sv_overlaps(jnp.stack([sv(0.0, 0.0)])))
    assert not bool(sv_overlaps(jnp.stack([sv(0.0, 0.0), sv(5.7, 0.0), sv(0.0, 4.0)])))
    assert bool(sv_overlaps(jnp.stack([sv(0.0, 0.0), sv(20.0, 0.0), sv(24.5, 1.0)])))
    m = np.asarray(sv_overlap_matrix(jnp.stack([sv(0.0, 0.0), sv(20.0, 0.0), sv(24.5, 1.0)])))
    np.testing.assert_array_equal(m, [[0, 0, 0], [0, 0, 1], [0, 1, 0]])


# --------------------------------------------------------------------------- properties
def _clip(polygon, inside, intersect):
    """One Sutherland-Hodgman pass: keep the part of `polygon` where inside(p) holds."""
    out = []
    for i, p in enumerate(polygon):
        q = polygon[(i + 1) % len(polygon)]
        if inside(p):
            out.append(p)
            if not inside(q):
                out.append(intersect(p, q))
        elif inside(q):
            out.append(intersect(p, q))
    return out


def intersection_area(corners, x0, x1, y0, y1):
    """Area of a convex polygon (list of (x, y)) clipped to the box [x0, x1] x [y0, y1]."""
    polygon = [tuple(p) for p in corners]
    for axis, bound, keep_below in ((0, x1, True), (0, x0, False), (1, y1, True), (1, y0, False)):
        def inside(p, axis=axis, bound=bound, keep_below=keep_below):
            return p[axis] <= bound if keep_below else p[axis] >= bound

        def intersect(p, q, axis=axis, bound=bound):
            t = (bound - p[axis]) / (q[axis] - p[axis])
            return (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]))

        polygon = _clip(polygon, inside, intersect)
        if not polygon:
            return 0.0
    xs, ys = np.array([p[0] for p in polygon]), np.array([p[1] for p in polygon])
    return 0.5 * abs(np.dot(xs, np.roll(ys, -1)) - np.dot(ys, np.roll(xs, -1)))


def test_intersection_area_helper():
    # the reference itself, on boxes whose overlap is a known rectangle
    corners = np.asarray(footprint_corners(0.0, 0.0, 0.0))
    assert intersection_area(corners, 2.2, 7.8, -1.0, 1.0) == pytest.approx(0.6 * 2.0)
    assert intersection_area(corners, 2.2, 7.8, 0.5, 2.5) == pytest.approx(0.6 * 0.5)
    assert intersection_area(corners, 2.9, 8.5, -1.0, 1.0) == 0.0
    assert intersection_area(corners, -2.8, 2.8, -1.0, 1.0) == pytest.approx(11.2)


coord = st.floats(-9.0, 9.0, allow_nan=False)
heading = st.floats(-0.4, 0.4, allow_nan=False)


@settings(max_examples=examples(300), deadline=None)
@given(dx=coord, dy=st.floats(-4.0, 4.0), theta=heading)
@example(dx=5.6, dy=0.0, theta=4.319041038082397e-14)   # a sliver of 2e-14 m^2: skipped as near-touching
def test_matches_polygon_clipping(dx, dy, theta):
    # independent: overlap <=> the EV polygon clipped to the SV box has positive area.
    # Near-touching configurations are skipped: those where the answer changes when the SV box
    # shrinks or grows by 1 nm on every side (the two computations' round-off is far smaller).
    corners = np.asarray(footprint_corners(0.0, 0.0, theta))
    area = lambda grow: intersection_area(corners, dx - 2.8 - grow, dx + 2.8 + grow, dy - 1.0 - grow, dy + 1.0 + grow)
    overlapping, apart = bool(area(-1e-9) > 0.0), bool(area(1e-9) == 0.0)
    assume(overlapping or apart)
    assert bool(overlap_one(ev(theta=theta), sv(dx, dy))) is overlapping


@settings(max_examples=examples(100), deadline=None)
@given(px=coord, py=coord, dx=coord, dy=coord, theta=heading)
def test_symmetries(px, py, dx, dy, theta):
    base = bool(overlap_one(ev(px, py, theta), sv(px + dx, py + dy)))
    # translation invariance
    assert bool(overlap_one(ev(0.0, 0.0, theta), sv(dx, dy))) is base
    # point reflection through the EV's centre maps both rectangles onto rectangles of the
    # same orientation: (d, theta) -> (-d, theta)
    assert bool(overlap_one(ev(px, py, theta), sv(px - dx, py - dy))) is base
    # mirror across the x axis: (dx, dy, theta) -> (dx, -dy, -theta)
    assert bool(overlap_one(ev(px, -py, -theta), sv(px + dx, -py - dy))) is base


@settings(max_examples=examples(100), deadline=None)
@given(dx=coord, dy=coord)
def test_unrotated_is_symmetric_between_vehicles(dx, dy):
    # with theta = 0 both footprints are axis-aligned: swapping the roles changes nothing
    a = bool(overlap_one(ev(0.0, 0.0), sv(dx, dy)))
    b = bool(overlap_one(ev(dx, dy), sv(0.0, 0.0)))
    pair = bool(sv_overlaps(jnp.stack([sv(0.0, 0.0), sv(dx, dy)])))
    assert a is b is pair
