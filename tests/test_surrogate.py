"""The differentiable closed loop (sim/surrogate.py) and tuning (sim/tune.py): the softmin
against the argmin, the soft overlap against the exact footprint test, the gradient of an
episode's loss against central finite differences of the closed loop, Adam's first step."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
import sim
from jaxpto.decision import choice_weights
from jaxpto.geometry import footprints_overlap
from sim.surrogate import batch_loss, episode_loss, soft_overlap
from sim.tune import DEFAULT_NAMES, bounds, tune

RNG = np.random.default_rng(7)


# --------------------------------------------------------------------------- the softmin
@pytest.mark.parametrize("trial", range(20))
def test_softmin_weights_are_a_distribution_over_the_admissible(trial):
    rng = np.random.default_rng(trial)
    B = int(rng.integers(2, 8))
    score = rng.uniform(0.0, 2850.0, B)
    score[rng.random(B) < 0.4] = np.inf
    choice = int(np.argmin(score)) if np.isfinite(score).any() else int(rng.integers(B))
    w = np.asarray(choice_weights(jnp.asarray(score), choice, 50.0))
    assert w.sum() == pytest.approx(1.0) and np.all(w >= 0)
    if np.isfinite(score).any():
        assert np.all(w[~np.isfinite(score)] == 0)
        # the softmax's ratios: w_i / w_j = exp(-(s_i - s_j) / T)
        i, j = np.flatnonzero(np.isfinite(score))[[0, -1]]
        assert w[i] / w[j] == pytest.approx(math.exp(-(score[i] - score[j]) / 50.0), rel=1e-9)
        # a cold softmin is the argmin
        np.testing.assert_allclose(choice_weights(jnp.asarray(score), choice, 1e-3), np.eye(B)[choice], atol=1e-12)
    else:       # no admissible candidate: the decision's fallback choice, one-hot
        np.testing.assert_array_equal(w, np.eye(B)[choice])
    grad = jax.grad(lambda s: choice_weights(s, choice, 50.0)[choice])(jnp.asarray(score))
    assert np.all(np.isfinite(grad))


# --------------------------------------------------------------------------- the soft overlap
def test_soft_overlap_is_the_product_of_the_penetration_depths():
    ego = jnp.array([0.0, 0.0, 0.0, 10.0, 0.0])
    svs = jnp.array([[1.0, 0.5, 8.0, 0.0], [-3.0, -1.2, 8.0, 0.0]])
    # axis-aligned: depths (5.6 - |dx|) and (2 - |dy|)
    np.testing.assert_allclose(soft_overlap(ego, svs, 1e-4), [4.6 * 1.5, 2.6 * 0.8], rtol=1e-6)


def test_soft_overlap_vanishes_exactly_where_the_footprints_are_apart():
    n = 2000
    ego = jnp.array([0.0, 0.0, 0.0, 10.0, 0.0])
    svs = jnp.asarray(np.c_[RNG.uniform(-9, 9, n), RNG.uniform(-4, 4, n), np.zeros((n, 2))])
    hard = np.asarray(footprints_overlap(ego, svs))
    soft = np.asarray(soft_overlap(ego, svs, 1e-3))
    margin = np.minimum(np.abs(5.6 - np.abs(svs[:, 0])), np.abs(2.0 - np.abs(svs[:, 1])))
    clear = margin > 0.05         # not within 5 cm of touching
    assert np.all(soft[clear & hard] > 1e-3) and np.all(soft[clear & ~hard] < 1e-12)
    # a rotated EV: the world-axis projections are conservative, every true overlap is seen
    for theta in (0.1, -0.2):
        rotated = ego.at[2].set(theta)
        hard = np.asarray(footprints_overlap(rotated, svs))
        assert np.all(np.asarray(soft_overlap(rotated, svs, 1e-3))[hard] > 0)
    # and it decays like exp(-gap / s) away from contact: 0.5 m further costs a factor e^-2
    far = jnp.array([[5.6 + 1.5, 0.0, 0.0, 0.0], [5.6 + 2.0, 0.0, 0.0, 0.0]])
    near_, further = np.asarray(soft_overlap(ego, far, 0.25))
    assert further / near_ == pytest.approx(math.exp(-2.0), rel=1e-2)


@pytest.mark.parametrize("sv_x, collided", [(15.0, 1.0), (20.0, 0.0)])
def test_episode_loss_reports_the_true_outcome(sv_x, collided):
    # the EV at 10 m/s for 1 s behind an SV at rest sv_x m ahead: its front reaches 10 + 2.8 m,
    # the SV's rear is at sv_x - 2.8 m: 0.6 m into it at 15 m, 4.4 m short of it at 20 m
    t = 0.1 * np.arange(11)
    ego = np.c_[10.0 * t, np.zeros((11, 2)), np.full(11, 10.0), np.zeros(11)]
    svs = np.tile([sv_x, 0.0, 0.0, 0.0], (11, 1, 1))
    rollout = sim.closed_loop.Rollout(jnp.asarray(ego), jnp.asarray(svs), jnp.zeros((10, 2)), None)
    terms = episode_loss(rollout, 15.0, 0.1)
    assert float(terms["collided"]) == collided and float(terms["distance"]) == pytest.approx(10.0)
    assert float(terms["speed"]) == pytest.approx((5.0 / 15.0) ** 2) and float(terms["comfort"]) == 0.0


# --------------------------------------------------------------------------- gradients of an episode
# converged solves (the implicit gradient is exact there) over a short episode of the paper's
# scenario, the safety term active: the soft closed loop's gradient against central
# differences of the same closed loop
CONVERGED = jaxpto.SolverOptions(tol_stat=1e-11, tol_feas=1e-11, qp_tol=1e-12, max_iter=100)


@pytest.fixture(scope="module")
def episode_loss_fn():
    policy = jaxpto.Planner(jaxpto.PlannerConfig.reproduction(), "pto3", options=CONVERGED).policy()
    scenario = dataclasses.replace(sim.paper_scenario(), duration=1.0)
    batch = sim.stack_scenarios([scenario])
    # one compiled program: the finite differences use its values (tracing and compiling a
    # second one for the loss alone costs more than computing the gradient with each value)
    return policy, jax.jit(jax.value_and_grad(lambda log_values: batch_loss(log_values, batch, policy)[0]))


def test_episode_gradient_matches_central_differences(episode_loss_fn):
    policy, value_and_grad = episode_loss_fn
    loss = lambda log_values: float(value_and_grad(log_values)[0])
    names = ("safety_lambda", "ell_a", "ell_b", "q_v", "r_a")
    point = {n: jnp.log(jnp.asarray(getattr(policy.cfg, n), jnp.float64)) for n in names}
    value, g = value_and_grad(point)
    value = float(value)
    assert value > 0 and all(np.isfinite(float(v)) for v in g.values())
    for trial in range(3):
        direction = {n: jnp.asarray(RNG.normal()) for n in names}
        step = 1e-5
        shifted = lambda sign: {n: point[n] + sign * step * direction[n] for n in names}
        fd = (loss(shifted(1)) - loss(shifted(-1))) / (2 * step)
        exact = sum(float(g[n] * direction[n]) for n in names)
        assert exact == pytest.approx(fd, rel=1e-4, abs=1e-9 * abs(value)), (trial, exact, fd)


# --------------------------------------------------------------------------- tuning
@pytest.fixture(scope="module")
def tuned():
    settings = dataclasses.replace(sim.SETTINGS["idm"], duration=3.0)
    scenarios = sim.random_scenarios(jax.random.key(1), 4, settings)
    policy = jaxpto.Planner(jaxpto.PlannerConfig.paper(), "pto3").policy()
    return policy, scenarios, tune(policy, scenarios, DEFAULT_NAMES, iterations=2, learning_rate=0.3)


def test_tune_takes_adam_steps_on_the_log_parameters(tuned):
    policy, _, result = tuned
    assert result.loss.shape == (2,) and np.all(np.isfinite(result.loss))
    for n in DEFAULT_NAMES:
        assert result.values[n].shape == (3,) and result.values[n][0] == pytest.approx(getattr(policy.cfg, n))
        # Adam's first step moves every coordinate by the learning rate against its gradient's sign
        step = math.log(result.values[n][1] / result.values[n][0])
        lo, hi = bounds([n], policy.cfg)[n]
        expected = np.clip(math.log(result.values[n][0]) - 0.3 * np.sign(result.gradient[n][0]),
                           math.log(lo), math.log(hi)) - math.log(result.values[n][0])
        assert step == pytest.approx(expected, abs=1e-6)
    assert result.best == int(np.argmin(result.loss))
    assert result.cfg == policy.cfg.replace(**result.best_values)


@pytest.mark.parametrize("names, match", [(("nope",), "cannot tune"), ((), "cannot tune"),
                                          (("v_min",), "positive")])
def test_tune_refuses_what_it_cannot_tune(tuned, names, match):
    policy, scenarios, _ = tuned
    with pytest.raises(ValueError, match=match):
        tune(policy, scenarios, names)
