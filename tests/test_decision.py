"""Candidates and the decision module (SPEC §6) on hand-made trajectories."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
from jaxpto.candidates import nearest_lane, resolve
from jaxpto.decision import decide, normalise, sub_costs
from jaxpto.model import predict_svs

CFG = jaxpto.PlannerConfig(horizon=10, n_c=4)


def test_candidate_sets():
    np.testing.assert_array_equal(resolve("pto1", CFG), [[-6, 15]])
    np.testing.assert_array_equal(resolve("PTO3", CFG), [[-10, 15], [-6, 15], [-2, 15]])
    np.testing.assert_array_equal(resolve("pto6", CFG),
                                  [[-10, 15], [-6, 15], [-6, 12], [-6, 9], [-6, 6], [-2, 15]])
    np.testing.assert_array_equal(resolve([(-2, 10.0)], CFG), [[-2, 10]])
    assert nearest_lane(-7.9, CFG) == -6 and nearest_lane(-8.1, CFG) == -10


@pytest.mark.parametrize("bad, match", [("pto4", "unknown candidates"), ([], "shape"),
                                        ([(-6, np.nan)], "NaN"), ([(-20, 15)], "road"),
                                        ([(-6, 30)], "speed"), ([(1, 2, 3)], "shape")])
def test_bad_candidates_are_rejected(bad, match):
    with pytest.raises(ValueError, match=match):
        resolve(bad, CFG)


def straight(py, v, N=10, a=None):
    t = np.arange(N + 1) * 0.1
    xs = np.stack([v * t, np.full(N + 1, py), 0 * t, np.full(N + 1, v), 0 * t], -1)
    us = np.zeros((N, 2)) if a is None else np.stack([a, np.zeros(N)], -1)
    return xs, us


def test_sub_costs_by_hand():
    xs, us = straight(-6.0, 14.0, a=np.r_[np.zeros(5), np.ones(5)])
    c_g, c_l, c_c, c_m = np.asarray(sub_costs(jnp.asarray(xs), jnp.asarray(us), -2.0, -10.0, CFG))
    d = np.r_[np.ones(4), np.exp(-np.arange(7) / 40.0)]            # d_0..d_10 with n_c = 4
    assert c_g == pytest.approx(np.sum(d[1:]) * 1.0)                # (14 - 15)^2 each step
    assert c_l == pytest.approx(np.sum(d[1:]) * 16.0)
    assert c_c == pytest.approx(d[4] * (1.0 / 0.1) ** 2)            # one jump of a, i = 4
    assert c_m == pytest.approx(64.0)


def test_normalise_over_admissible_only():
    costs = jnp.array([[1.0, 5.0], [3.0, 5.0], [100.0, 0.0]])
    F = np.asarray(normalise(costs, jnp.array([True, True, False])))
    np.testing.assert_allclose(F[:2], [[0.0, 0.0], [1.0, 0.0]])


def test_decide_prefers_speed_and_consistency_and_filters_unsafe():
    xs = np.stack([straight(y, v)[0] for y, v in [(-10, 15.0), (-6, 15.0), (-2, 12.0)]])
    us = np.zeros((3, 10, 2))
    svs = jnp.zeros((0, 4))
    pred = predict_svs(svs, 10, 0.1)
    d = decide(jnp.asarray(xs), jnp.asarray(us), jnp.array([-10.0, -6.0, -2.0]), -6.0, pred,
               jnp.zeros(0, bool), CFG)
    assert int(d.choice) == 1 and bool(jnp.all(d.admissible)) and not bool(d.no_safe_candidate)
    # an SV right where candidate 1 will be at step 1 makes it inadmissible
    sv = jnp.array([[1.5, -6.0, 0.0, 0.0]])
    d = decide(jnp.asarray(xs), jnp.asarray(us), jnp.array([-10.0, -6.0, -2.0]), -6.0,
               predict_svs(sv, 10, 0.1), jnp.ones(1, bool), CFG)
    assert not bool(d.admissible[1]) and int(d.choice) != 1 and np.isinf(d.score[1])


def test_no_admissible_candidate_takes_the_largest_minimum_barrier():
    xs = np.stack([straight(y, 15.0)[0] for y in (-6.5, -6.0, -5.0)])
    sv = jnp.array([[1.5, -6.0, 15.0, 0.0]])                         # on top of all three
    d = decide(jnp.asarray(xs), jnp.zeros((3, 10, 2)), jnp.array([-6.0, -6.0, -6.0]), -6.0,
               predict_svs(sv, 10, 0.1), jnp.ones(1, bool), CFG)
    assert bool(d.no_safe_candidate) and not bool(jnp.any(d.admissible))
    assert int(d.choice) == 2                                        # farthest from the SV
