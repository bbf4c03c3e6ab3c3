"""Gradients of a solve by implicit differentiation of its KKT conditions, not through its
iterations.

`solve` is `sqp.solve` with a `jax.custom_vjp`: the cotangents of the solution (x, u) and of its
cost flow to the OCP's data (`OCPParams`: x0, the predicted SVs, y_goal, v_ref, the separation
SVs) and to the configuration's numeric fields given as `values` (`PlannerConfig.tunable`,
`PlannerConfig.with_values`). The planner's candidate solves and `solve_ocp` go through it, so
`jax.grad` of anything computed from them works (reverse mode: `jax.grad`, `jax.vjp`,
`jax.jacrev`; a `custom_vjp` has no forward mode).

At a KKT point z* = (x*, u*) (x_0 = x0 substituted) with the dynamics multipliers lam, the
active inequalities a(z; theta) = 0 (active bounds z_i = bound_i(theta), active separation
rows g(x_k, o_k(theta)) = 0) and their multipliers nu, the KKT residual

    r(z, lam, nu; theta) = [grad_z L, dynamics defects, a],   L = J + lam' (F(x_k, u_k) - x_{k+1}) + nu' a,

vanishes. With the active set fixed (strict complementarity: no constraint changes between
active and inactive), the implicit function theorem gives dz/dtheta = -K^-1 dr/dtheta, K the
(symmetric) KKT matrix. A vector-Jacobian product therefore needs one solve with K: the
equality-constrained LQ problem

    minimise 1/2 d' H d - zbar' d   s.t.   linearised dynamics (d x_0 = 0),  G_act d = 0,

with H the exact Hessian of the Lagrangian (the Gauss-Newton one of the SQP would give the
sensitivity of another problem), block-diagonal over the stages and obtained from seven
Hessian-vector products. It is solved by `riccati.factorize` once and a few multiplier
iterations on the active rows (augmented Lagrangian with weight sigma, each one more
`riccati.solve`). Its solution (d, pi, mu) gives

    thetabar = -grad_theta [ <grad_z L, d> + pi' defects + mu' a ]   at z*,

and the cost's cotangent adds costbar * grad_theta L (the envelope theorem).

Where the solve stopped at its iteration cap (the planner's real-time mode), the same formula is
evaluated at the last iterate: it is the sensitivity of the KKT point the iterate
approximates, exact up to the size of its KKT residual, not the derivative of the capped
iteration map (which would also depend on the warm start). Degenerate points (an active
constraint with a zero multiplier, a soft constraint exactly at its penalty) have no
derivative; there the formula picks the side the multipliers name. A failed solve (status
FAILED) passes no gradient (zeros).
"""

from __future__ import annotations

from functools import partial
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from . import riccati, sqp
from .config import PlannerConfig, SolverOptions
from .costs import OCPParams, objective
from .model import NU, NX
from .qp import (StageVectors, constraint_adjoint, constraint_curvature, constraint_values, flat_multipliers,
                 flatten, has_rows, split_multipliers, unflatten)
from .separation import separation

# the multiplier iterations of the adjoint's active rows, and their weight relative to the
# Hessian's largest diagonal entry: each iteration shrinks the rows' residual by about the
# ratio of the curvature to sigma
REFINEMENTS = 4
SIGMA_SCALE = 1e3
# a soft inequality whose multiplier has reached this share of its penalty is violated, not active
VIOLATED = 1.0 - 1e-6


def solve(params: OCPParams, x_init, u_init, cfg: PlannerConfig, opts: SolverOptions,
          multipliers: StageVectors | None = None, values: Mapping | None = None) -> sqp.SQPResult:
    """`sqp.solve(params, x_init, u_init, cfg.with_values(values), opts, multipliers)`,
    differentiable (reverse mode) in params and values by the implicit function theorem.

    values: optional {name: scalar} of `PlannerConfig` fields in `TUNABLE` to take as
    differentiable inputs (default none: cfg's own numbers, no gradient to the config).
    The cotangents of x, u and cost are used; the other outputs (status, multipliers, ...)
    are treated as constants."""
    values = {} if values is None else dict(values)
    cfg.with_values(values)                                  # the names are checked here
    values = {k: jnp.asarray(v, jnp.float64) for k, v in values.items()}
    if multipliers is None:
        multipliers = sqp.cold_multipliers(params, cfg)
    return _solve(cfg, opts, values, params, x_init, u_init, multipliers)


@partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _solve(cfg, opts, values, params, x_init, u_init, multipliers):
    return sqp.solve(params, x_init, u_init, cfg.with_values(values), opts, multipliers)


def _solve_fwd(cfg, opts, values, params, x_init, u_init, multipliers):
    result = _solve(cfg, opts, values, params, x_init, u_init, multipliers)
    return result, (values, params, result, x_init, u_init, multipliers)


