"""The ego vehicle's model and the surrounding vehicles' prediction (SPEC §2-§3).

State x = [px, py, theta, v, omega] (m, m, rad, m/s, rad/s); input u = [a, omega_dot]
(m/s^2, rad/s^2). SV state o = [ox, oy, vx, vy] (m, m, m/s, m/s).
"""

from __future__ import annotations

import jax.numpy as jnp

from .config import PlannerConfig

NX, NU, NO = 5, 2, 4                     # state, input and SV-state sizes
PX, PY, THETA, V, OMEGA = range(NX)      # state indices
A, OMEGA_DOT = range(NU)                 # input indices


def continuous_dynamics(x, u):
    """x' = f(x, u) of the kinematic model. x: (5,), u: (2,) -> (5,)."""
    _, _, theta, v, omega = x
    return jnp.stack([v * jnp.cos(theta), v * jnp.sin(theta), omega, u[A], u[OMEGA_DOT]])


def rk4_step(x, u, dt):
    """One classical Runge-Kutta-4 step of `dt` seconds with u held: x_{k+1} = F(x_k, u_k)."""
    k1 = continuous_dynamics(x, u)
    k2 = continuous_dynamics(x + 0.5 * dt * k1, u)
    k3 = continuous_dynamics(x + 0.5 * dt * k2, u)
    k4 = continuous_dynamics(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rollout(x0, us, dt):
    """States x_0..x_N from x0 (5,) under inputs us (N, 2) -> (N+1, 5)."""
    xs = [x0]
    for u in us:                          # a Python loop: for short input sequences (tests, examples)
        xs.append(rk4_step(xs[-1], u, dt))
    return jnp.stack(xs)


def state_bounds(cfg: PlannerConfig):
    """Lower and upper bounds on x, each (5,); px is free (+-inf)."""
    lower = jnp.array([-jnp.inf, cfg.py_min, -cfg.theta_max, cfg.v_min, -cfg.omega_max])
    upper = jnp.array([jnp.inf, cfg.py_max, cfg.theta_max, cfg.v_max, cfg.omega_max])
    return lower, upper


def input_bounds(cfg: PlannerConfig):
    """Lower and upper bounds on u, each (2,)."""
    return (jnp.array([cfg.a_min, -cfg.omega_dot_max]),
            jnp.array([cfg.a_max, cfg.omega_dot_max]))


def predict_svs(svs, horizon: int, dt: float):
    """Constant-velocity Euler prediction o_{i,k} = o_{i,0} + k dt [vx, vy], k = 0..N.

    svs: (M, 4) -> (N+1, M, 4).
    """
    k = jnp.arange(horizon + 1, dtype=svs.dtype)[:, None, None]
    velocity = svs[None, :, 2:]
    return jnp.concatenate([svs[None, :, :2] + k * dt * velocity,
                            jnp.broadcast_to(velocity, (horizon + 1,) + velocity.shape[1:])], axis=-1)
