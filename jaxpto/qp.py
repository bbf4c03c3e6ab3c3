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

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import riccati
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


class _Side(NamedTuple):
    """IPM variables of one side (lower or upper) of every bound, flat (n,)."""

    s: jax.Array
    lam: jax.Array
    xi: jax.Array


class _State(NamedTuple):
    z: jax.Array          # (n,) primal [x.ravel(), u.ravel()]
    costate: jax.Array    # (N, nx)
    lower: _Side
    upper: _Side
    iteration: jax.Array
    residual: jax.Array
    stalled: jax.Array    # the last step produced a non-finite value and was not taken


def _split(qp: BoxQP, z):
    n_x = qp.q.size
    return z[:n_x].reshape(qp.q.shape), z[n_x:].reshape(qp.r.shape)


def _flat(x, u):
    return jnp.concatenate([x.ravel(), u.ravel()])


def _dual_residual(qp: BoxQP, z, costate, lam_lower, lam_upper):
    """Gradient of the Lagrangian, flat (n,); its x_0 part is unused (x_0 is fixed)."""
    x, u = _split(qp, z)
    gx = _mv(qp.Q, x) + qp.q
    gx = gx.at[:-1].add(_mv(_t(qp.S), u) + _mv(_t(qp.A), costate))
    gx = gx.at[1:].add(-costate)
    gu = _mv(qp.R, u) + _mv(qp.S, x[:-1]) + qp.r + _mv(_t(qp.B), costate)
    return _flat(gx, gu) - lam_lower + lam_upper


def _dynamics_residual(qp: BoxQP, z):
    x, u = _split(qp, z)
    return _mv(qp.A, x[:-1]) + _mv(qp.B, u) + qp.b - x[1:], qp.x_init - x[0]