def _solve_bwd(cfg, opts, residuals, cotangent: sqp.SQPResult):
    values, params, result, x_init, u_init, multipliers = residuals
    theta = (values, params)
    z_tail = (result.x[1:], result.u)
    cost = lambda z, theta: _objective(z, theta, cfg)
    # the cost's cotangent by the chain rule: its gradient in z joins the solution's cotangent
    cost_z = jax.grad(cost)(z_tail, theta)
    z_bar = (cotangent.x[1:] + cotangent.cost * cost_z[0], cotangent.u + cotangent.cost * cost_z[1])
    d, pi, mu = _adjoint(z_tail, theta, result, cfg, opts, z_bar)

    def weighted_residual(theta):
        dL = jax.jvp(lambda z: _lagrangian(z, theta, result, cfg), (z_tail,), (d,))[1]
        return (cotangent.cost * cost(z_tail, theta) + jnp.sum(cotangent.x[0] * theta[1].x0)
                - dL - _constraint_terms(z_tail, theta, result, cfg, pi, mu))

    bar = jax.grad(weighted_residual, allow_int=True)(theta)
    # a failed solve (non-finite data or iterate) has no KKT point: no gradient, never NaN
    solved = result.status != sqp.FAILED
    theta_bar = jax.tree.map(lambda p, b: _cotangent(p, b, solved), theta, bar)
    # the initial guess and warm start do not move a KKT point
    return (*theta_bar, *jax.tree.map(_cotangent, (x_init, u_init, multipliers)))


_solve.defvjp(_solve_fwd, _solve_bwd)


def _cotangent(primal, bar=None, keep=True):
    """The cotangent of one primal leaf: bar where keep (a traced bool) and zeros elsewhere,
    zeros if bar is None; float0 zeros where the primal is boolean or integer."""
    primal = jnp.asarray(primal)
    if not jnp.issubdtype(primal.dtype, jnp.inexact):
        return np.zeros(primal.shape, jax.dtypes.float0)
    return jnp.zeros_like(primal) if bar is None else jnp.where(keep, bar, jnp.zeros_like(bar))


def _states(z_tail, params: OCPParams):
    """(xs (N+1, 5), us (N, 2)) from z_tail = (x_1..x_N, u) and x_0 = params.x0."""
    xs_tail, us = z_tail
    return jnp.concatenate([params.x0[None], xs_tail]), us


def _active(result: sqp.SQPResult, opts: SolverOptions) -> StageVectors:
    """Which inequalities the multipliers name active, and not violated (soft ones at their
    penalty): bool x (N+1, 5), u (N, 2), c (N+1, M) or None; none at stage 0 (x_0 is fixed)."""
    y = result.multipliers
    x = (y.x != 0.0) & (jnp.abs(y.x) < VIOLATED * opts.bound_penalty)
    c = None if y.c is None else (y.c != 0.0) & (jnp.abs(y.c) < VIOLATED * opts.separation_penalty)
    return StageVectors(x.at[0].set(False), y.u != 0.0, None if c is None else c.at[0].set(False))


def _inequalities(xs, us, params: OCPParams, cfg, y: StageVectors) -> StageVectors:
    """a = w - bound of every inequality the multipliers y name (0 where y = 0): the bound is
    the upper one where y > 0, the lower where y < 0; a separation row's a is g (g >= 0, y <= 0).
    x (N+1, 5) (0 at x_0), u (N, 2), c (N+1, M) or None."""
    bd = sqp.Bounds.of(cfg)

    def boxes(z, y, lo, hi):
        bound = jnp.where(y > 0.0, hi, lo)
        return jnp.where(y != 0.0, z - jnp.where(jnp.isfinite(bound), bound, 0.0), 0.0)

    a_x = boxes(xs, y.x, bd.x_lo, bd.x_hi).at[0].set(0.0)
    a_u = boxes(us, y.u, bd.u_lo, bd.u_hi)
    if not sqp.has_separation(params):
        return StageVectors(a_x, a_u)
    sep = params.separation
    g = separation(xs[:, None, :], sep.svs, sep.side[None, :], cfg)
    return StageVectors(a_x, a_u, jnp.where(sep.mask[None, :] & (y.c != 0.0), g, 0.0).at[0].set(0.0))


def _pair(m: StageVectors, a: StageVectors):
    """sum m_i a_i over every inequality."""
    return sum(jnp.sum(mi * ai) for mi, ai in zip(m, a) if ai is not None)


def _objective(z_tail, theta, cfg):
    values, params = theta
    xs, us = _states(z_tail, params)
    return objective(xs, us, params, cfg.with_values(values))


