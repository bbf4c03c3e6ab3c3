"""Box-constrained QP (`qp.BoxQP`) by a primal-dual active-set method, warm-started from
bound multipliers; the interior point of `qp` is its fallback.

The bounds are the only inequalities, so the KKT conditions are, per bounded component z_i
with multiplier y_i (y = lam_upper - lam_lower; stationarity H z + g + y + dynamics = 0):
    lower < z_i < upper          =>  y_i = 0                         (free)
    z_i = upper (lower)          =>  0 <= y_i (-y_i) <= rho          (active)
    z_i > upper (< lower)        =>  y_i = rho (-rho)                (violated: soft bounds only)
Each iteration solves the LQ problem that imposes a guess of these sets, and updates the
guess by the primal-dual active-set rule: an active side stays while its multiplier has the
right sign and becomes violated once it reaches rho, a violated side stays while z is beyond
the bound, a free component becomes active where z is beyond a bound. A violated side adds
its linear cost +-rho; an active one the augmented-Lagrangian term
    sigma/2 (z_i - bound_i)^2 + y_i (z_i - bound_i)        (y_i: the current estimate),
whose minimiser satisfies z_i = bound_i + (y_i,new - y_i)/sigma: the bound, to round-off
once the multiplier estimate has settled (sigma is large against the problem's curvature).
One iteration is one Riccati sweep pair (`riccati.solve_lq`).

Warm-started from the multipliers of a similar QP (the previous SQP iteration's, or the
previous control step's shifted), whose nonzero entries name the sets, this takes one or two
iterations. From nothing, it adds the violated bounds a few at a time (state bounds only
where their violation peaks along the horizon, since activating whole arcs of several
states at once over-determines the LQ problem). The method is not guaranteed to converge
(the sets can cycle), so a QP that has not converged after `max_iter` iterations is solved
again by the interior point (`qp.solve`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import qp as box_qp
from . import riccati
from .qp import BoxQP, QPSolution, _flat, _split


def _peaks(qp: BoxQP, violation):
    """Flat bool (n,): True for every input and for a state component whose violation is not
    smaller than at the neighbouring stages (its local maxima along the horizon)."""
    v_x, v_u = _split(qp, violation)
    pad = jnp.full_like(v_x[:1], -jnp.inf)
    before, after = jnp.concatenate([pad, v_x[:-1]]), jnp.concatenate([v_x[1:], pad])
    return _flat((v_x >= before) & (v_x >= after), jnp.ones_like(v_u, bool))


class _Sets(NamedTuple):
    """Flat bool (n,) each: which bound sides are active (z at the bound) or violated (soft
    bounds only: z beyond the bound at the linear cost rho)."""

    act_up: jax.Array
    act_lo: jax.Array
    vio_up: jax.Array
    vio_lo: jax.Array


class _State(NamedTuple):
    z: jax.Array          # (n,) primal [x.ravel(), u.ravel()]
    y: jax.Array          # (n,) bound multipliers, lam_upper - lam_lower
    costate: jax.Array    # (N, nx)
    sets: _Sets           # the sets the next iteration solves for
    iteration: jax.Array
    residual: jax.Array


def solve(qp: BoxQP, y_init=None, max_iter: int = 12, tol: float = 1e-10,
          fallback_max_iter: int = 40, sigma_scale: float = 1e4) -> QPSolution:
    """Solve the QP to `tol` on the scaled KKT residual (as `qp.solve` measures it).

    y_init: optional flat (n,) bound multipliers to start from (lam_upper - lam_lower of a
    similar QP, e.g. the previous SQP iteration's); default zero. At most `max_iter`
    active-set iterations, then at most `fallback_max_iter` interior-point iterations from a
    cold start if it has not converged. sigma_scale: the augmented-Lagrangian weight sigma
    relative to the largest diagonal entry of the Hessian. Returns a `QPSolution` whose
    `iterations` counts both methods.
    """
    nx = qp.q.shape[-1]
    lower, upper, rho = box_qp.bounds(qp)              # rho +inf: hard bound
    has_lo, has_up = jnp.isfinite(lower), jnp.isfinite(upper)
    lower0, upper0 = jnp.where(has_lo, lower, 0.0), jnp.where(has_up, upper, 0.0)
    rho0 = jnp.where(jnp.isfinite(rho), rho, 0.0)
    curvature = jnp.maximum(jnp.max(jnp.abs(jnp.diagonal(qp.Q, axis1=-2, axis2=-1))),
                            jnp.max(jnp.abs(jnp.diagonal(qp.R, axis1=-2, axis2=-1))))
    sigma = sigma_scale * jnp.maximum(curvature, 1.0)
    grad_scale = box_qp.gradient_scale(qp)
    eye_x = jnp.eye(nx, dtype=qp.Q.dtype)
    eye_u = jnp.eye(qp.R.shape[-1], dtype=qp.R.dtype)

    def outside(z):
        """How far each component lies beyond its bounds (0 within them), (n,)."""
        return jnp.maximum(jnp.maximum(jnp.where(has_up, z - upper0, 0.0),
                                       jnp.where(has_lo, lower0 - z, 0.0)), 0.0)

    def initial_sets(y):
        """The sets of a warm start: a side is active where its multiplier is nonzero,
        violated where it has reached rho."""
        vio_up, vio_lo = has_up & (y >= rho), has_lo & (-y >= rho)
        return _Sets(has_up & (y > 0.0) & ~vio_up, has_lo & (y < 0.0) & ~vio_lo, vio_up, vio_lo)

    def next_sets(z, y, s: _Sets):
        """The primal-dual active-set rule of the module docstring."""
        free = ~(s.act_up | s.act_lo | s.vio_up | s.vio_lo)
        enter_up = free & has_up & (z > upper0) & _peaks(qp, z - upper0)
        enter_lo = free & has_lo & (z < lower0) & _peaks(qp, lower0 - z)
        vio_up = (s.act_up & (y >= rho)) | (s.vio_up & (z > upper0))
        vio_lo = (s.act_lo & (-y >= rho)) | (s.vio_lo & (z < lower0))
        act_up = ((s.act_up & (y >= 0.0)) | (s.vio_up & (z <= upper0)) | enter_up) & ~vio_up
        act_lo = ((s.act_lo & (y <= 0.0)) | (s.vio_lo & (z >= lower0)) | enter_lo) & ~vio_lo
        return _Sets(act_up, act_lo, vio_up, vio_lo)

    def residual(z, y, s):
        """Scaled KKT residual of (z, y) for the sets s: bounds of active and free sides,
        signs and sizes of multipliers (stationarity and dynamics hold by construction)."""
        act_up, act_lo, vio_up, vio_lo = s
        free = ~(act_up | act_lo | vio_up | vio_lo)
        primal = (jnp.where(act_up, jnp.abs(z - upper0), 0.0) + jnp.where(act_lo, jnp.abs(z - lower0), 0.0)
                  + jnp.where(free, outside(z), 0.0)
                  + jnp.where(vio_up, jnp.maximum(upper0 - z, 0.0), 0.0)
                  + jnp.where(vio_lo, jnp.maximum(z - lower0, 0.0), 0.0))
        dual = (jnp.where(act_up, jnp.maximum(-y, 0.0) + jnp.maximum(y - rho, 0.0), 0.0)
                + jnp.where(act_lo, jnp.maximum(y, 0.0) + jnp.maximum(-y - rho, 0.0), 0.0))
        return jnp.max(jnp.maximum(primal, dual / grad_scale))

    def iterate(st: _State) -> _State:
        s = st.sets
        active = s.act_up | s.act_lo
        bound = jnp.where(s.act_up, upper0, lower0)
        weight = jnp.where(active, sigma, 0.0)
        violated = jnp.where(s.vio_up, rho0, 0.0) - jnp.where(s.vio_lo, rho0, 0.0)   # its y
        linear = jnp.where(active, st.y - sigma * bound, 0.0) + violated
        w_x, w_u = _split(qp, weight)
        l_x, l_u = _split(qp, linear)
        x, u, costate = riccati.solve_lq(qp.Q + w_x[:, :, None] * eye_x, qp.q + l_x,
                                         qp.R + w_u[:, :, None] * eye_u, qp.r + l_u,
                                         qp.S, qp.A, qp.B, qp.b, qp.x_init)
        z = _flat(x, u)
        y = jnp.where(active, sigma * (z - bound) + st.y, 0.0) + violated
        res = residual(z, y, s)
        res = jnp.where(jnp.isfinite(res), res, jnp.inf)
        return _State(z, y, costate, next_sets(z, y, s), st.iteration + 1, res)

    n = lower.shape[0]
    y0 = jnp.zeros((n,), qp.q.dtype) if y_init is None else jnp.where(has_lo | has_up, y_init, 0.0)
    z0 = jnp.zeros((n,), qp.q.dtype).at[:nx].set(qp.x_init)
    y0 = y0.at[:nx].set(0.0)
    start = _State(z0, y0, jnp.zeros_like(qp.b), initial_sets(y0), jnp.array(0),
                   jnp.array(jnp.inf, qp.q.dtype))
    st = jax.lax.while_loop(lambda st: (st.iteration < max_iter) & (st.residual > tol), iterate, start)
    ok = st.residual <= tol

    fallback = box_qp.solve(qp, fallback_max_iter, tol, skip=ok)
    # the interior point's multipliers are small but nonzero off the bounds: zero them there,
    # so that they name the sets of the next warm start
    z_fb = _flat(fallback.x, fallback.u)
    near = 1e-6 * (1.0 + jnp.maximum(jnp.abs(upper0), jnp.abs(lower0)))
    x, u = _split(qp, st.z)
    pick = lambda a, b: jnp.where(ok, a, b)
    return QPSolution(
        x=pick(x, fallback.x), u=pick(u, fallback.u), costate=pick(st.costate, fallback.costate),
        lam_lower=pick(jnp.maximum(-st.y, 0.0),
                       jnp.where(has_lo & (z_fb - lower0 <= near), fallback.lam_lower, 0.0)),
        lam_upper=pick(jnp.maximum(st.y, 0.0),
                       jnp.where(has_up & (upper0 - z_fb <= near), fallback.lam_upper, 0.0)),
        violation=pick(jnp.sum(jnp.where(jnp.isfinite(rho), outside(st.z), 0.0)), fallback.violation),
        iterations=st.iteration + fallback.iterations, converged=ok | fallback.converged,
        residual=pick(st.residual, fallback.residual))
