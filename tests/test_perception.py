"""Perception (SPEC §3): the n_perceived nearest real SVs, nearest first, padded with masked
zero rows; checked against a numpy sort of the centre distances."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jaxpto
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
