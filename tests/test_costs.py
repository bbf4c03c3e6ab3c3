"""Cost terms of SPEC §4 and their Gauss-Newton model, against closed forms, an independent
numpy implementation (tests/reference_ipopt.py) and automatic differentiation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

import jaxpto
from jaxpto.costs import (OCPParams, barrier, objective, quadratic_model, safety_measure,
                          safety_weights)
from jaxpto.model import predict_svs
from reference_ipopt import default_params, ocp_cost
from property_examples import examples

CFG = jaxpto.PlannerConfig.reproduction(horizon=20)


def test_barrier_on_the_ellipse_is_zero():
    sv = jnp.array([10.0, -6.0, 0.0, 0.0])
    for angle in np.linspace(0, 2 * np.pi, 7):
        pos = jnp.array([10.0 + 3.0 * np.cos(angle), -6.0 + 2.0 * np.sin(angle)])
        assert abs(float(barrier(pos, sv, CFG.ellipse))) < 1e-12
    assert float(barrier(jnp.array([10.0, -6.0]), sv, CFG.ellipse)) == -1.0


def test_safety_measure_shape():
    # H ~ 2 / (eta + h) well inside h < c, ~0 beyond c, finite where centres coincide
    for h in (-0.5, 0.0, 1.0, 5.0):
        assert float(safety_measure(jnp.asarray(h), CFG)) == pytest.approx(2.0 / (1.0 + h), rel=1e-5)
    assert float(safety_measure(jnp.asarray(12.0), CFG)) < 1e-5
    value, slope = jax.value_and_grad(lambda h: safety_measure(h, CFG))(jnp.asarray(-1.0))
    assert np.isfinite(value) and np.isfinite(slope) and value > 1e5


def test_discount_is_in_steps():
    w = np.asarray(safety_weights(CFG))
    assert w[0] == CFG.safety_lambda
    assert w[10] == pytest.approx(CFG.safety_lambda * np.exp(-10 / 50))


def _random_problem(seed, n_sv=3):
    rng = np.random.default_rng(seed)
    N = CFG.horizon
    x0 = np.array([0.0, -6.0 + rng.uniform(-1, 1), rng.uniform(-0.1, 0.1), rng.uniform(5, 20), 0.0])
    xs = np.cumsum(np.tile([[1.2, 0.0, 0.0, 0.0, 0.0]], (N + 1, 1)), axis=0) + x0
    xs += rng.normal(size=xs.shape) * [0.3, 0.5, 0.05, 0.5, 0.05]
    us = rng.normal(size=(N, 2)) * [1.0, 0.5]
    svs = np.column_stack([rng.uniform(0, 30, n_sv), rng.choice([-10.0, -6.0, -2.0], n_sv),
                           rng.uniform(5, 12, n_sv), np.zeros(n_sv)])
    mask = rng.random(n_sv) < 0.8
    return xs, us, svs, mask, rng.choice([-10.0, -6.0, -2.0]), rng.uniform(6, 15)


@pytest.mark.parametrize("seed", range(6))
def test_objective_matches_independent_numpy_cost(seed):
    xs, us, svs, mask, y_goal, v_ref = _random_problem(seed)
    params = OCPParams(jnp.asarray(xs[0]), predict_svs(jnp.asarray(svs), CFG.horizon, CFG.dt),
                       jnp.asarray(mask), jnp.asarray(y_goal), jnp.asarray(v_ref))
    ours = float(objective(jnp.asarray(xs), jnp.asarray(us), params, CFG))
    ref = ocp_cost(default_params(horizon=CFG.horizon), xs, us, svs, mask, y_goal, v_ref)
    assert ours == pytest.approx(ref, rel=1e-12)


@settings(max_examples=examples(20), deadline=None)
@given(st.integers(0, 10_000))
def test_model_gradient_is_the_gradient_and_hessian_is_psd(seed):
    xs, us, svs, mask, y_goal, v_ref = _random_problem(seed)
    params = OCPParams(jnp.asarray(xs[0]), predict_svs(jnp.asarray(svs), CFG.horizon, CFG.dt),
                       jnp.asarray(mask), jnp.asarray(y_goal), jnp.asarray(v_ref))
    model = quadratic_model(jnp.asarray(xs), jnp.asarray(us), params, CFG)
    gx, gu = jax.grad(objective, argnums=(0, 1))(jnp.asarray(xs), jnp.asarray(us), params, CFG)
    np.testing.assert_allclose(model.gx, gx, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(model.gu, gu, rtol=1e-9, atol=1e-6)
    eig = np.linalg.eigvalsh(np.asarray(model.Hx))
    assert np.all(eig >= -1e-9 * np.abs(eig).max())
    assert np.all(np.linalg.eigvalsh(np.asarray(model.Hu)) > 0)


def test_hessian_is_exact_without_safety_term():
    # only quadratic terms: the Gauss-Newton Hessian equals the exact one
    xs, us, svs, _, y_goal, v_ref = _random_problem(3)
    params = OCPParams(jnp.asarray(xs[0]), predict_svs(jnp.asarray(svs), CFG.horizon, CFG.dt),
                       jnp.zeros(3, bool), jnp.asarray(y_goal), jnp.asarray(v_ref))
    model = quadratic_model(jnp.asarray(xs), jnp.asarray(us), params, CFG)
    hess = jax.hessian(objective)(jnp.asarray(xs), jnp.asarray(us), params, CFG)
    k = np.arange(CFG.horizon + 1)
    np.testing.assert_allclose(model.Hx, np.asarray(hess)[k, :, k, :], rtol=1e-12)


def _safety_with_linearised_barrier(xs, xs_bar, params, cfg):
    """sum_k w_k sum_i H(h_lin) over the perceived (SV, stage) pairs where H is convex at
    xs_bar, each barrier replaced by its first-order expansion at xs_bar (value and gradient
    by automatic differentiation of `barrier`). Its exact Hessian in xs is the generalised
    Gauss-Newton one, max(psi'', 0) grad h grad h' (a pair with psi'' < 0 adds nothing)."""
    def linearised(x, x_bar, sv):
        h_bar, g = jax.value_and_grad(lambda p: barrier(p, sv, cfg.ellipse))(x_bar)
        return h_bar + g @ (x - x_bar), h_bar
    h, h_bar = jax.vmap(jax.vmap(linearised, in_axes=(None, None, 0)))(xs[:-1], xs_bar[:-1], params.svs[:-1])
    convex = jax.vmap(jax.vmap(jax.grad(jax.grad(lambda t: safety_measure(t, cfg)))))(h_bar) >= 0.0
    per_sv = jnp.where(params.mask[None, :] & convex, safety_measure(h, cfg), 0.0)
    return jnp.sum(safety_weights(cfg) * jnp.sum(per_sv, axis=-1))


