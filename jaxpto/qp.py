"""Box-constrained QP with optimal-control structure, solved by a primal-dual interior point.

    minimise   LQ objective of `riccati` (stage Hessians Q, R, S; gradients q, r)
    subject to x_{k+1} = A_k x_k + B_k u_k + b_k,  x_0 = x_init,
               x_lower <= x <= x_upper,  u_lower <= u <= u_upper   (component-wise; +-inf: none)

Bounds are hard, or soft with an exact L1 penalty: a bound with finite `penalty` rho may be
violated by xi >= 0 at cost rho * xi (then the QP is always feasible; rho larger than the
bound's multiplier gives the hard solution). The bounds on x_0 are ignored (x_0 is fixed).

Method: Mehrotra predictor-corrector. Each bound side has a slack s >= 0 and a multiplier
lam >= 0 (soft sides also xi >= 0 with multiplier nu = rho - lam >= 0). Eliminating them
leaves, per iteration, one LQ problem whose Hessian gains the diagonal
sigma = 1 / (s/lam + xi/nu): one Riccati factorisation, two solves (predictor, corrector).
This module knows nothing about cars.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import riccati
from .batching import when_any
from .riccati import _mv, _t


class BoxQP(NamedTuple):
    """One QP (vmap adds a leading batch axis). N stages, nx states, nu inputs.

    Q (N+1, nx, nx), q (N+1, nx), R (N, nu, nu), r (N, nu), S (N, nu, nx),
    A (N, nx, nx), B (N, nx, nu), b (N, nx), x_init (nx,),
    x_lower, x_upper, x_penalty (N+1, nx); u_lower, u_upper, u_penalty (N, nu).
    Penalties are +inf for hard bounds.
    """

    Q: jax.Array
    q: jax.Array
    R: jax.Array
    r: jax.Array
    S: jax.Array
    A: jax.Array
    B: jax.Array
    b: jax.Array
    x_init: jax.Array
    x_lower: jax.Array
    x_upper: jax.Array
    x_penalty: jax.Array
    u_lower: jax.Array
    u_upper: jax.Array
    u_penalty: jax.Array


class QPSolution(NamedTuple):
    """x (N+1, nx), u (N, nu); costate (N, nx) multipliers of the dynamics; lam_lower,
    lam_upper: bound multipliers, flat (n,) over [x.ravel(), u.ravel()]; violation: total
    soft-bound violation sum(xi); iterations; converged (bool); residual: final scaled KKT
    residual."""

    x: jax.Array
    u: jax.Array
    costate: jax.Array
    lam_lower: jax.Array
    lam_upper: jax.Array
    violation: jax.Array
    iterations: jax.Array
    converged: jax.Array
    residual: jax.Array


class _State(NamedTuple):
    """IPM iterate. Every bound side (0: lower, 1: upper) has a slack s >= 0 and a multiplier
    lam >= 0, soft ones also xi >= 0: s, lam, xi (2, n) over the flat primal. The residuals of
    the iterate (r_d, r_dyn, r_x0, mu) are carried to the next iteration."""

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


def _split(qp: BoxQP, z):
    n_x = qp.q.size
    return z[:n_x].reshape(qp.q.shape), z[n_x:].reshape(qp.r.shape)


def _flat(x, u):
    return jnp.concatenate([x.ravel(), u.ravel()])


def _dual_residual(qp: BoxQP, z, costate, lam):
    """Gradient of the Lagrangian, flat (n,); its x_0 part is unused (x_0 is fixed)."""
    x, u = _split(qp, z)
    zero = jnp.zeros_like(costate[:1])
    gx = (_mv(qp.Q, x) + qp.q + jnp.concatenate([_mv(_t(qp.S), u) + _mv(_t(qp.A), costate), zero])
          - jnp.concatenate([zero, costate]))
    gu = _mv(qp.R, u) + _mv(qp.S, x[:-1]) + qp.r + _mv(_t(qp.B), costate)
    return _flat(gx, gu) - lam[0] + lam[1]


def _dynamics_residual(qp: BoxQP, z):
    x, u = _split(qp, z)
    return _mv(qp.A, x[:-1]) + _mv(qp.B, u) + qp.b - x[1:], qp.x_init - x[0]


def bounds(qp: BoxQP):
    """The bounds flat over z = [x.ravel(), u.ravel()]: (lower (n,), upper (n,), penalty (n,)),
    those of x_0 removed (x_0 is fixed); +-inf: no bound, penalty +inf: a hard bound."""
    return (_flat(qp.x_lower.at[0].set(-jnp.inf), qp.u_lower),
            _flat(qp.x_upper.at[0].set(jnp.inf), qp.u_upper),
            _flat(qp.x_penalty, qp.u_penalty))


def gradient_scale(qp: BoxQP):
    """1 + the largest gradient entry: the scale of the dual residuals and complementarity."""
    return 1.0 + jnp.maximum(jnp.max(jnp.abs(qp.q)), jnp.max(jnp.abs(qp.r)))


def solve(qp: BoxQP, max_iter: int = 40, tol: float = 1e-10, z_init=None, skip=False) -> QPSolution:
    """Solve the QP to tolerance `tol` on the scaled KKT residual (at most `max_iter` IPM
    iterations). z_init: optional flat initial primal (default: zero). skip: a traced bool,
    for a caller that may already have the solution: where True nothing is computed and the
    result is all zeros (not converged). Under vmap the method then runs only if some lane
    needs it (`batching.when_any`), and its loop only until those lanes have converged."""
    z0 = jnp.zeros(qp.q.size + qp.r.size, qp.q.dtype) if z_init is None else z_init
    if skip is False:
        return _solve(qp, z0, False, max_iter, tol)
    return when_any(~jnp.asarray(skip), partial(_solve, max_iter=max_iter, tol=tol), qp, z0, skip)


def _solve(qp: BoxQP, z0, skip, max_iter: int, tol: float) -> QPSolution:
    nx = qp.q.shape[-1]
    lower, upper, penalty = bounds(qp)
    bound = jnp.stack([lower, upper])
    sign = jnp.array([[1.0], [-1.0]], bound.dtype)    # bound constraint g = sign (z - bound) >= 0
    has = jnp.isfinite(bound)                           # (2, n)
    soft = jnp.isfinite(penalty)
    has_soft = has & soft
    rho = jnp.where(soft, penalty, 1.0)
    bound0 = jnp.where(has, bound, 0.0)
    fixed_x0 = jnp.zeros_like(penalty, bool).at[:nx].set(True)

    grad_scale = gradient_scale(qp)
    n_compl = jnp.maximum(jnp.sum(has), 1)

    # The reductions below first combine the two sides (and the residuals) element-wise, so
    # that each reduces one (n,) array: XLA's CPU backend fuses such a reduction with its
    # operands, while it hands larger ones (vmap multiplies the size) to a library call.

    def complementarity(s, lam, xi):
        c = jnp.where(has, s * lam, 0.0) + jnp.where(has_soft, xi * (rho - lam), 0.0)
        return jnp.sum(c[0] + c[1]) / n_compl

    def with_residuals(st):
        """st with its residuals, of which the scaled KKT residual decides termination."""
        r_d = _dual_residual(qp, st.z, st.costate, st.lam)
        r_dyn, r_x0 = _dynamics_residual(qp, st.z)
        mu = complementarity(st.s, st.lam, st.xi)
        r_p = jnp.where(has, sign * (st.z - bound0) + st.xi - st.s, 0.0)
        # max(primal, dual / grad_scale, mu / grad_scale), with r_x0 and r_dyn laid out like z
        dyn = jnp.pad(jnp.concatenate([r_x0, r_dyn.ravel()]), (0, r_d.size - r_dyn.size - r_x0.size))
        err = jnp.maximum(jnp.maximum(jnp.abs(r_p[0]), jnp.abs(r_p[1])),
                          jnp.maximum(jnp.abs(dyn), jnp.abs(jnp.where(fixed_x0, 0.0, r_d)) / grad_scale))
        residual = jnp.maximum(jnp.max(err), mu / grad_scale)
        return st._replace(residual=residual, r_d=r_d, r_dyn=r_dyn, r_x0=r_x0, mu=mu)

    def iterate(st):
        nu = rho - st.lam
        r_p = jnp.where(has, sign * (st.z - bound0) + st.xi - st.s, 0.0)
        # the divisions of the iteration: reciprocals of s, lam, xi, nu (1 where unused)
        used = jnp.stack([has, has, has_soft, has_soft])
        inv = 1.0 / jnp.where(used, jnp.stack([st.s, st.lam, st.xi, nu]), 1.0)
        sigma = jnp.where(has, 1.0 / (st.s * inv[1] + jnp.where(soft, st.xi * inv[3], 0.0)), 0.0)
        sigma_x, sigma_u = _split(qp, sigma[0] + sigma[1])
        eye_x = jnp.eye(nx, dtype=qp.Q.dtype)
        eye_u = jnp.eye(qp.R.shape[-1], dtype=qp.R.dtype)
        fac = riccati.factorize(qp.Q + sigma_x[:, :, None] * eye_x, qp.R + sigma_u[:, :, None] * eye_u,
                                qp.S, qp.A, qp.B)

        def newton(r_s, r_xi):
            """Newton step (dz, dcostate, ds, dlam, dxi) for the complementarity residuals
            r_s of s lam and r_xi of xi nu; s, xi and the multipliers eliminated."""
            e = jnp.where(has, -r_p - r_s * inv[1] + r_xi * inv[3], 0.0)
            lin_x, lin_u = _split(qp, st.r_d - sigma[0] * e[0] + sigma[1] * e[1])
            dx, du, dcostate = riccati.solve(fac, lin_x, lin_u, qp.A, qp.B, st.r_dyn, st.r_x0)
            dz = _flat(dx, du)
            dlam = jnp.where(has, sigma * (e - sign * dz), 0.0)
            ds = jnp.where(has, -(r_s + st.s * dlam) * inv[1], 0.0)
            dxi = jnp.where(has_soft, (st.xi * dlam - r_xi) * inv[3], 0.0)
            return dz, dcostate, ds, dlam, dxi

        def step_length(ds, dlam, dxi):
            """Largest alpha with s, lam, xi, nu + alpha (ds, dlam, dxi, -dlam) >= 0: one over
            the largest rate -dv / v (inf if nothing decreases)."""
            rate = [jnp.where(used[i] & (dv < 0), -dv * inv[i], 0.0)
                    for i, dv in enumerate((ds, dlam, dxi, -dlam))]
            rate = jnp.maximum(jnp.maximum(rate[0], rate[1]), jnp.maximum(rate[2], rate[3]))
            return 1.0 / jnp.max(jnp.maximum(rate[0], rate[1]))

        # predictor (affine scaling): target complementarity 0
        r_s = jnp.where(has, st.s * st.lam, 0.0)
        r_xi = jnp.where(has_soft, st.xi * nu, 0.0)
        _, _, ds, dlam, dxi = newton(r_s, r_xi)
        alpha_aff = jnp.minimum(1.0, step_length(ds, dlam, dxi))
        mu_aff = complementarity(st.s + alpha_aff * ds, st.lam + alpha_aff * dlam, st.xi + alpha_aff * dxi)
        target = (mu_aff / jnp.maximum(st.mu, 1e-300)) ** 3 * st.mu
        # corrector: centring target and second-order term of the complementarity
        r_s = jnp.where(has, st.s * st.lam - target + ds * dlam, 0.0)
        r_xi = jnp.where(has_soft, st.xi * nu - target - dxi * dlam, 0.0)
        dz, dcost, ds, dlam, dxi = newton(r_s, r_xi)
        alpha = jnp.minimum(1.0, 0.995 * step_length(ds, dlam, dxi))
        new = with_residuals(st._replace(
            z=st.z + alpha * dz, costate=st.costate + alpha * dcost, s=st.s + alpha * ds,
            lam=st.lam + alpha * dlam, xi=st.xi + alpha * dxi, iteration=st.iteration + 1))
        # at the round-off floor a step can overflow or start to diverge: keep the last
        # iterate and stop (a non-finite z, costate or lam shows in the residual)
        accept = jnp.isfinite(new.residual) & ~((new.residual > 2.0 * st.residual)
                                                & (st.residual < 1e-5))
        return jax.tree.map(lambda a, b: jnp.where(accept, a, b), new, st._replace(
            iteration=new.iteration, stalled=True, r_d=new.r_d, r_dyn=new.r_dyn, r_x0=new.r_x0, mu=new.mu))

    z0 = z0.at[:nx].set(qp.x_init)
    g0 = sign * (z0 - bound0)
    state = with_residuals(_State(
        z0, jnp.zeros_like(qp.b), s=jnp.where(has, jnp.maximum(g0, 1.0), 1.0),
        lam=jnp.where(has, jnp.minimum(1.0, 0.5 * rho), 0.0), xi=jnp.where(has_soft, 1.0, 0.0),
        iteration=jnp.array(0), residual=jnp.array(jnp.inf, qp.q.dtype), stalled=jnp.array(False),
        r_d=jnp.zeros_like(z0), r_dyn=jnp.zeros_like(qp.b), r_x0=jnp.zeros_like(qp.x_init),
        mu=jnp.array(0.0, qp.q.dtype)))
    state = jax.lax.while_loop(
        lambda st: (st.iteration < max_iter) & (st.residual > tol) & ~st.stalled & ~jnp.asarray(skip, bool),
        iterate, state)
    x, u = _split(qp, state.z)
    return QPSolution(x, u, state.costate, jnp.where(has[0], state.lam[0], 0.0),
                      jnp.where(has[1], state.lam[1], 0.0), jnp.sum(jnp.where(has_soft, state.xi, 0.0)),
                      state.iteration, state.residual <= tol, state.residual)
