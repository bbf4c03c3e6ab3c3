"""Lane keeping through the EV's kinematic model: the input omega_dot that steers it to a
lateral position, by a cascade that turns the lateral error into a heading and the heading
error into a yaw rate, within the bounds of `PlannerConfig`:

    theta_d = asin(clip((y_target - py) / (tau_y max(v, 1)), +-sin(0.9 theta_max))),
    omega_d = clip((theta_d - theta) / tau_theta, +-omega_max),
    omega_dot = clip((omega_d - omega) / dt, +-omega_dot_max).

The baseline drivers of `sim.drivers` steer with it, and so does the planner's fail-safe
(`jaxpto.failsafe`). Traceable.
"""

from __future__ import annotations

import jax.numpy as jnp

from .config import PlannerConfig

TAU_Y = 1.2        # s, lateral error -> heading
TAU_THETA = 0.25   # s, heading error -> yaw rate


def steer_to(ego, y_target, cfg: PlannerConfig, tau_y: float = TAU_Y, tau_theta: float = TAU_THETA):
    """omega_dot (rad/s^2) that steers the EV ego (5,) towards the lateral position y_target (m)."""
    _, py, theta, v, omega = ego
    reach = jnp.sin(0.9 * cfg.theta_max)
    theta_d = jnp.arcsin(jnp.clip((y_target - py) / (tau_y * jnp.maximum(v, 1.0)), -reach, reach))
    omega_d = jnp.clip((theta_d - theta) / tau_theta, -cfg.omega_max, cfg.omega_max)
    return jnp.clip((omega_d - omega) / cfg.dt, -cfg.omega_dot_max, cfg.omega_dot_max)
