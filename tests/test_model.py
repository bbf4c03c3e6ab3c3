"""The EV model, RK4 and the SV prediction against closed-form motion."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jaxpto.model import predict_svs, rk4_step, rollout
from reference_ipopt import default_params, rk4_step as reference_rk4
from property_examples import examples

DT = 0.1


def test_constant_acceleration_straight_line_is_exact():
    # px(t) = v t + a t^2 / 2 is a polynomial of degree 2: RK4 integrates it exactly
    x = jnp.array([1.0, -6.0, 0.0, 10.0, 0.0])
    xs = rollout(x, jnp.tile(jnp.array([2.0, 0.0]), (20, 1)), DT)
    t = 20 * DT
    np.testing.assert_allclose(xs[-1], [1.0 + 10.0 * t + t ** 2, -6.0, 0.0, 10.0 + 2.0 * t, 0.0],
                               rtol=0, atol=1e-12)


def test_constant_yaw_rate_follows_a_circle():
    v, omega, T = 12.0, 0.2, 3.0
    xs = rollout(jnp.array([0.0, 0.0, 0.0, v, omega]), jnp.zeros((30, 2)), DT)
    radius = v / omega
    expected = [radius * np.sin(omega * T), radius * (1 - np.cos(omega * T)), omega * T, v, omega]
    np.testing.assert_allclose(xs[-1], expected, atol=1e-6)   # RK4: O(dt^4) global error


def test_constant_yaw_acceleration_turns_the_heading_exactly():
    # omega(t) = omega_0 + omega_dot t and theta(t) = theta_0 + omega_0 t + omega_dot t^2 / 2
    # are polynomials of degree <= 2: RK4 integrates both exactly, with omega_dot held
    x = jnp.array([0.0, -6.0, 0.01, 8.0, 0.05])
    xs = rollout(x, jnp.tile(jnp.array([0.0, -0.3]), (10, 1)), DT)
    t = 10 * DT
    np.testing.assert_allclose(xs[-1, 2:], [0.01 + 0.05 * t - 0.15 * t ** 2, 8.0, 0.05 - 0.3 * t],
                               rtol=0, atol=1e-14)


@settings(max_examples=examples(25), deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7))
def test_rk4_step_matches_the_independent_reference(z):
    """Against the CasADi reference's numpy RK4 (tests/reference_ipopt.py, written from SPEC
    §2 alone), on random states and inputs, yaw acceleration included."""
    z = np.array(z) * np.array([5.0, 5.0, 0.2, 10.0, 1.0, 1.5, 2.0]) + np.array([0, -6, 0, 12, 0, 0, 0])
    cfg = default_params()
    np.testing.assert_allclose(rk4_step(jnp.asarray(z[:5]), jnp.asarray(z[5:]), cfg.dt),
                               reference_rk4(cfg, z[:5], z[5:]), rtol=1e-13, atol=1e-13)


@settings(max_examples=examples(25), deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7))
def test_jacobians_match_finite_differences(z):
    z = np.array(z) * np.array([5.0, 5.0, 0.2, 10.0, 1.0, 1.5, 2.0]) + np.array([0, -6, 0, 12, 0, 0, 0])
    x, u = jnp.asarray(z[:5]), jnp.asarray(z[5:])
    A, B = jax.jacfwd(rk4_step, argnums=(0, 1))(x, u, DT)
    eps = 1e-6
    for j in range(5):
        e = jnp.zeros(5).at[j].set(eps)
        fd = (rk4_step(x + e, u, DT) - rk4_step(x - e, u, DT)) / (2 * eps)
        np.testing.assert_allclose(A[:, j], fd, atol=1e-7)
    for j in range(2):
        e = jnp.zeros(2).at[j].set(eps)
        fd = (rk4_step(x, u + e, DT) - rk4_step(x, u - e, DT)) / (2 * eps)
        np.testing.assert_allclose(B[:, j], fd, atol=1e-7)


@pytest.mark.parametrize("n", [0, 1, 4])
def test_sv_prediction_is_constant_velocity(n):
    rng = np.random.default_rng(n)
    svs = rng.normal(size=(n, 4)) * [20, 3, 5, 0.5] + [0, -6, 10, 0]
    pred = np.asarray(predict_svs(jnp.asarray(svs), 50, DT))
    assert pred.shape == (51, n, 4)
    t = np.arange(51)[:, None] * DT
    for i in range(n):
        np.testing.assert_allclose(pred[:, i, 0], svs[i, 0] + t[:, 0] * svs[i, 2], atol=1e-12)
        np.testing.assert_allclose(pred[:, i, 1], svs[i, 1] + t[:, 0] * svs[i, 3], atol=1e-12)
        np.testing.assert_allclose(pred[:, i, 2:], np.broadcast_to(svs[i, 2:], (51, 2)))
