"""The QP with optimal-control structure and stage-wise inequalities: the problem, its
solution, its KKT residuals. The methods that solve it are `active_set` and
`interior_point`; `qp_step` chooses between them. This module knows nothing about cars.

    minimise   LQ objective of `riccati` (stage Hessians Q, R, S; gradients q, r)
    subject to x_{k+1} = A_k x_k + B_k u_k + b_k,  x_0 = x_init,
               x_lower <= x <= x_upper,  u_lower <= u <= u_upper   (component-wise; +-inf: none)
               c_lower <= C_k x_k <= c_upper                       (nc general rows per stage)

Every inequality is hard, or soft with an exact L1 penalty: one with finite `penalty` rho may
be violated by xi >= 0 at cost rho * xi (then the QP is always feasible; rho larger than the
inequality's multiplier gives the hard solution). The inequalities on x_0 are ignored (x_0 is
fixed). The general rows (`C`, as HPIPM's stage constraints D x) are optional: without them
the QP is box-constrained.

The methods work on the flat primal z = [x.ravel(), u.ravel()] (`flatten`, `unflatten`) and
on the flat inequality values w = G z = [z, (C_k x_k).ravel()] (`constraint_values`; `G` is
the identity on z with the general rows below it): a box bound is a row of G too. What they
return per stage is a `StageVectors`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .linalg import mm, mv, transpose


class StageQP(NamedTuple):
    """One QP (vmap adds a leading batch axis). N stages, nx states, nu inputs, nc rows.

    Q (N+1, nx, nx), q (N+1, nx), R (N, nu, nu), r (N, nu), S (N, nu, nx),
    A (N, nx, nx), B (N, nx, nu), b (N, nx), x_init (nx,),
    x_lower, x_upper, x_penalty (N+1, nx); u_lower, u_upper, u_penalty (N, nu);
    optional general rows C (N+1, nc, nx), c_lower, c_upper, c_penalty (N+1, nc).
    Penalties are +inf for hard inequalities.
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
    C: jax.Array | None = None
    c_lower: jax.Array | None = None
    c_upper: jax.Array | None = None
    c_penalty: jax.Array | None = None


class StageVectors(NamedTuple):
    """One vector per stage for the states, x (N+1, nx), the inputs, u (N, nu), and the
    general rows, c (N+1, nc) or None (leading batch axes allowed): e.g. the multipliers of
    a QP's inequalities."""

    x: jax.Array
    u: jax.Array
    c: jax.Array | None = None


class QPSolution(NamedTuple):
    """x (N+1, nx), u (N, nu); costate (N, nx) multipliers of the dynamics; multipliers:
    the inequality multipliers lam_upper - lam_lower (StageVectors; positive at an upper
    bound, negative at a lower one, 0 where inactive); violation: total soft violation
    sum(xi); iterations; converged (bool); residual: final scaled KKT residual."""

    x: jax.Array
    u: jax.Array
    costate: jax.Array
    multipliers: StageVectors
    violation: jax.Array
    iterations: jax.Array
    converged: jax.Array
    residual: jax.Array


def has_rows(qp: StageQP) -> bool:
    """Whether the QP has general rows (static: from the shapes)."""
    return qp.C is not None and qp.C.shape[-2] > 0


def flatten(x, u):
    """The flat primal z = [x.ravel(), u.ravel()] of x (N+1, nx), u (N, nu)."""
    return jnp.concatenate([x.ravel(), u.ravel()])


def unflatten(qp: StageQP, z):
    """(x (N+1, nx), u (N, nu)) of a flat z laid out as `flatten` (longer z: its head)."""
    n_x = qp.q.size
    return z[:n_x].reshape(qp.q.shape), z[n_x:n_x + qp.r.size].reshape(qp.r.shape)


def constraint_values(qp: StageQP, z):
    """w = G z = [z, (C_k x_k).ravel()] (n_w,): the values the inequalities bound."""
    if not has_rows(qp):
        return z
    return jnp.concatenate([z, mv(qp.C, unflatten(qp, z)[0]).ravel()])


def constraint_adjoint(qp: StageQP, lam):
    """G' lam: a vector (..., n_w) over the inequalities mapped to the primal (..., n)."""
    if not has_rows(qp):
        return lam
    n = qp.q.size + qp.r.size
    lead = lam.shape[:-1]
    rows = mv(transpose(qp.C), lam[..., n:].reshape(lead + qp.c_lower.shape))           # (..., N+1, nx)
    return lam[..., :n] + jnp.concatenate([rows.reshape(lead + (-1,)), jnp.zeros(lead + (qp.r.size,), lam.dtype)], -1)


