"""Decision module (SPEC §6): safety filter, normalised multi-objective evaluation, choice."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .config import PlannerConfig
from .costs import barrier
from .model import A, PY, V


class Decision(NamedTuple):
    """choice () index of the chosen candidate; admissible (B,) bool; score (B,) evaluation
    s (inf where not admissible); sub_costs (B, 4) [C_g, C_l, C_c, C_m]; min_h (B,) minimum
    barrier over the horizon; no_safe_candidate () bool."""

    choice: jax.Array
    admissible: jax.Array
    score: jax.Array
    sub_costs: jax.Array
    min_h: jax.Array
    no_safe_candidate: jax.Array


def horizon_discount(cfg: PlannerConfig):
    """d_i = 1 for i < n_c, exp(-(i - n_c) / eval_gamma) for i >= n_c; i = 0..N, (N+1,)."""
    i = jnp.arange(cfg.horizon + 1, dtype=jnp.float64)
    return jnp.where(i < cfg.n_c, 1.0, jnp.exp(-(i - cfg.n_c) / cfg.eval_gamma))


def sub_costs(xs, us, y_goal, y_prev, cfg: PlannerConfig):
    """[C_g, C_l, C_c, C_m] of one trajectory: xs (N+1, 5), us (N, 2) -> (4,)."""
    d = horizon_discount(cfg)
    c_g = jnp.sum(d[1:] * (xs[1:, V] - cfg.v_goal) ** 2)
    c_l = jnp.sum(d[1:] * (xs[1:, PY] - y_goal) ** 2)
    jerk = (us[1:, A] - us[:-1, A]) / cfg.dt
    c_c = jnp.sum(d[:-2] * jerk ** 2)
    c_m = (y_goal - y_prev) ** 2
    return jnp.stack([c_g, c_l, c_c, c_m])


def normalise(costs, admissible):
    """F = (C - C_min) / (C_max - C_min) over the admissible rows, 0 where C_max = C_min.
    costs (B, K), admissible (B,) -> (B, K)."""
    lo = jnp.min(jnp.where(admissible[:, None], costs, jnp.inf), axis=0)
    hi = jnp.max(jnp.where(admissible[:, None], costs, -jnp.inf), axis=0)
    span = hi - lo
    return jnp.where(span > 0, (costs - lo) / jnp.where(span > 0, span, 1.0), 0.0)


def decide(xs, us, y_goals, y_prev, svs_pred, mask, cfg: PlannerConfig, usable=None) -> Decision:
    """Choose among B candidate trajectories.

    xs (B, N+1, 5), us (B, N, 2), y_goals (B,), y_prev () the previous chosen goal,
    svs_pred (N+1, M, 4) predicted perceived SVs, mask (M,); usable: optional (B,) bool,
    False for a candidate whose solve failed (default all usable).
    Admissible: usable, and h(x_1, o_1) >= 0 against every perceived SV. If none is, the usable
    candidate with the largest minimum h over the horizon is chosen (any candidate if none is
    usable) and no_safe_candidate is set.
    """
    usable = jnp.ones(xs.shape[0], bool) if usable is None else usable
    h = barrier(xs[:, 1:, None, :], svs_pred[None, 1:], cfg.ellipse)     # (B, N, M)
    h = jnp.where(mask, h, jnp.inf)
    admissible = jnp.all(h[:, 0] >= 0.0, axis=-1) & usable
    min_h = jnp.min(h, axis=(1, 2), initial=jnp.inf)
    costs = jax.vmap(sub_costs, in_axes=(0, 0, 0, None, None))(xs, us, y_goals, y_prev, cfg)
    score = normalise(costs, admissible) @ jnp.asarray(cfg.eval_weights)
    score = jnp.where(admissible, score, jnp.inf)
    no_safe = ~jnp.any(admissible)
    fallback = jnp.where(jnp.any(usable), jnp.where(usable, min_h, -jnp.inf), min_h)
    choice = jnp.where(no_safe, jnp.argmax(fallback), jnp.argmin(score))
    return Decision(choice, admissible, score, costs, min_h, no_safe)


def choice_weights(score, choice, temperature):
    """The decision's argmin as a softmin, for differentiating through it (`sim.surrogate`).

    score (B,) the evaluation (inf where not admissible, `Decision.score`); choice () the
    hard choice; temperature (> 0, in the score's units: `cfg.eval_weights` sums to its
    range) -> (B,) non-negative weights summing to 1: softmax(-score / temperature) over the
    admissible candidates, the one-hot of `choice` when none is (the fallback). As the
    temperature goes to 0 the weights go to the one-hot of the argmin.
    """
    admissible = jnp.isfinite(score)
    logits = jnp.where(admissible, -jnp.where(admissible, score, 0.0) / temperature, -jnp.inf)
    soft = jax.nn.softmax(jnp.where(jnp.any(admissible), logits, 0.0))
    return jnp.where(jnp.any(admissible), soft, jax.nn.one_hot(choice, score.shape[0], dtype=soft.dtype))
