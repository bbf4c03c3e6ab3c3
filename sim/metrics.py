"""Metrics of one episode, the paper's Table II (SPEC §8), from the logged trajectory.

`log` is any object with these attributes (the closed loop's `EpisodeLog`):

    ego          (K+1, 5)    EV states x_0..x_K [px, py, theta, v, omega]
    inputs       (K, 2)      applied inputs u_0..u_{K-1} [a, omega_dot]
    svs          (K+1, n, 4) SV states at the same times [ox, oy, vx, vy]
    admissible   (K, B) bool whether each candidate passed the safety filter, per step
    y_goal       (K,)        chosen lateral goal per step (m)
    v_goal       float       cruise speed v_g (m/s)
    dt           float       step (s)
    n_perceived  int         number of SVs the planner perceives (3)
    ell_a, ell_b float       semi-axes of the barrier's ellipse (m)
    solve_times  (K,) or None  wall time of each planning step (s); optional attribute

e_mean, e_max and A_mean use x_0..x_K and u_0..u_{K-1}; S_min, d_min and collisions use the
states after each step, x_1..x_K (with the SVs at the same times).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxpto.costs import barrier
from jaxpto.perception import perceive

from .geometry import footprints_overlap

SWITCH_BACK_WINDOW = 2.0   # s: returning to a lane left less than this long ago is a switch back
_SAME_LANE_TOL = 1e-6      # m: lateral goals closer than this are the same lane


class _Ellipse(NamedTuple):
    """The barrier's semi-axes, in the attribute names `jaxpto.costs.barrier` reads."""

    ell_a: jax.Array
    ell_b: jax.Array


@jax.jit
def _collision_steps(ego, svs):
    """ego (K+1, 5), svs (K+1, n, 4) -> (K,) bool: footprints overlap after step k."""
    return jnp.any(jax.vmap(footprints_overlap)(ego[1:], svs[1:]), axis=-1)


@functools.partial(jax.jit, static_argnames="n_perceived")
def _trajectory_metrics(ego, inputs, svs, v_goal, ellipse, n_perceived: int):
    """The per-episode reductions as 0-d arrays (see `episode_metrics`)."""
    speed_error = jnp.abs(ego[:, 3] - v_goal)                                  # (K+1,)
    after = ego[1:], svs[1:]                                                   # x_1..x_K

    def barrier_min(x, sv):                 # min h over the perceived SVs; inf if none
        perceived, mask, _ = perceive(x, sv, n_perceived)
        return jnp.min(jnp.where(mask, barrier(x, perceived, ellipse), jnp.inf), initial=jnp.inf)

    def distance_min(x, sv):                # min centre distance to any SV; inf if none
        return jnp.min(jnp.hypot(sv[:, 0] - x[0], sv[:, 1] - x[1]), initial=jnp.inf)

    return dict(
        e_mean=jnp.mean(speed_error), e_max=jnp.max(speed_error),
        A_mean=jnp.mean(jnp.abs(inputs[:, 0])) if inputs.shape[0] else jnp.nan,
        S_min=jnp.min(jax.vmap(barrier_min)(*after), initial=jnp.inf),
        d_min=jnp.min(jax.vmap(distance_min)(*after), initial=jnp.inf),
        collisions=jnp.sum(_collision_steps(ego, svs)),
        L_long=ego[-1, 0] - ego[0, 0])


def collision_steps(log) -> np.ndarray:
    """(K,) bool: entry k-1 says whether the EV footprint overlaps any SV footprint at
    x_k (k = 1..K)."""
    return np.asarray(_collision_steps(jnp.asarray(log.ego), jnp.asarray(log.svs)))


def switch_backs(y_goal, dt: float, window: float = SWITCH_BACK_WINDOW) -> np.ndarray:
    """(K,) bool: decision k returns to a lane left by an earlier switch less than `window`
    seconds before.

    A switch at step k means y_goal[k] != y_goal[k-1] (decision 0 is never a switch); the
    switch at step j leaves lane y_goal[j-1]. Decision k is a switch back if it is a switch
    and y_goal[k] equals the lane left at some switch j < k with (k - j) dt < window.
    """
    y = np.asarray(y_goal, dtype=float).reshape(-1)
    switch = np.zeros(y.shape, bool)
    switch[1:] = np.abs(np.diff(y)) > _SAME_LANE_TOL
    back = np.zeros(y.shape, bool)
    left = []                                          # (step j, lane left at j)
    for k in np.flatnonzero(switch):
        recent = [lane for j, lane in left if (k - j) * dt < window - 1e-9]
        back[k] = any(abs(y[k] - lane) <= _SAME_LANE_TOL for lane in recent)
        left.append((k, y[k - 1]))
    return back


def episode_metrics(log) -> dict:
    """Table II metrics of one episode (SPEC §8), as plain Python numbers.

    e_mean, e_max   mean / max |v_k - v_goal| over x_0..x_K (m/s)
    S_min           min over k = 1..K of the barrier h between x_k and the n_perceived SVs
                    nearest to it (dimensionless); inf without SVs
    d_min           min over k = 1..K of the centre distance to any SV (m); inf without SVs
    collisions      number of steps k = 1..K at which the footprints overlap (int)
    P_safe          % of steps at which every candidate is admissible
    A_mean          mean |a| over u_0..u_{K-1} (m/s^2)
    T_solve_ms      mean solve time (ms); nan if the log has none
    L_long          px_K - px_0 (m)
    P_LC            % of the K decisions that are not a switch back (`switch_backs`)
    """
    ego, inputs, svs = (jnp.asarray(getattr(log, name), dtype=float)
                        for name in ("ego", "inputs", "svs"))
    ellipse = _Ellipse(jnp.asarray(float(log.ell_a)), jnp.asarray(float(log.ell_b)))
    reduced = _trajectory_metrics(ego, inputs, svs, jnp.asarray(float(log.v_goal)), ellipse,
                                  n_perceived=int(log.n_perceived))
    admissible = np.asarray(log.admissible, dtype=bool)
    n_decisions = int(np.size(log.y_goal))
    solve_times = getattr(log, "solve_times", None)
    solve_times = None if solve_times is None else np.asarray(solve_times, dtype=float)
    metrics = {
        "e_mean": float(reduced["e_mean"]),
        "e_max": float(reduced["e_max"]),
        "S_min": float(reduced["S_min"]),
        "d_min": float(reduced["d_min"]),
        "collisions": int(reduced["collisions"]),
        "P_safe": (100.0 * float(np.mean(np.all(admissible, axis=-1)))
                   if admissible.shape[0] else math.nan),
        "A_mean": float(reduced["A_mean"]),
        "T_solve_ms": (1000.0 * float(np.mean(solve_times))
                       if solve_times is not None and solve_times.size else math.nan),
        "L_long": float(reduced["L_long"]),
        "P_LC": (100.0 * (1.0 - float(np.mean(switch_backs(log.y_goal, float(log.dt)))))
                 if n_decisions else math.nan),
    }
    return metrics