def _lagrangian(z_tail, theta, result: sqp.SQPResult, cfg):
    """L(z; theta) = J + costate' defects + y' a at the solver's multipliers (violated soft
    inequalities enter as their exact-penalty cost y' a, y = +-penalty), x_0 = params.x0."""
    values, params = theta
    cfg = cfg.with_values(values)
    xs, us = _states(z_tail, params)
    y = result.multipliers
    return (objective(xs, us, params, cfg) + jnp.sum(result.costate * sqp.defects(xs, us, cfg.dt))
            + _pair(y, _inequalities(xs, us, params, cfg, y)))


def _constraint_terms(z_tail, theta, result: sqp.SQPResult, cfg, pi, mu: StageVectors):
    """pi' defects + mu' a over the active inequalities (mu is zero elsewhere)."""
    values, params = theta
    cfg = cfg.with_values(values)
    xs, us = _states(z_tail, params)
    return (jnp.sum(pi * sqp.defects(xs, us, cfg.dt))
            + _pair(mu, _inequalities(xs, us, params, cfg, result.multipliers)))


def _stage_hessians(z_tail, theta, result: sqp.SQPResult, cfg):
    """The exact Hessian of the Lagrangian in z = (x_1..x_N, u), which is block-diagonal over
    the stages (x_k couples only with u_k), from 7 Hessian-vector products whose seeds perturb
    one component at every stage at once: Q (N+1, 5, 5) (zero at the fixed x_0), R (N, 2, 2),
    S (N, 2, 5) (d2L / du_k dx_k)."""
    grad = jax.grad(lambda z: _lagrangian(z, theta, result, cfg))
    xs_tail, us = z_tail
    seeds = jnp.eye(NX + NU, dtype=us.dtype)
    hvp = lambda e: jax.jvp(grad, (z_tail,), ((jnp.broadcast_to(e[:NX], xs_tail.shape),
                                               jnp.broadcast_to(e[NX:], us.shape)),))[1]
    hx, hu = jax.vmap(hvp)(seeds)                            # (7, N, 5), (7, N, 2): column e
    Q = jnp.concatenate([jnp.zeros((1, NX, NX), us.dtype), jnp.moveaxis(hx[:NX], 0, -1)])
    S = jnp.moveaxis(hu[:NX], 0, -1).at[0].set(0.0)        # u_0 against the fixed x_0
    R = jnp.moveaxis(hu[NX:], 0, -1)
    sym = lambda M: 0.5 * (M + jnp.swapaxes(M, -1, -2))
    return sym(Q), sym(R), S


def _adjoint(z_tail, theta, result: sqp.SQPResult, cfg, opts, z_bar):
    """(d, pi, mu) of the adjoint LQ problem of the module docstring: d = (x_1..x_N, u)
    like z_tail, pi (N, 5) its dynamics multipliers, mu (StageVectors) those of the active
    inequalities."""
    values, params = theta
    cfg_v = cfg.with_values(values)
    xs, us = _states(z_tail, params)
    _, sub = sqp.linearise(xs, us, params, cfg_v, opts, sqp.Bounds.of(cfg_v))   # A, B and the rows C at z*
    Q, R, S = _stage_hessians(z_tail, theta, result, cfg)
    flat_active = flat_multipliers(sub, _active(result, opts))
    curvature = jnp.maximum(jnp.max(jnp.abs(jnp.diagonal(Q, axis1=-2, axis2=-1))),
                            jnp.max(jnp.abs(jnp.diagonal(R, axis1=-2, axis2=-1))))
    sigma = SIGMA_SCALE * jnp.maximum(curvature, 1.0)
    # each row's weight in units of its gradient's length (a box's is 1)
    norms = flat_multipliers(sub, StageVectors(jnp.ones_like(xs), jnp.ones_like(us),
                                               jnp.sum(sub.C ** 2, axis=-1) if has_rows(sub) else None))
    weight = jnp.where(flat_active, sigma / jnp.maximum(norms, 1e-12), 0.0)
    Q_add, R_add = constraint_curvature(sub, weight)
    fac = riccati.factorize(Q + Q_add, R + R_add, S, sub.A, sub.B)
    rhs_x = jnp.concatenate([jnp.zeros((1, NX), us.dtype), -z_bar[0]])
    zero_b, zero_x0 = jnp.zeros_like(sub.b), jnp.zeros_like(sub.x_init)

    def refine(_, carry):
        lam, _ = carry
        lx, lu = unflatten(sub, constraint_adjoint(sub, lam))
        dx, du, pi = riccati.solve(fac, rhs_x + lx, -z_bar[1] + lu, sub.A, sub.B, zero_b, zero_x0)
        lam = lam + weight * constraint_values(sub, flatten(dx, du))
        return lam, (dx, du, pi)

    lam0 = jnp.zeros_like(weight)
    init = (jnp.zeros_like(xs), jnp.zeros_like(us), jnp.zeros_like(sub.b))
    lam, (dx, du, pi) = jax.lax.fori_loop(0, REFINEMENTS, refine, (lam0, init))
    return (dx[1:], du), pi, split_multipliers(sub, lam)

