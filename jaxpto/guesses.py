"""Cold-start initial guesses for one candidate's OCP.

The OCP has several local optima (pass an SV left or right, in front or behind, ...), so a
cold solve starts from a small family of qualitatively different guesses, solved at once
as batch lanes (multi-start), and keeps the best. Each guess is (xs (N+1, 5), us (N, 2));
multiple shooting accepts guesses that violate the dynamics.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .config import PlannerConfig
from .model import rk4_step


def _rollout_speed(x0, v_target, accel_time: float, cfg: PlannerConfig):
    """Straight rollout whose acceleration steers v towards v_target with time constant
    `accel_time` (s), within the input bounds. -> xs (N+1, 5), us (N, 2)."""

    def step(x, _):
        a = jnp.clip((v_target - x[3]) / accel_time, cfg.a_min, cfg.a_max)
        u = jnp.stack([a, jnp.zeros_like(a)])
        x_next = rk4_step(x, u, cfg.dt)
        return x_next, (x_next, u)

    _, (xs, us) = jax.lax.scan(step, x0, None, length=cfg.horizon)
    return jnp.concatenate([x0[None], xs]), us


def lateral_move(x0, y_goal, speed, duration: float, cfg: PlannerConfig):
    """A smooth lateral move from x0's py to y_goal in `duration` seconds at constant
    `speed` (m/s, > 0), heading along the path; inputs zero. -> xs (N+1, 5), us (N, 2)."""
    t = jnp.arange(cfg.horizon + 1) * cfg.dt
    s = jnp.clip(t / duration, 0.0, 1.0)
    blend = s ** 3 * (10.0 - 15.0 * s + 6.0 * s ** 2)            # quintic smoothstep
    py = x0[1] + (y_goal - x0[1]) * blend
    dpy = jnp.gradient(py, cfg.dt)
    vx = jnp.sqrt(jnp.maximum(speed ** 2 - dpy ** 2, 0.25 * speed ** 2))
    theta = jnp.clip(jnp.arctan2(dpy, vx), -cfg.theta_max, cfg.theta_max)
    px = x0[0] + jnp.concatenate([jnp.zeros(1), jnp.cumsum(0.5 * (vx[1:] + vx[:-1]) * cfg.dt)])
    v = jnp.full_like(t, speed)
    omega = jnp.gradient(theta, cfg.dt)
    xs = jnp.stack([px, py, theta, v, omega], axis=-1)
    return xs.at[0].set(x0), jnp.zeros((cfg.horizon, 2))


def initial_guesses(x0, y_goal, v_ref, cfg: PlannerConfig):
    """The multi-start family for one candidate: xs (G, N+1, 5), us (G, N, 2), G = 6.

    0 coast (u = 0), 1 brake (a = a_min), 2 reach v_ref; lateral moves to y_goal:
    3 in 3 s at the current speed, 4 in 4 s at half of v_ref, 5 in 2 s at v_ref.
    """
    speed = jnp.maximum(x0[3], 1.0)
    guesses = [
        _rollout_speed(x0, x0[3], 1.0, cfg),
        _rollout_speed(x0, 0.0, 1e-3, cfg),
        _rollout_speed(x0, v_ref, 1.0, cfg),
        lateral_move(x0, y_goal, speed, 3.0, cfg),
        lateral_move(x0, y_goal, jnp.maximum(0.5 * v_ref, 1.0), 4.0, cfg),
        lateral_move(x0, y_goal, jnp.maximum(v_ref, 1.0), 2.0, cfg),
    ]
    return jnp.stack([g[0] for g in guesses]), jnp.stack([g[1] for g in guesses])