@settings(max_examples=examples(10), deadline=None)
@given(st.integers(0, 10_000))
def test_model_hessian_is_the_gauss_newton_hessian(seed):
    """Hx = exact Hessian of the quadratic terms + that of the safety term with linearised
    barriers; Hu = diag(2 r_a, 2 r_od)."""
    xs, us, svs, mask, y_goal, v_ref = _random_problem(seed)
    params = OCPParams(jnp.asarray(xs[0]), predict_svs(jnp.asarray(svs), CFG.horizon, CFG.dt),
                       jnp.asarray(mask), jnp.asarray(y_goal), jnp.asarray(v_ref))
    model = quadratic_model(jnp.asarray(xs), jnp.asarray(us), params, CFG)
    quadratic = jax.hessian(objective)(jnp.asarray(xs), jnp.asarray(us), params._replace(mask=jnp.zeros(3, bool)), CFG)
    safety = jax.hessian(_safety_with_linearised_barrier)(jnp.asarray(xs), jnp.asarray(xs), params, CFG)
    k = np.arange(CFG.horizon + 1)
    expected = np.asarray(quadratic)[k, :, k, :] + np.asarray(safety)[k, :, k, :]
    assume(np.max(np.abs(np.asarray(safety))) > 1.0)               # draws where the safety term acts
    np.testing.assert_allclose(model.Hx, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    np.testing.assert_array_equal(model.Hu, np.broadcast_to(np.diag([2 * CFG.r_a, 2 * CFG.r_omega_dot]),
                                                            (CFG.horizon, 2, 2)))


def test_masked_svs_cost_exactly_zero():
    xs, us, svs, _, y_goal, v_ref = _random_problem(4)
    base = OCPParams(jnp.asarray(xs[0]), predict_svs(jnp.asarray(svs), CFG.horizon, CFG.dt),
                     jnp.zeros(3, bool), jnp.asarray(y_goal), jnp.asarray(v_ref))
    none = OCPParams(base.x0, base.svs[:, :0], jnp.zeros(0, bool), base.y_goal, base.v_ref)
    assert float(objective(jnp.asarray(xs), jnp.asarray(us), base, CFG)) == \
        float(objective(jnp.asarray(xs), jnp.asarray(us), none, CFG))
