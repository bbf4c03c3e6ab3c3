"""Candidates and the decision module (SPEC §6) on hand-made trajectories."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
from jaxpto.candidates import resolve
from jaxpto.road import lane_index, nearest_lane_centre
from jaxpto.decision import decide, normalise, sub_costs
from jaxpto.model import predict_svs

CFG = jaxpto.PlannerConfig.reproduction(horizon=10, n_c=4)


def test_candidate_sets():
    np.testing.assert_array_equal(resolve("pto1", CFG), [[-6, 15]])
    np.testing.assert_array_equal(resolve("PTO3", CFG), [[-10, 15], [-6, 15], [-2, 15]])
    np.testing.assert_array_equal(resolve("pto6", CFG),
                                  [[-10, 15], [-6, 15], [-6, 12], [-6, 9], [-6, 6], [-2, 15]])
    np.testing.assert_array_equal(resolve([(-2, 10.0)], CFG), [[-2, 10]])
    assert float(nearest_lane_centre(-7.9, CFG.lanes)) == -6 and float(nearest_lane_centre(-8.1, CFG.lanes)) == -10
    assert float(nearest_lane_centre(-8.0, CFG.lanes)) == -10          # a tie goes to the lower lane
    np.testing.assert_array_equal(lane_index(np.array([-12.0, -6.1, -3.9, 5.0]), (-2.0, -10.0, -6.0)),
                                  [0, 1, 2, 2])                        # lanes sorted right to left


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


def test_decide_weighs_speed_against_consistency_with_the_evaluation_weights():
    """Candidate 0 keeps v_g in another lane (C_m = (-10 - (-6))^2 = 16), candidate 1 stays
    in the previous lane 1 m/s slow (C_g = sum d_i > 0); every other sub-cost is 0. Normalised,
    each is worst (1) on one term, so the scores are exactly w_m = 100 and w_g = 2500: the
    default weights prefer the lane change, and a w_g below w_m reverses the choice."""
    xs = np.stack([straight(-10.0, 15.0)[0], straight(-6.0, 14.0)[0]])
    args = (jnp.asarray(xs), jnp.zeros((2, 10, 2)), jnp.array([-10.0, -6.0]), -6.0,
            predict_svs(jnp.zeros((0, 4)), 10, 0.1), jnp.zeros(0, bool))
    d = decide(*args, CFG)
    assert bool(jnp.all(d.admissible)) and not bool(d.no_safe_candidate)
    np.testing.assert_allclose(d.score, [100.0, 2500.0])
    assert int(d.choice) == 0
    d = decide(*args, CFG.replace(eval_weights=(50.0, 150.0, 100.0, 100.0)))
    np.testing.assert_allclose(d.score, [100.0, 50.0])
    assert int(d.choice) == 1


@pytest.mark.parametrize("sv, admissible", [
    # static SV 4 m ahead: h(x_0, o_0) = 16/9 - 1 = 0.78 >= 0, but h(x_1, o_1) = 2.5^2/9 - 1 = -0.31
    ([4.0, -6.0, 0.0, 0.0], False),
    # fast SV inside the ellipse now, h(x_0, o_0) = -0.75, but 6 m ahead after one step:
    # h(x_1, o_1) = 6^2/9 - 1 = 3
    ([1.5, -6.0, 60.0, 0.0], True),
])
def test_the_safety_filter_checks_the_next_position_against_the_sv_one_step_on(sv, admissible):
    """SPEC §6: admissible iff h(x_1, o_1) >= 0, x_1 the candidate's next position and o_1 the
    SV propagated one step (candidate 1 drives at 15 m/s from px = 0 in the SV's lane; the
    others are a lane away, h >= 3 throughout)."""
    xs = np.stack([straight(y, 15.0)[0] for y in (-10.0, -6.0, -2.0)])
    d = decide(jnp.asarray(xs), jnp.zeros((3, 10, 2)), jnp.array([-10.0, -6.0, -2.0]), -6.0,
               predict_svs(jnp.array([sv]), 10, 0.1), jnp.ones(1, bool), CFG)
    np.testing.assert_array_equal(d.admissible, [True, admissible, True])
    assert np.isinf(d.score[1]) == (not admissible)
    if admissible:
        assert int(d.choice) == 1                    # v_g in the previous lane: the best score, 0
    else:
        assert int(d.choice) in (0, 2)


def test_no_admissible_candidate_takes_the_largest_minimum_barrier():
    xs = np.stack([straight(y, 15.0)[0] for y in (-6.5, -6.0, -5.0)])
    sv = jnp.array([[1.5, -6.0, 15.0, 0.0]])                         # on top of all three
    d = decide(jnp.asarray(xs), jnp.zeros((3, 10, 2)), jnp.array([-6.0, -6.0, -6.0]), -6.0,
               predict_svs(sv, 10, 0.1), jnp.ones(1, bool), CFG)
    assert bool(d.no_safe_candidate) and not bool(jnp.any(d.admissible))
    assert int(d.choice) == 2                                        # farthest from the SV


def test_a_failed_candidate_is_never_chosen():
    """Candidate 0 would win the evaluation (v_g in the previous lane, score 0) but its solve
    failed: it is inadmissible, and the decision takes the other; if every usable candidate
    is inadmissible, the fallback skips the failed one too."""
    xs = np.stack([straight(-6.0, 15.0)[0], straight(-6.0, 14.0)[0], straight(-10.0, 14.0)[0]])
    args = (jnp.asarray(xs), jnp.zeros((3, 10, 2)), jnp.array([-6.0, -6.0, -10.0]), -6.0,
            predict_svs(jnp.zeros((0, 4)), 10, 0.1), jnp.zeros(0, bool), CFG)
    assert int(decide(*args).choice) == 0
    d = decide(*args, usable=jnp.array([False, True, True]))
    np.testing.assert_array_equal(d.admissible, [False, True, True])
    assert int(d.choice) == 1 and np.isinf(d.score[0])
    # no admissible candidate (an SV on all three): the largest minimum h among the usable ones
    sv = predict_svs(jnp.array([[1.5, -6.0, 15.0, 0.0]]), 10, 0.1)
    d = decide(*args[:4], sv, jnp.ones(1, bool), CFG, usable=jnp.array([True, True, False]))
    assert bool(d.no_safe_candidate) and int(d.choice) in (0, 1)
    assert float(d.min_h[2]) > float(d.min_h[int(d.choice)])      # the failed one was farther
