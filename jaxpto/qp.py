"""The box-constrained QP with optimal-control structure: the problem, its solution, its KKT
residuals. The methods that solve it are `active_set` and `interior_point`; `qp_step`
chooses between them. This module knows nothing about cars.

    minimise   LQ objective of `riccati` (stage Hessians Q, R, S; gradients q, r)
    subject to x_{k+1} = A_k x_k + B_k u_k + b_k,  x_0 = x_init,
               x_lower <= x <= x_upper,  u_lower <= u <= u_upper   (component-wise; +-inf: none)

Bounds are hard, or soft with an exact L1 penalty: a bound with finite `penalty` rho may be
violated by xi >= 0 at cost rho * xi (then the QP is always feasible; rho larger than the
bound's multiplier gives the hard solution). The bounds on x_0 are ignored (x_0 is fixed).

The methods work on the flat primal z = [x.ravel(), u.ravel()] (`flatten`, `unflatten`);
what they return per stage is a `StageVectors` pair.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .linalg import mv, transpose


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


class StageVectors(NamedTuple):
    """One vector per stage for the states, x (N+1, nx), and for the inputs, u (N, nu)
    (leading batch axes allowed): e.g. the bound multipliers of a QP."""

    x: jax.Array
    u: jax.Array


class QPSolution(NamedTuple):
    """x (N+1, nx), u (N, nu); costate (N, nx) multipliers of the dynamics; multipliers:
    the bound multipliers lam_upper - lam_lower (StageVectors; positive at an upper bound,
    negative at a lower one, 0 where free); violation: total soft-bound violation sum(xi);
    iterations; converged (bool); residual: final scaled KKT residual."""

    x: jax.Array
    u: jax.Array
    costate: jax.Array
    multipliers: StageVectors
    violation: jax.Array
    iterations: jax.Array
    converged: jax.Array
    residual: jax.Array


def flatten(x, u):
    """The flat primal z = [x.ravel(), u.ravel()] of x (N+1, nx), u (N, nu)."""
    return jnp.concatenate([x.ravel(), u.ravel()])


def unflatten(qp: BoxQP, z):
    """(x (N+1, nx), u (N, nu)) of a flat z (n,) laid out as `flatten`."""
    n_x = qp.q.size
    return z[:n_x].reshape(qp.q.shape), z[n_x:].reshape(qp.r.shape)


def zero_multipliers(horizon: int, nx: int, nu: int, dtype=jnp.float64) -> StageVectors:
    """Bound multipliers of a cold start: zero for every stage."""
    return StageVectors(jnp.zeros((horizon + 1, nx), dtype), jnp.zeros((horizon, nu), dtype))


def bounds(qp: BoxQP):
    """The bounds flat over z = [x.ravel(), u.ravel()]: (lower (n,), upper (n,), penalty (n,)),
    those of x_0 removed (x_0 is fixed); +-inf: no bound, penalty +inf: a hard bound."""
    return (flatten(qp.x_lower.at[0].set(-jnp.inf), qp.u_lower),
            flatten(qp.x_upper.at[0].set(jnp.inf), qp.u_upper),
            flatten(qp.x_penalty, qp.u_penalty))


def gradient_scale(qp: BoxQP):
    """1 + the largest gradient entry: the scale of the dual residuals and complementarity."""
    return 1.0 + jnp.maximum(jnp.max(jnp.abs(qp.q)), jnp.max(jnp.abs(qp.r)))


def dual_residual(qp: BoxQP, z, costate, lam):
    """Gradient of the Lagrangian, flat (n,), for the flat primal z, the dynamics multipliers
    costate (N, nx) and the bound multipliers lam (2, n) (lower, upper sides, >= 0); its x_0
    part is unused (x_0 is fixed)."""
    x, u = unflatten(qp, z)
    zero = jnp.zeros_like(costate[:1])
    gx = (mv(qp.Q, x) + qp.q + jnp.concatenate([mv(transpose(qp.S), u) + mv(transpose(qp.A), costate), zero])
          - jnp.concatenate([zero, costate]))
    gu = mv(qp.R, u) + mv(qp.S, x[:-1]) + qp.r + mv(transpose(qp.B), costate)
    return flatten(gx, gu) - lam[0] + lam[1]


def dynamics_residual(qp: BoxQP, z):
    """(A x + B u + b - x_next (N, nx), x_init - x_0 (nx,)) of the flat primal z."""
    x, u = unflatten(qp, z)
    return mv(qp.A, x[:-1]) + mv(qp.B, u) + qp.b - x[1:], qp.x_init - x[0]
