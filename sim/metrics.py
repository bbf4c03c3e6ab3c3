"""Metrics of one episode, the paper's Table II (SPEC §8), from the logged trajectory.

`trajectory_metrics(ego, inputs, svs, cfg, y_goal, admissible)` takes the arrays of an
episode (a `closed_loop.Rollout`'s) and the config of the policy that drove; it is pure and
traceable, so the batch runner evaluates it inside the compiled episode. `episode_metrics(log)`
applies it to an `EpisodeLog` and adds the measured step time.

e_mean, e_max and A_mean use x_0..x_K and u_0..u_{K-1}; S_min, d_min and collisions use the
states after each step, x_1..x_K (with the SVs at the same times).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxpto.compile import jit
from jaxpto.config import PlannerConfig
from jaxpto.costs import barrier
from jaxpto.geometry import footprints_overlap
from jaxpto.perception import perceive
from jaxpto.planner import Plan
from jaxpto.precision import in_float64

from .responsibility import contacts

METRIC_NAMES = ("e_mean", "e_max", "S_min", "d_min", "collisions", "P_safe", "A_mean", "T_solve_ms",
                "L_long", "P_LC", "contacts", "ev_at_fault", "no_safe")
SWITCH_BACK_WINDOW = 2.0   # s: returning to a lane left less than this long ago is a switch back
_SAME_LANE_TOL = 1e-6      # m: lateral goals closer than this are the same lane


def _overlaps(ego, svs):
    """ego (K+1, 5), svs (K+1, n, 4) -> (K, n) bool: footprints overlap after step k."""
    return jax.vmap(footprints_overlap)(ego[1:], svs[1:])


_collision_steps = jit(lambda ego, svs: jnp.any(_overlaps(ego, svs), axis=-1))


@in_float64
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


_switch_back_mask_jit = jit(_switch_back_mask, static_argnums=(1, 2))


@in_float64
def switch_backs(y_goal, dt: float, window: float = SWITCH_BACK_WINDOW) -> np.ndarray:
    """(K,) bool: decision k returns to a lane left by an earlier switch less than `window`
    seconds before.

    A switch at step k means y_goal[k] != y_goal[k-1] (decision 0 is never a switch); the
    switch at step j leaves lane y_goal[j-1]. Decision k is a switch back if it is a switch
    and y_goal[k] equals the lane left at some switch j < k with (k - j) dt < window.
    """
    return np.asarray(_switch_back_mask_jit(jnp.asarray(y_goal, float), float(dt), window))


def _perceived_index(ego, svs, n_perceived: int):
    return jax.vmap(lambda x, sv: perceive(x, sv, n_perceived)[2])(ego, svs)


_perceived_index_jit = jit(_perceived_index, static_argnums=2)


@in_float64
def perceived_indices(log) -> np.ndarray:
    """(K, M) int: at each step k the indices of the log.cfg.n_perceived SVs nearest to x_k,
    nearest first, -1 where there are fewer (what the planner perceives)."""
    return np.asarray(_perceived_index_jit(jnp.asarray(log.ego[:-1]), jnp.asarray(log.svs[:-1]),
                                           log.cfg.n_perceived))


def min_barrier(ego, svs, cfg: PlannerConfig):
    """Minimum barrier h between each EV state and the cfg.n_perceived SVs nearest to it
    (inf where there are none): ego (T, 5), svs (T, n, 4) -> (T,). Traceable."""

    def one(x, sv):
        perceived, mask, _ = perceive(x, sv, cfg.n_perceived)
        return jnp.min(jnp.where(mask, barrier(x, perceived, cfg.ellipse), jnp.inf), initial=jnp.inf)

    return jax.vmap(one)(ego, svs)


def trajectory_metrics(ego, inputs, svs, cfg: PlannerConfig, y_goal, admissible=None) -> dict:
    """Every metric of one episode as 0-d arrays; pure and traceable.

    ego (K+1, 5), inputs (K, 2), svs (K+1, n, 4): the episode's states and inputs; cfg: the
    config of the policy that drove (v_goal, dt, the barrier's ellipse, n_perceived); y_goal
    (K,) the lateral goal chosen at each step (m); admissible (K, B) bool whether each
    candidate passed the safety filter, for a planner (None for a policy without candidates:
    P_safe and no_safe are then NaN). Meanings as in `episode_metrics`; T_solve is not here
    (it is measured from Python).

    Contacts: a contact with SV j begins at step k when the footprints overlap at x_k but
    not at x_{k-1}; who is responsible follows `sim.responsibility` (a rear-end is the rear
    car's, a lateral contact the mover's, a close cut-in the cutter's). `contacts` and
    `ev_at_fault` count them.
    """
    speed_error = jnp.abs(ego[:, 3] - cfg.v_goal)                              # (K+1,)
    overlap = _overlaps(ego, svs)                                              # (K, n)
    fault = contacts(ego, svs, cfg.dt)
    K = inputs.shape[0]
    nan = jnp.full((), jnp.nan)
    percent = (lambda mask: 100.0 * jnp.mean(mask.astype(float))) if K else (lambda mask: nan)
    distance = jnp.min(jnp.hypot(svs[1:, :, 0] - ego[1:, None, 0], svs[1:, :, 1] - ego[1:, None, 1]),
                       axis=-1, initial=jnp.inf)
    return dict(
        e_mean=jnp.mean(speed_error), e_max=jnp.max(speed_error),
        A_mean=jnp.mean(jnp.abs(inputs[:, 0])) if K else nan,
        S_min=jnp.min(min_barrier(ego[1:], svs[1:], cfg), initial=jnp.inf),
        d_min=jnp.min(distance, initial=jnp.inf),
        collisions=jnp.sum(jnp.any(overlap, axis=-1)),
        contacts=jnp.sum(fault.begins), ev_at_fault=jnp.sum(fault.ev_at_fault),
        P_safe=nan if admissible is None else percent(jnp.all(admissible, axis=-1)),
        no_safe=nan if admissible is None else percent(~jnp.any(admissible, axis=-1)),
        L_long=ego[-1, 0] - ego[0, 0],
        P_LC=percent(~_switch_back_mask(y_goal, cfg.dt)))


def decision_arrays(info) -> dict:
    """What `trajectory_metrics` reads of a policy's info: y_goal, and admissible for a planner."""
    return dict(y_goal=info.y_goal, admissible=info.admissible if isinstance(info, Plan) else None)


_trajectory_metrics = jit(trajectory_metrics, static_argnames=("cfg",))
_min_barrier = jit(min_barrier, static_argnames=("cfg",))


@in_float64
def barrier_now(log) -> np.ndarray:
    """(K+1,) the minimum barrier h between x_k and its perceived SVs, k = 0..K (inf: none)."""
    return np.asarray(_min_barrier(jnp.asarray(log.ego), jnp.asarray(log.svs), log.cfg))


@in_float64
def episode_metrics(log) -> dict:
    """Table II metrics of one episode (SPEC §8) from its `EpisodeLog`, as plain Python numbers.

    e_mean, e_max   mean / max |v_k - v_goal| over x_0..x_K (m/s)
    S_min           min over k = 1..K of the barrier h between x_k and the n_perceived SVs
                    nearest to it (dimensionless); inf without SVs
    d_min           min over k = 1..K of the centre distance to any SV (m); inf without SVs
    collisions      number of steps k = 1..K at which the footprints overlap (int)
    P_safe          % of steps at which every candidate is admissible (NaN without candidates)
    A_mean          mean |a| over u_0..u_{K-1} (m/s^2)
    T_solve_ms      mean solve time (ms); nan if the log has none
    L_long          px_K - px_0 (m)
    P_LC            % of the K decisions that are not a switch back (`switch_backs`)
    contacts        number of contacts (overlaps that begin) with any SV (int)
    ev_at_fault     contacts the EV is responsible for (`sim.responsibility`, int)
    no_safe         % of steps at which no candidate is admissible (the fallback is used;
                    NaN without candidates)
    """
    reduced = _trajectory_metrics(jnp.asarray(log.ego), jnp.asarray(log.inputs), jnp.asarray(log.svs),
                                  log.cfg, **decision_arrays(log.info))
    solve_times = None if log.solve_times is None else np.asarray(log.solve_times, dtype=float)
    metrics = {name: float(value) for name, value in reduced.items()}
    for name in ("collisions", "contacts", "ev_at_fault"):
        metrics[name] = int(metrics[name])
    metrics["T_solve_ms"] = (1000.0 * float(np.mean(solve_times))
                             if solve_times is not None and solve_times.size else math.nan)
    return {name: metrics[name] for name in METRIC_NAMES}