def _max_step(v, dv, mask):
    """Largest alpha > 0 with v + alpha dv >= 0 where mask (inf if dv never decreases v)."""
    ratio = jnp.where(mask & (dv < 0), -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.min(ratio, initial=jnp.inf)


def solve(qp: BoxQP, max_iter: int = 40, tol: float = 1e-10, z_init=None) -> QPSolution:
    """Solve the QP to tolerance `tol` on the scaled KKT residual (at most `max_iter` IPM
    iterations). z_init: optional flat initial primal (default: zero)."""
    nx = qp.q.shape[-1]
    lower = _flat(qp.x_lower.at[0].set(-jnp.inf), qp.u_lower)
    upper = _flat(qp.x_upper.at[0].set(jnp.inf), qp.u_upper)
    penalty = _flat(qp.x_penalty, qp.u_penalty)
    has_lower, has_upper = jnp.isfinite(lower), jnp.isfinite(upper)
    soft = jnp.isfinite(penalty)
    rho = jnp.where(soft, penalty, 1.0)
    lower0, upper0 = jnp.where(has_lower, lower, 0.0), jnp.where(has_upper, upper, 0.0)
    fixed_x0 = jnp.zeros_like(lower, bool).at[:nx].set(True)

    grad_scale = 1.0 + jnp.maximum(jnp.max(jnp.abs(qp.q)), jnp.max(jnp.abs(qp.r)))
    n_compl = jnp.maximum(jnp.sum(has_lower) + jnp.sum(has_upper), 1)

    def side_terms(g, side, mask, target):
        """Residuals of one side: primal r_p, complementarities r_s, r_xi, and sigma, e."""
        nu = rho - side.lam
        r_p = jnp.where(mask, g + side.xi - side.s, 0.0)
        r_s = jnp.where(mask, side.s * side.lam - target, 0.0)
        r_xi = jnp.where(mask & soft, side.xi * nu - target, 0.0)
        xi_over_nu = jnp.where(soft, side.xi / jnp.where(soft, nu, 1.0), 0.0)
        lam_safe = jnp.where(mask, side.lam, 1.0)
        sigma = jnp.where(mask, 1.0 / (side.s / lam_safe + xi_over_nu), 0.0)
        e = -r_p - r_s / lam_safe + jnp.where(soft, r_xi / jnp.where(soft, nu, 1.0), 0.0)
        return r_p, r_s, r_xi, sigma, jnp.where(mask, e, 0.0)

    def side_step(side, mask, r_s, r_xi, sigma, e, dg):
        """Recover (ds, dlam, dxi) of one side from the primal step dg of its constraint."""
        nu = jnp.where(soft, rho - side.lam, 1.0)
        dlam = jnp.where(mask, sigma * (e - dg), 0.0)
        ds = jnp.where(mask, -(r_s + side.s * dlam) / jnp.where(mask, side.lam, 1.0), 0.0)
        dxi = jnp.where(mask & soft, (-r_xi + side.xi * dlam) / nu, 0.0)
        return _Side(ds, dlam, dxi)

    def newton(state, fac, r_d, r_dyn, r_x0, terms_l, terms_u):
        _, r_s_l, r_xi_l, sig_l, e_l = terms_l
        _, r_s_u, r_xi_u, sig_u, e_u = terms_u
        lin_x, lin_u = _split(qp, r_d - sig_l * e_l + sig_u * e_u)
        dx, du, dcostate = riccati.solve(fac, lin_x, lin_u, qp.A, qp.B, r_dyn, r_x0)
        dz = _flat(dx, du)
        d_lower = side_step(state.lower, has_lower, r_s_l, r_xi_l, sig_l, e_l, dz)
        d_upper = side_step(state.upper, has_upper, r_s_u, r_xi_u, sig_u, e_u, -dz)
        return dz, dcostate, d_lower, d_upper

    def step_length(state, d_lower, d_upper):
        alphas = []
        for side, d, mask in ((state.lower, d_lower, has_lower), (state.upper, d_upper, has_upper)):
            alphas += [_max_step(side.s, d.s, mask), _max_step(side.lam, d.lam, mask),
                       _max_step(side.xi, d.xi, mask & soft),
                       _max_step(rho - side.lam, -d.lam, mask & soft)]
        return jnp.min(jnp.stack(alphas))

    def complementarity(lower_side, upper_side):
        total = 0.0
        for side, mask in ((lower_side, has_lower), (upper_side, has_upper)):
            total += jnp.sum(jnp.where(mask, side.s * side.lam, 0.0))
            total += jnp.sum(jnp.where(mask & soft, side.xi * (rho - side.lam), 0.0))
        return total / n_compl

    def add(side, d, alpha):
        return _Side(side.s + alpha * d.s, side.lam + alpha * d.lam, side.xi + alpha * d.xi)

    def kkt_residual(state):
        z = state.z
        r_d = _dual_residual(qp, z, state.costate, state.lower.lam, state.upper.lam)
        r_dyn, r_x0 = _dynamics_residual(qp, z)
        g_l, g_u = z - lower0, upper0 - z
        mu = complementarity(state.lower, state.upper)
        r_p_l = jnp.where(has_lower, g_l + state.lower.xi - state.lower.s, 0.0)
        r_p_u = jnp.where(has_upper, g_u + state.upper.xi - state.upper.s, 0.0)
        primal = jnp.maximum(jnp.max(jnp.abs(jnp.concatenate([r_p_l, r_p_u]))),
                             jnp.maximum(jnp.max(jnp.abs(r_dyn)), jnp.max(jnp.abs(r_x0))))
        dual = jnp.max(jnp.abs(jnp.where(fixed_x0, 0.0, r_d))) / grad_scale
        return jnp.maximum(primal, jnp.maximum(dual, mu / grad_scale)), (r_d, r_dyn, r_x0, g_l, g_u, mu)

    def iterate(state):
        _, (r_d, r_dyn, r_x0, g_l, g_u, mu) = kkt_residual(state)
        # predictor (affine scaling): target complementarity 0
        terms_l = side_terms(g_l, state.lower, has_lower, 0.0)
        terms_u = side_terms(g_u, state.upper, has_upper, 0.0)
        sigma_x, sigma_u = _split(qp, terms_l[3] + terms_u[3])
        eye_x = jnp.eye(nx, dtype=qp.Q.dtype)
        eye_u = jnp.eye(qp.R.shape[-1], dtype=qp.R.dtype)
        fac = riccati.factorize(qp.Q + sigma_x[:, :, None] * eye_x, qp.R + sigma_u[:, :, None] * eye_u,
                                qp.S, qp.A, qp.B)
        dz, dcost, dl, du_ = newton(state, fac, r_d, r_dyn, r_x0, terms_l, terms_u)
        alpha_aff = jnp.minimum(1.0, step_length(state, dl, du_))
        mu_aff = complementarity(add(state.lower, dl, alpha_aff), add(state.upper, du_, alpha_aff))
        centring = (mu_aff / jnp.maximum(mu, 1e-300)) ** 3
        # corrector: centring target and second-order term of the complementarity
        target = centring * mu

        def corrected(g, side, d, mask):
            t = side_terms(g, side, mask, target)
            nu = rho - side.lam
            r_s = t[1] + jnp.where(mask, d.s * d.lam, 0.0)
            r_xi = t[2] + jnp.where(mask & soft, d.xi * (-d.lam), 0.0)
            lam_safe = jnp.where(mask, side.lam, 1.0)
            e = jnp.where(mask, -t[0] - r_s / lam_safe
                          + jnp.where(soft, r_xi / jnp.where(soft, nu, 1.0), 0.0), 0.0)
            return t[0], r_s, r_xi, t[3], e

        terms_l = corrected(g_l, state.lower, dl, has_lower)
        terms_u = corrected(g_u, state.upper, du_, has_upper)
        dz, dcost, dl, du_ = newton(state, fac, r_d, r_dyn, r_x0, terms_l, terms_u)
        alpha = jnp.minimum(1.0, 0.995 * step_length(state, dl, du_))
        new = _State(state.z + alpha * dz, state.costate + alpha * dcost,
                     add(state.lower, dl, alpha), add(state.upper, du_, alpha),
                     state.iteration + 1, state.residual, state.stalled)
        new = new._replace(residual=kkt_residual(new)[0])
        # at the round-off floor a step can overflow: keep the last finite iterate and stop
        finite = jnp.isfinite(new.residual) & jnp.all(jnp.isfinite(new.z))
        return jax.tree.map(lambda a, b: jnp.where(finite, a, b), new,
                            state._replace(iteration=state.iteration + 1, stalled=True))

    z0 = jnp.zeros_like(lower) if z_init is None else z_init
    z0 = z0.at[:nx].set(qp.x_init)

    def init_side(g, mask):
        s = jnp.where(mask, jnp.maximum(g, 1.0), 1.0)
        lam = jnp.where(mask, jnp.minimum(1.0, 0.5 * rho), 0.0)
        xi = jnp.where(mask & soft, 1.0, 0.0)
        return _Side(s, lam, xi)

    state = _State(z0, jnp.zeros_like(qp.b), init_side(z0 - lower0, has_lower),
                   init_side(upper0 - z0, has_upper), jnp.array(0), jnp.array(jnp.inf, qp.q.dtype),
                   jnp.array(False))
    state = state._replace(residual=kkt_residual(state)[0])
    state = jax.lax.while_loop(
        lambda st: (st.iteration < max_iter) & (st.residual > tol) & ~st.stalled,
        iterate, state)
    x, u = _split(qp, state.z)
    violation = jnp.sum(jnp.where(has_lower & soft, state.lower.xi, 0.0)
                        + jnp.where(has_upper & soft, state.upper.xi, 0.0))
    return QPSolution(x, u, state.costate, jnp.where(has_lower, state.lower.lam, 0.0),
                      jnp.where(has_upper, state.upper.lam, 0.0), violation, state.iteration,
                      state.residual <= tol, state.residual)
