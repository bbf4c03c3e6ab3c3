"""The QP (`qp.StageQP`) by a primal-dual interior point (Mehrotra predictor-corrector) on
Riccati sweeps.

Each inequality side (a bound, or a general row of G) has a slack s >= 0 and a multiplier
lam >= 0 (soft sides also xi >= 0 with multiplier nu = rho - lam >= 0). Eliminating them
leaves, per iteration, one LQ problem whose Hessian gains G' diag(sigma) G with
sigma = 1 / (s/lam + xi/nu) (the diagonal on the boxes, C' sigma C on a stage's rows): one
Riccati factorisation, two solves (predictor, corrector). It needs no warm start and converges on every QP here, in ten to
fifteen iterations; `qp_step` uses it alone or as the fallback of the active-set method.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import riccati
from .qp import (QPSolution, StageQP, bounds, constraint_adjoint, constraint_curvature, constraint_values,
                 dual_residual, dynamics_residual, flatten, gradient_scale, split_multipliers, unflatten)


class _Sides(NamedTuple):
    """The inequalities as the method uses them, over w = G z: bound (2, n_w) lower and upper
    sides, sign (2, 1) of each side's constraint g = sign (w - bound) >= 0, has (2, n_w) a side
    exists, soft (n_w,) and has_soft (2, n_w) it is soft, rho (n_w,) its penalty (1 where
    hard), bound0 (2, n_w) the bound (0 where none), fixed_x0 (n,) the components of x_0 in
    z, grad_scale, n_compl (number of sides)."""

    bound: jax.Array
    sign: jax.Array
    has: jax.Array
    soft: jax.Array
    has_soft: jax.Array
    rho: jax.Array
    bound0: jax.Array
    fixed_x0: jax.Array
    grad_scale: jax.Array
    n_compl: jax.Array


class _State(NamedTuple):
    """An iterate, with s, lam, xi (2, n_w) over the inequalities, and its residuals (r_d,
    r_dyn, r_x0, mu), which the next iteration reuses."""

    z: jax.Array          # (n,) primal [x.ravel(), u.ravel()]
    costate: jax.Array    # (N, nx)
    s: jax.Array
    lam: jax.Array
    xi: jax.Array
    iteration: jax.Array
    residual: jax.Array
    stalled: jax.Array    # the last step produced a non-finite value and was not taken
    r_d: jax.Array        # (n,) dual residual
    r_dyn: jax.Array      # (N, nx) dynamics residual
    r_x0: jax.Array       # (nx,) initial-state residual
    mu: jax.Array         # mean complementarity


def _sides(qp: StageQP) -> _Sides:
    lower, upper, penalty = bounds(qp)
    bound = jnp.stack([lower, upper])
    has = jnp.isfinite(bound)
    soft = jnp.isfinite(penalty)
    nx = qp.q.shape[-1]
    return _Sides(bound, jnp.array([[1.0], [-1.0]], bound.dtype), has, soft, has & soft,
                  jnp.where(soft, penalty, 1.0), jnp.where(has, bound, 0.0),
                  jnp.zeros(qp.q.size + qp.r.size, bool).at[:nx].set(True), gradient_scale(qp),
                  jnp.maximum(jnp.sum(has), 1))


# The reductions below first combine the two sides (and the residuals) element-wise, so that
# each reduces one (n,) array: XLA's CPU backend fuses such a reduction with its operands,
# while it hands larger ones (vmap multiplies the size) to a library call.

def _complementarity(sd: _Sides, s, lam, xi):
    c = jnp.where(sd.has, s * lam, 0.0) + jnp.where(sd.has_soft, xi * (sd.rho - lam), 0.0)
    return jnp.sum(c[0] + c[1]) / sd.n_compl


def _primal_residual(qp: StageQP, sd: _Sides, st: _State):
    """sign (G z - bound) + xi - s over the inequality sides (2, n_w), 0 where none."""
    return jnp.where(sd.has, sd.sign * (constraint_values(qp, st.z) - sd.bound0) + st.xi - st.s, 0.0)


def _with_residuals(qp: StageQP, sd: _Sides, st: _State) -> _State:
    """st with its residuals, of which the scaled KKT residual decides termination."""
    r_d = dual_residual(qp, st.z, st.costate, st.lam)
    r_dyn, r_x0 = dynamics_residual(qp, st.z)
    mu = _complementarity(sd, st.s, st.lam, st.xi)
    r_p = _primal_residual(qp, sd, st)
    # max(primal, dual / grad_scale, mu / grad_scale), with r_x0 and r_dyn laid out like z
    dyn = jnp.pad(jnp.concatenate([r_x0, r_dyn.ravel()]), (0, r_d.size - r_dyn.size - r_x0.size))
    primal = jnp.max(jnp.maximum(jnp.abs(r_p[0]), jnp.abs(r_p[1])))
    dual = jnp.max(jnp.maximum(jnp.abs(dyn), jnp.abs(jnp.where(sd.fixed_x0, 0.0, r_d)) / sd.grad_scale))
    residual = jnp.maximum(jnp.maximum(primal, dual), mu / sd.grad_scale)
    return st._replace(residual=residual, r_d=r_d, r_dyn=r_dyn, r_x0=r_x0, mu=mu)


def _iterate(qp: StageQP, sd: _Sides, st: _State) -> _State:
    """One predictor-corrector iteration; a step that turns non-finite or, at the round-off
    floor, starts to diverge is not taken and stops the method."""
    has, has_soft, sign = sd.has, sd.has_soft, sd.sign
    nu = sd.rho - st.lam
    r_p = _primal_residual(qp, sd, st)
    # the divisions of the iteration: reciprocals of s, lam, xi, nu (1 where unused)
    used = jnp.stack([has, has, has_soft, has_soft])
    inv = 1.0 / jnp.where(used, jnp.stack([st.s, st.lam, st.xi, nu]), 1.0)
    sigma = jnp.where(has, 1.0 / (st.s * inv[1] + jnp.where(sd.soft, st.xi * inv[3], 0.0)), 0.0)
    Q_add, R_add = constraint_curvature(qp, sigma[0] + sigma[1])
    fac = riccati.factorize(qp.Q + Q_add, qp.R + R_add, qp.S, qp.A, qp.B)

    def newton(r_s, r_xi):
        """Newton step (dz, dcostate, ds, dlam, dxi) for the complementarity residuals r_s of
        s lam and r_xi of xi nu; s, xi and the multipliers eliminated."""
        e = jnp.where(has, -r_p - r_s * inv[1] + r_xi * inv[3], 0.0)
        side = constraint_adjoint(qp, sigma * e)
        lin_x, lin_u = unflatten(qp, st.r_d - side[0] + side[1])
        dx, du, dcostate = riccati.solve(fac, lin_x, lin_u, qp.A, qp.B, st.r_dyn, st.r_x0)
        dz = flatten(dx, du)
        dlam = jnp.where(has, sigma * (e - sign * constraint_values(qp, dz)), 0.0)
        ds = jnp.where(has, -(r_s + st.s * dlam) * inv[1], 0.0)
        dxi = jnp.where(has_soft, (st.xi * dlam - r_xi) * inv[3], 0.0)
        return dz, dcostate, ds, dlam, dxi

    def step_length(ds, dlam, dxi):
        """Largest alpha with s, lam, xi, nu + alpha (ds, dlam, dxi, -dlam) >= 0: one over the
        largest rate -dv / v (inf if nothing decreases)."""
        rate = [jnp.where(used[i] & (dv < 0), -dv * inv[i], 0.0)
                for i, dv in enumerate((ds, dlam, dxi, -dlam))]
        rate = jnp.maximum(jnp.maximum(rate[0], rate[1]), jnp.maximum(rate[2], rate[3]))
        return 1.0 / jnp.max(jnp.maximum(rate[0], rate[1]))

    # predictor (affine scaling): target complementarity 0
    r_s = jnp.where(has, st.s * st.lam, 0.0)
    r_xi = jnp.where(has_soft, st.xi * nu, 0.0)
    _, _, ds, dlam, dxi = newton(r_s, r_xi)
    alpha_aff = jnp.minimum(1.0, step_length(ds, dlam, dxi))
    mu_aff = _complementarity(sd, st.s + alpha_aff * ds, st.lam + alpha_aff * dlam, st.xi + alpha_aff * dxi)
    target = (mu_aff / jnp.maximum(st.mu, 1e-300)) ** 3 * st.mu
    # corrector: centring target and second-order term of the complementarity
    r_s = jnp.where(has, st.s * st.lam - target + ds * dlam, 0.0)
    r_xi = jnp.where(has_soft, st.xi * nu - target - dxi * dlam, 0.0)
    dz, dcost, ds, dlam, dxi = newton(r_s, r_xi)
    alpha = jnp.minimum(1.0, 0.995 * step_length(ds, dlam, dxi))
    new = _with_residuals(qp, sd, st._replace(
        z=st.z + alpha * dz, costate=st.costate + alpha * dcost, s=st.s + alpha * ds,
        lam=st.lam + alpha * dlam, xi=st.xi + alpha * dxi, iteration=st.iteration + 1))
    accept = jnp.isfinite(new.residual) & ~((new.residual > 2.0 * st.residual) & (st.residual < 1e-5))
    return jax.tree.map(lambda a, b: jnp.where(accept, a, b), new, st._replace(
        iteration=new.iteration, stalled=True, r_d=new.r_d, r_dyn=new.r_dyn, r_x0=new.r_x0, mu=new.mu))


def solve(qp: StageQP, max_iter: int = 40, tol: float = 1e-10, active=True,
          active_set_multipliers: bool = False, violated_at_penalty: bool = False) -> QPSolution:
    """Solve the QP to tolerance `tol` on the scaled KKT residual, in at most `max_iter`
    iterations, from a zero primal (its initial state x_init). active: a traced bool;
    where False no iteration runs (for `batching.when_any`, under which the lanes that do not
    need the method must stop at once).

    active_set_multipliers: an interior point's bound multipliers are small but nonzero off
    the bounds; with True they are zeroed where z lies more than 1e-6 (1 + max |bound|) inside
    a side, so that their nonzero entries name the active set (the warm start of an active-set
    solve, `qp_step`'s fallback). violated_at_penalty (with active_set_multipliers): a soft
    side that z violates by more than that gets the penalty itself, which `active_set` reads
    as violated; the interior point's multiplier there only approaches it (from below), which
    `active_set` would read as active."""
    sd = _sides(qp)
    nx = qp.q.shape[-1]
    z0 = jnp.zeros(qp.q.size + qp.r.size, qp.q.dtype).at[:nx].set(qp.x_init)
    g0 = sd.sign * (constraint_values(qp, z0) - sd.bound0)
    has, has_soft = sd.has, sd.has_soft
    state = _with_residuals(qp, sd, _State(
        z0, jnp.zeros_like(qp.b), s=jnp.where(has, jnp.maximum(g0, 1.0), 1.0),
        lam=jnp.where(has, jnp.minimum(1.0, 0.5 * sd.rho), 0.0), xi=jnp.where(has_soft, 1.0, 0.0),
        iteration=jnp.array(0), residual=jnp.array(jnp.inf, qp.q.dtype), stalled=jnp.array(False),
        r_d=jnp.zeros_like(z0), r_dyn=jnp.zeros_like(qp.b), r_x0=jnp.zeros_like(qp.x_init),
        mu=jnp.array(0.0, qp.q.dtype)))
    state = jax.lax.while_loop(
        lambda st: (st.iteration < max_iter) & (st.residual > tol) & ~st.stalled & jnp.asarray(active, bool),
        lambda st: _iterate(qp, sd, st), state)
    x, u = unflatten(qp, state.z)
    lam = jnp.where(has, state.lam, 0.0)
    if active_set_multipliers:
        near = 1e-6 * (1.0 + jnp.maximum(jnp.abs(sd.bound0[0]), jnp.abs(sd.bound0[1])))    # (n_w,)
        inside = sd.sign * (constraint_values(qp, state.z) - sd.bound0)      # (2, n_w), >= 0 within
        lam = jnp.where(inside <= near, lam, 0.0)
        if violated_at_penalty:
            lam = jnp.where(sd.has_soft & (inside < -near), sd.rho, lam)
    return QPSolution(x, u, state.costate, split_multipliers(qp, lam[1] - lam[0]),
                      jnp.sum(jnp.where(has_soft, state.xi, 0.0)), state.iteration,
                      state.residual <= tol, state.residual)
