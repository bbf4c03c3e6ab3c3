"""The QP (`qp.StageQP`) by a primal-dual active-set method, warm-started from inequality
multipliers.

Every inequality bounds a component w_i of w = G z (a bound on z, or a general row C_k x_k),
so the KKT conditions are, per bounded w_i with multiplier y_i (y = lam_upper - lam_lower;
stationarity H z + g + G'y + dynamics = 0):
    lower < w_i < upper          =>  y_i = 0                         (free)
    w_i = upper (lower)          =>  0 <= y_i (-y_i) <= rho          (active)
    w_i > upper (< lower)        =>  y_i = rho (-rho)                (violated: soft ones only)
Each iteration solves the LQ problem that imposes a guess of these sets, and updates the
guess by the primal-dual active-set rule: an active side stays while its multiplier has the
right sign and becomes violated once it reaches rho, a violated side stays while z is beyond
the bound, a free component becomes active where w is beyond a bound. A violated side adds
its linear cost +-rho w_i; an active one the augmented-Lagrangian term
    sigma/2 (w_i - bound_i)^2 + y_i (w_i - bound_i)        (y_i: the current estimate),
whose minimiser satisfies w_i = bound_i + (y_i,new - y_i)/sigma: the bound, to round-off
once the multiplier estimate has settled (sigma is large against the problem's curvature).
On a general row the term adds sigma c c' to its stage's Hessian (`qp.constraint_curvature`).
One iteration is one Riccati sweep pair (`riccati.solve_lq`).

Warm-started from the multipliers of a similar QP (the previous SQP iteration's, or the
previous control step's shifted), whose nonzero entries name the sets, this takes one or two
iterations. From nothing, it adds the violated bounds a few at a time (state bounds only
where their violation peaks along the horizon, since activating whole arcs of several
states at once over-determines the LQ problem). The method is not guaranteed to converge
(the sets can cycle or wander): it reports whether it converged within `max_iter` iterations, and
`qp_step` decides what happens to a QP it has not solved (the interior-point fallback).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import riccati
from .qp import (QPSolution, StageQP, StageVectors, bounds, constraint_adjoint, constraint_curvature,
                 constraint_values, flat_multipliers, flatten, gradient_scale, has_rows, split_multipliers, unflatten)


class _Sets(NamedTuple):
    """Flat bool (n_w,) each: which inequality sides are active (w at the bound) or violated
    (soft ones only: w beyond the bound at the linear cost rho)."""

    act_up: jax.Array
    act_lo: jax.Array
    vio_up: jax.Array
    vio_lo: jax.Array


class _Bounds(NamedTuple):
    """Flat (n_w,): has_lo, has_up whether a side exists; lower0, upper0 the bounds (0 where
    none); rho the penalty (+inf: hard); rho0 the penalty (0 where hard)."""

    has_lo: jax.Array
    has_up: jax.Array
    lower0: jax.Array
    upper0: jax.Array
    rho: jax.Array
    rho0: jax.Array


class _State(NamedTuple):
    z: jax.Array          # (n,) primal [x.ravel(), u.ravel()]
    y: jax.Array          # (n_w,) inequality multipliers, lam_upper - lam_lower
    costate: jax.Array    # (N, nx)
    sets: _Sets           # the sets the next iteration solves for
    iteration: jax.Array
    residual: jax.Array


def _flat_bounds(qp: StageQP) -> _Bounds:
    lower, upper, rho = bounds(qp)
    has_lo, has_up = jnp.isfinite(lower), jnp.isfinite(upper)
    return _Bounds(has_lo, has_up, jnp.where(has_lo, lower, 0.0), jnp.where(has_up, upper, 0.0),
                   rho, jnp.where(jnp.isfinite(rho), rho, 0.0))


def _peaks(qp: StageQP, violation):
    """Flat bool (n_w,): True for every input and for a state component or general row whose
    violation is not smaller than at the neighbouring stages (its local maxima along the
    horizon)."""

    def along_horizon(v):
        pad = jnp.full_like(v[:1], -jnp.inf)
        return (v >= jnp.concatenate([pad, v[:-1]])) & (v >= jnp.concatenate([v[1:], pad]))

    v = split_multipliers(qp, violation)
    peaks = flatten(along_horizon(v.x), jnp.ones_like(v.u, bool))
    return jnp.concatenate([peaks, along_horizon(v.c).ravel()]) if has_rows(qp) else peaks


def _outside(bd: _Bounds, z):
    """How far each component of w (here z) lies beyond its bounds (0 within them), (n_w,)."""
    return jnp.maximum(jnp.maximum(jnp.where(bd.has_up, z - bd.upper0, 0.0),
                                   jnp.where(bd.has_lo, bd.lower0 - z, 0.0)), 0.0)


def _initial_sets(bd: _Bounds, y) -> _Sets:
    """The sets of a warm start: a side is active where its multiplier is nonzero, violated
    where it has reached rho."""
    vio_up, vio_lo = bd.has_up & (y >= bd.rho), bd.has_lo & (-y >= bd.rho)
    return _Sets(bd.has_up & (y > 0.0) & ~vio_up, bd.has_lo & (y < 0.0) & ~vio_lo, vio_up, vio_lo)


def _next_sets(qp: StageQP, bd: _Bounds, z, y, s: _Sets) -> _Sets:
    """The primal-dual active-set rule of the module docstring."""
    free = ~(s.act_up | s.act_lo | s.vio_up | s.vio_lo)
    enter_up = free & bd.has_up & (z > bd.upper0) & _peaks(qp, z - bd.upper0)
    enter_lo = free & bd.has_lo & (z < bd.lower0) & _peaks(qp, bd.lower0 - z)
    vio_up = (s.act_up & (y >= bd.rho)) | (s.vio_up & (z > bd.upper0))
    vio_lo = (s.act_lo & (-y >= bd.rho)) | (s.vio_lo & (z < bd.lower0))
    act_up = ((s.act_up & (y >= 0.0)) | (s.vio_up & (z <= bd.upper0)) | enter_up) & ~vio_up
    act_lo = ((s.act_lo & (y <= 0.0)) | (s.vio_lo & (z >= bd.lower0)) | enter_lo) & ~vio_lo
    return _Sets(act_up, act_lo, vio_up, vio_lo)


def _residual(bd: _Bounds, z, y, s: _Sets, grad_scale):
    """Scaled KKT residual of (z, y) for the sets s: bounds of active and free sides, signs
    and sizes of multipliers (stationarity and dynamics hold by construction)."""
    act_up, act_lo, vio_up, vio_lo = s
    free = ~(act_up | act_lo | vio_up | vio_lo)
    primal = (jnp.where(act_up, jnp.abs(z - bd.upper0), 0.0) + jnp.where(act_lo, jnp.abs(z - bd.lower0), 0.0)
              + jnp.where(free, _outside(bd, z), 0.0)
              + jnp.where(vio_up, jnp.maximum(bd.upper0 - z, 0.0), 0.0)
              + jnp.where(vio_lo, jnp.maximum(z - bd.lower0, 0.0), 0.0))
    dual = (jnp.where(act_up, jnp.maximum(-y, 0.0) + jnp.maximum(y - bd.rho, 0.0), 0.0)
            + jnp.where(act_lo, jnp.maximum(y, 0.0) + jnp.maximum(-y - bd.rho, 0.0), 0.0))
    return jnp.max(jnp.maximum(primal, dual / grad_scale))


def _iterate(qp: StageQP, bd: _Bounds, sigma, grad_scale, st: _State) -> _State:
    """Solve the LQ problem of the current sets (one Riccati sweep pair), update the sets."""
    s = st.sets
    active = s.act_up | s.act_lo
    bound = jnp.where(s.act_up, bd.upper0, bd.lower0)
    weight = jnp.where(active, sigma, 0.0)
    violated = jnp.where(s.vio_up, bd.rho0, 0.0) - jnp.where(s.vio_lo, bd.rho0, 0.0)   # its y
    linear = jnp.where(active, st.y - sigma * bound, 0.0) + violated
    Q_add, R_add = constraint_curvature(qp, weight)
    l_x, l_u = unflatten(qp, constraint_adjoint(qp, linear))
    x, u, costate = riccati.solve_lq(qp.Q + Q_add, qp.q + l_x, qp.R + R_add, qp.r + l_u,
                                     qp.S, qp.A, qp.B, qp.b, qp.x_init)
    z = flatten(x, u)
    w = constraint_values(qp, z)
    y = jnp.where(active, sigma * (w - bound) + st.y, 0.0) + violated
    res = _residual(bd, w, y, s, grad_scale)
    res = jnp.where(jnp.isfinite(res), res, jnp.inf)
    return _State(z, y, costate, _next_sets(qp, bd, w, y, s), st.iteration + 1, res)


def solve(qp: StageQP, y_init: StageVectors | None = None, max_iter: int = 12, tol: float = 1e-10,
          sigma_scale: float = 1e4) -> QPSolution:
    """Solve the QP to `tol` on the scaled KKT residual (as `interior_point` measures it), in
    at most `max_iter` iterations; `converged` says whether it did.

    y_init: optional inequality multipliers to start from (`QPSolution.multipliers` of a similar
    QP, e.g. the previous SQP iteration's); default zero. sigma_scale: the augmented-Lagrangian
    weight sigma relative to the largest diagonal entry of the Hessian.
    """
    nx = qp.q.shape[-1]
    bd = _flat_bounds(qp)
    curvature = jnp.maximum(jnp.max(jnp.abs(jnp.diagonal(qp.Q, axis1=-2, axis2=-1))),
                            jnp.max(jnp.abs(jnp.diagonal(qp.R, axis1=-2, axis2=-1))))
    sigma = sigma_scale * jnp.maximum(curvature, 1.0)
    grad_scale = gradient_scale(qp)
    n_w = bd.rho.shape[0]
    y0 = (jnp.zeros((n_w,), qp.q.dtype) if y_init is None
          else jnp.where(bd.has_lo | bd.has_up, flat_multipliers(qp, y_init), 0.0)).at[:nx].set(0.0)
    z0 = jnp.zeros((qp.q.size + qp.r.size,), qp.q.dtype).at[:nx].set(qp.x_init)
    start = _State(z0, y0, jnp.zeros_like(qp.b), _initial_sets(bd, y0), jnp.array(0),
                   jnp.array(jnp.inf, qp.q.dtype))
    st = jax.lax.while_loop(lambda st: (st.iteration < max_iter) & (st.residual > tol),
                            lambda st: _iterate(qp, bd, sigma, grad_scale, st), start)
    x, u = unflatten(qp, st.z)
    return QPSolution(x, u, st.costate, split_multipliers(qp, st.y),
                      jnp.sum(jnp.where(jnp.isfinite(bd.rho), _outside(bd, constraint_values(qp, st.z)), 0.0)),
                      st.iteration, st.residual <= tol, st.residual)
