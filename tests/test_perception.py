"""Perception (SPEC §3): the n_perceived nearest real SVs, nearest first, padded with masked
zero rows; checked against a numpy sort of the centre distances."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jaxpto
from jaxpto.perception import perceive_lanes
from property_examples import examples

X = np.array([12.0, -6.0, 0.05, 14.0, 0.0])


def expected_perception(x, svs, valid, m):
    """(rows (m, 4), mask (m,), index (m,)) by numpy: valid rows by centre distance, nearest
    first, then masked zero rows with index -1."""
    real = np.flatnonzero(valid)
    order = real[np.argsort(np.hypot(svs[real, 0] - x[0], svs[real, 1] - x[1]), kind="stable")][:m]
    index = np.concatenate([order, -np.ones(m - len(order), int)])
    rows = np.zeros((m, 4))
    rows[index >= 0] = svs[order]
    return rows, index >= 0, index


@settings(max_examples=examples(40), deadline=None)
@given(st.integers(0, 8), st.integers(0, 2 ** 31 - 1))
def test_perceive_takes_the_nearest_valid_svs(n, seed):
    rng = np.random.default_rng(seed)
    svs = np.column_stack([rng.uniform(-60, 60, n) + X[0], rng.choice([-10.0, -6.0, -2.0], n),
                           rng.uniform(5, 15, n), np.zeros(n)])
    valid = rng.random(n) < 0.7
    rows, mask, index = jaxpto.perceive(jnp.asarray(X), jnp.asarray(svs.reshape(n, 4)), 3, jnp.asarray(valid))
    want_rows, want_mask, want_index = expected_perception(X, svs.reshape(n, 4), valid, 3)
    np.testing.assert_array_equal(index, want_index)
    np.testing.assert_array_equal(mask, want_mask)
    np.testing.assert_array_equal(rows, want_rows)


def test_valid_must_match_the_svs():
    """`valid=` marks real rows of a padded array (solve_ocp's padding test: tests/test_ocp.py);
    a mask of the wrong shape is rejected before anything is compiled."""
    planner = jaxpto.Planner(jaxpto.PlannerConfig.reproduction(), "pto1")
    padded = np.array([[30.0, -6.0, 9.0, 0.0], [20.0, -2.0, 10.0, 0.0], [13.0, -6.0, 14.0, 0.0], [0.0] * 4])
    with pytest.raises(ValueError, match=r"valid must have shape \(4,\)"):
        planner.step(planner.init(X), X, padded, valid=np.array([True, True, False]))
    with pytest.raises(ValueError, match=r"valid must have shape \(4,\)"):
        jaxpto.solve_ocp(X, padded, -6.0, valid=np.array([True]))


@pytest.mark.parametrize("lanes, oy, in_lanes", [
    # 3 m lanes: a car 0.1 m right of the middle lane's centre; its footprint (-4.1 to -2.1)
    # stays inside that lane (-4.5 to -1.5)
    ((-6.0, -3.0, 0.0), -3.1, [False, True, False]),
    # 5 m lanes: a car 3.2 m right of the middle lane's centre straddles the lane line 2.5 m
    # out (its footprint spans 2.2-4.2 m out): in both lanes
    ((-10.0, -5.0, 0.0), -8.2, [True, True, False]),
    # uneven lanes (3.5 and 4.5 m apart): the line between the lower two lies at -8.25, so a
    # footprint reaches it from a centre below -7.25
    ((-10.0, -6.5, -2.0), -7.2, [False, True, False]),
    ((-10.0, -6.5, -2.0), -7.3, [True, True, False]),
    ((-6.0,), -3.5, [True]),                       # a single lane: 4 m wide
])
def test_lane_perception_follows_the_configured_lanes(lanes, oy, in_lanes):
    """An SV counts in a lane when its 2 m wide footprint overlaps the lane, whose lines lie
    halfway between the configured centres (hand-computed cases for lanes other than the
    paper's 4 m): the SV ahead of the EV is that lane's leader, and no other lane's."""
    x = np.array([0.0, lanes[0], 0.0, 10.0, 0.0])
    _, mask, index, _ = perceive_lanes(jnp.asarray(x), jnp.asarray([[20.0, oy, 10.0, 0.0]]), lanes)
    leader = np.asarray(mask)[0::2] & (np.asarray(index)[0::2] == 0)
    np.testing.assert_array_equal(leader, in_lanes)