def constraint_curvature(qp: StageQP, weight):
    """G' diag(weight) G as stage Hessians: (Q_add (N+1, nx, nx), R_add (N, nu, nu)) for a
    weight (n_w,) over the inequalities (the diagonal on the boxes, C' W C on the rows)."""
    w_x, w_u = unflatten(qp, weight)
    Q_add = w_x[:, :, None] * jnp.eye(qp.Q.shape[-1], dtype=qp.Q.dtype)
    R_add = w_u[:, :, None] * jnp.eye(qp.R.shape[-1], dtype=qp.R.dtype)
    if has_rows(qp):
        w_c = weight[qp.q.size + qp.r.size:].reshape(qp.c_lower.shape)
        Q_add = Q_add + mm(transpose(qp.C), w_c[..., None] * qp.C)
    return Q_add, R_add


def split_multipliers(qp: StageQP, y) -> StageVectors:
    """A flat vector over the inequalities (n_w,) as StageVectors."""
    x, u = unflatten(qp, y)
    c = y[qp.q.size + qp.r.size:].reshape(qp.c_lower.shape) if has_rows(qp) else None
    return StageVectors(x, u, c)


def flat_multipliers(qp: StageQP, y: StageVectors):
    """StageVectors over the inequalities as one flat vector (n_w,) (zero rows where y has none)."""
    flat = flatten(y.x, y.u)
    if not has_rows(qp):
        return flat
    c = jnp.zeros(qp.c_lower.shape, flat.dtype) if y.c is None else y.c
    return jnp.concatenate([flat, c.ravel()])


def zero_multipliers(horizon: int, nx: int, nu: int, nc: int = 0, dtype=jnp.float64) -> StageVectors:
    """Inequality multipliers of a cold start: zero for every stage."""
    return StageVectors(jnp.zeros((horizon + 1, nx), dtype), jnp.zeros((horizon, nu), dtype),
                        jnp.zeros((horizon + 1, nc), dtype) if nc else None)


def bounds(qp: StageQP):
    """The inequalities flat over w = G z: (lower (n_w,), upper (n_w,), penalty (n_w,)), those
    of x_0 removed (x_0 is fixed); +-inf: no bound, penalty +inf: a hard one."""
    lower = flatten(qp.x_lower.at[0].set(-jnp.inf), qp.u_lower)
    upper = flatten(qp.x_upper.at[0].set(jnp.inf), qp.u_upper)
    penalty = flatten(qp.x_penalty, qp.u_penalty)
    if not has_rows(qp):
        return lower, upper, penalty
    return (jnp.concatenate([lower, qp.c_lower.at[0].set(-jnp.inf).ravel()]),
            jnp.concatenate([upper, qp.c_upper.at[0].set(jnp.inf).ravel()]),
            jnp.concatenate([penalty, qp.c_penalty.ravel()]))


def gradient_scale(qp: StageQP):
    """1 + the largest gradient entry: the scale of the dual residuals and complementarity."""
    return 1.0 + jnp.maximum(jnp.max(jnp.abs(qp.q)), jnp.max(jnp.abs(qp.r)))


def dual_residual(qp: StageQP, z, costate, lam):
    """Gradient of the Lagrangian, flat (n,), for the flat primal z, the dynamics multipliers
    costate (N, nx) and the inequality multipliers lam (2, n_w) (lower, upper sides, >= 0);
    its x_0 part is unused (x_0 is fixed)."""
    x, u = unflatten(qp, z)
    zero = jnp.zeros_like(costate[:1])
    gx = (mv(qp.Q, x) + qp.q + jnp.concatenate([mv(transpose(qp.S), u) + mv(transpose(qp.A), costate), zero])
          - jnp.concatenate([zero, costate]))
    gu = mv(qp.R, u) + mv(qp.S, x[:-1]) + qp.r + mv(transpose(qp.B), costate)
    side = constraint_adjoint(qp, lam)
    return flatten(gx, gu) - side[0] + side[1]


def dynamics_residual(qp: StageQP, z):
    """(A x + B u + b - x_next (N, nx), x_init - x_0 (nx,)) of the flat primal z."""
    x, u = unflatten(qp, z)
    return mv(qp.A, x[:-1]) + mv(qp.B, u) + qp.b - x[1:], qp.x_init - x[0]
