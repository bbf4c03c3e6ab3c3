"""The safe formulation's fail-safe: emergency braking in the lane, verified against the SVs'
predictions (after Pek and Althoff's fail-safe trajectories).

`braking_plan` rolls the EV's model out over the horizon while it brakes at the config's
emergency limit `a_emergency` (beyond the comfort bound a_min that nominal plans keep) down to
standstill and steers to the lane centre y_lane, which the planner takes nearest to the EV
(`lateral.steer_to`). The planner applies it when no candidate plan is admissible, and holds
it for as long as none is; `overlap_free` (the planner's footprint check of every plan) says
whether the braking plan itself keeps the EV's footprint apart from every SV's
constant-velocity prediction (a car that drives into a braking EV is not its fault, but the
planner reports it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .config import PlannerConfig
from .geometry import footprints_overlap
from .lateral import steer_to
from .model import rk4_step


def braking_input(x, y_lane, cfg: PlannerConfig):
    """u (2,): brake at a_emergency (no harder than stops the EV within the step), steer to y_lane."""
    a = jnp.maximum(cfg.a_emergency, -x[3] / cfg.dt)
    return jnp.stack([a, steer_to(x, y_lane, cfg)])


def braking_plan(x0, y_lane, cfg: PlannerConfig):
    """The emergency-braking plan from x0 (5,) in the lane centred at y_lane (m): xs (N+1, 5),
    us (N, 2)."""

    def step(x, _):
        u = braking_input(x, y_lane, cfg)
        x_next = rk4_step(x, u, cfg.dt)
        return x_next, (x_next, u)

    _, (xs, us) = jax.lax.scan(step, x0, None, length=cfg.horizon)
    return jnp.concatenate([x0[None], xs]), us


def overlap_free(xs, svs_pred, mask):
    """Whether the EV's footprint along xs (N+1, 5) stays apart from the masked SVs'
    predictions svs_pred (N+1, M, 4) at every step k = 1..N: () bool."""
    hit = jax.vmap(footprints_overlap)(xs[1:], svs_pred[1:])          # (N, M)
    return ~jnp.any(hit & mask[None, :])
