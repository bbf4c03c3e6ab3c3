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

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxpto.costs import barrier
from jaxpto.perception import perceive

from .geometry import footprints_overlap

METRIC_NAMES = ("e_mean", "e_max", "S_min", "d_min", "collisions", "P_safe", "A_mean", "T_solve_ms",
                "L_long", "P_LC", "contacts", "ev_at_fault", "no_safe")
SWITCH_BACK_WINDOW = 2.0   # s: returning to a lane left less than this long ago is a switch back
_SAME_LANE_TOL = 1e-6      # m: lateral goals closer than this are the same lane


class _Ellipse(NamedTuple):
    """The barrier's semi-axes, in the attribute names `jaxpto.costs.barrier` reads."""

    ell_a: jax.Array
    ell_b: jax.Array


def _overlaps(ego, svs):
    """ego (K+1, 5), svs (K+1, n, 4) -> (K, n) bool: footprints overlap after step k."""
    return jax.vmap(footprints_overlap)(ego[1:], svs[1:])


_collision_steps = jax.jit(lambda ego, svs: jnp.any(_overlaps(ego, svs), axis=-1))


def collision_steps(log) -> np.ndarray:
    """(K,) bool: entry k-1 says whether the EV footprint overlaps any SV footprint at
    x_k (k = 1..K)."""
    return np.asarray(_collision_steps(jnp.asarray(log.ego), jnp.asarray(log.svs)))


def _switch_back_mask(y_goal, dt: float, window: float = SWITCH_BACK_WINDOW):
    """(K,) bool, traceable: see `switch_backs`. Looks back over the window's lags."""
    y = jnp.asarray(y_goal, float).reshape(-1)
    K = y.shape[0]
    switch = jnp.concatenate([jnp.zeros(1, bool), jnp.abs(jnp.diff(y)) > _SAME_LANE_TOL])
    left = jnp.concatenate([y[:1], y[:-1]])          # at a switch k: the lane left, y[k-1]
    back = jnp.zeros(K, bool)
    max_lag = max(math.ceil((window - 1e-9) / dt) - 1, 0)   # lags d with d dt < window
    for d in range(1, min(max_lag, K - 1) + 1):
        earlier = switch[:-d] & (jnp.abs(y[d:] - left[:-d]) <= _SAME_LANE_TOL)   # switch j = k - d
        back = back.at[d:].set(back[d:] | earlier)
    return switch & back


def switch_backs(y_goal, dt: float, window: float = SWITCH_BACK_WINDOW) -> np.ndarray:
    """(K,) bool: decision k returns to a lane left by an earlier switch less than `window`
    seconds before.

    A switch at step k means y_goal[k] != y_goal[k-1] (decision 0 is never a switch); the
    switch at step j leaves lane y_goal[j-1]. Decision k is a switch back if it is a switch
    and y_goal[k] equals the lane left at some switch j < k with (k - j) dt < window.
    """
    return np.asarray(_switch_back_mask(np.asarray(y_goal, float), float(dt), window))


def trajectory_metrics(ego, inputs, svs, admissible, y_goal, v_goal, ell_a, ell_b,
                       n_perceived: int, dt: float) -> dict:
    """Every metric of one episode as 0-d arrays; pure and traceable (the batch runner
    evaluates it inside the compiled episode). Shapes and meanings as in `episode_metrics`
    (admissible (K, B), y_goal (K,)); T_solve is not here (it is measured from Python).

    Contacts: a contact with SV j begins at step k when the footprints overlap at x_k but
    not at x_{k-1}; the EV is at fault for it when the SV's centre is ahead of the EV's
    (ox > px) at that step. `contacts` and `ev_at_fault` count them.
    """
    speed_error = jnp.abs(ego[:, 3] - v_goal)                                  # (K+1,)
    after = ego[1:], svs[1:]                                                   # x_1..x_K
    ellipse = _Ellipse(jnp.asarray(ell_a), jnp.asarray(ell_b))

    def barrier_min(x, sv):                 # min h over the perceived SVs; inf if none
        perceived, mask, _ = perceive(x, sv, n_perceived)
        return jnp.min(jnp.where(mask, barrier(x, perceived, ellipse), jnp.inf), initial=jnp.inf)

    def distance_min(x, sv):                # min centre distance to any SV; inf if none
        return jnp.min(jnp.hypot(sv[:, 0] - x[0], sv[:, 1] - x[1]), initial=jnp.inf)

    overlap = _overlaps(ego, svs)                                              # (K, n)
    begins = overlap & ~jnp.concatenate([jnp.zeros_like(overlap[:1]), overlap[:-1]])
    ahead = svs[1:, :, 0] > ego[1:, None, 0]
    K = inputs.shape[0]
    percent = (lambda mask: 100.0 * jnp.mean(mask.astype(float))) if K else (lambda mask: jnp.nan)
    return dict(
        e_mean=jnp.mean(speed_error), e_max=jnp.max(speed_error),
        A_mean=jnp.mean(jnp.abs(inputs[:, 0])) if K else jnp.nan,
        S_min=jnp.min(jax.vmap(barrier_min)(*after), initial=jnp.inf),
        d_min=jnp.min(jax.vmap(distance_min)(*after), initial=jnp.inf),
        collisions=jnp.sum(jnp.any(overlap, axis=-1)),
        contacts=jnp.sum(begins), ev_at_fault=jnp.sum(begins & ahead),
        P_safe=percent(jnp.all(admissible, axis=-1)),
        no_safe=percent(~jnp.any(admissible, axis=-1)),
        L_long=ego[-1, 0] - ego[0, 0],
        P_LC=percent(~_switch_back_mask(y_goal, dt)))


_trajectory_metrics = jax.jit(trajectory_metrics, static_argnames=("n_perceived", "dt"))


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
    contacts        number of contacts (overlaps that begin) with any SV (int)
    ev_at_fault     contacts that began with the SV ahead of the EV (int)
    no_safe         % of steps at which no candidate is admissible (the fallback is used)
    """
    ego, inputs, svs = (jnp.asarray(getattr(log, name), dtype=float)
                        for name in ("ego", "inputs", "svs"))
    reduced = _trajectory_metrics(
        ego, inputs, svs, jnp.asarray(log.admissible, bool).reshape(inputs.shape[0], -1),
        jnp.asarray(log.y_goal, float), float(log.v_goal), float(log.ell_a), float(log.ell_b),
        n_perceived=int(log.n_perceived), dt=float(log.dt))
    solve_times = getattr(log, "solve_times", None)
    solve_times = None if solve_times is None else np.asarray(solve_times, dtype=float)
    metrics = {name: float(value) for name, value in reduced.items()}
    for name in ("collisions", "contacts", "ev_at_fault"):
        metrics[name] = int(metrics[name])
    metrics["T_solve_ms"] = (1000.0 * float(np.mean(solve_times))
                             if solve_times is not None and solve_times.size else math.nan)
    return {name: metrics[name] for name in METRIC_NAMES}
