"""Riccati recursion for equality-constrained linear-quadratic (LQ) optimal control problems.

    minimise   sum_{k<N} 1/2 [x_k; u_k]' [[Q_k, S_k'], [S_k, R_k]] [x_k; u_k] + q_k' x_k + r_k' u_k
               + 1/2 x_N' Q_N x_N + q_N' x_N
    subject to x_{k+1} = A_k x_k + B_k u_k + b_k,   x_0 given.

Shapes (one problem; `jax.vmap` adds a batch axis): Q (N+1, nx, nx), q (N+1, nx),
R (N, nu, nu), r (N, nu), S (N, nu, nx), A (N, nx, nx), B (N, nx, nu), b (N, nx), x0 (nx,).

`factorize` runs the backward recursion of the matrices once; `solve` reuses it for any
right-hand side (q, r, b, x0), so that an interior-point method pays one factorisation
per iteration for both its predictor and corrector. `solve_lq` does both for one right-hand
side in two sweeps.

The small matrix algebra is `linalg`'s (written out for XLA's CPU backend); the recursions
index their stage data (`linalg.stage`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from .linalg import mm, mm_sum, mv, spd_inverse, stage, symmetrize, transpose


class Factorization(NamedTuple):
    """Per-stage data of the backward recursion: P (N+1, nx, nx) cost-to-go Hessians,
    K (N, nu, nx) feedback gains, R_inv (N, nu, nu) inverses of the reduced input Hessians."""

    P: jax.Array
    K: jax.Array
    R_inv: jax.Array


def factorize(Q, R, S, A, B) -> Factorization:
    """Backward Riccati recursion of the matrices. Requires R_k + B_k' P_{k+1} B_k > 0.

    Each P is symmetrised, P <- (P + P') / 2: where it is read in the recursion and, for all
    stages at once, in the result (not inside the step, where it would duplicate the products).
    A' (P A) is a sum of element-wise products (`linalg.mm_sum`): as a reduction it would be
    one of the reductions XLA's CPU backend hands to a slow library call for large batches."""

    def backward(P_next, k):
        P, K, R_inv = _backward_step(symmetrize(P_next), *(stage(a, k) for a in (Q, R, S, A, B)))
        return P, (P, K, R_inv)

    _, (P, K, R_inv) = lax.scan(backward, Q[-1], jnp.arange(R.shape[0]), reverse=True)
    return Factorization(symmetrize(jnp.concatenate([P, Q[-1:]])), K, R_inv)


def _backward_step(P_next, Q_k, R_k, S_k, A_k, B_k):
    """One stage of the backward recursion of the matrices: (P_k, K_k, R_inv_k) from the
    (symmetrised) P_{k+1}."""
    BtP = mm(transpose(B_k), P_next)                   # (nu, nx)
    R_bar = R_k + mm(BtP, B_k)
    G = S_k + mm(BtP, A_k)                             # (nu, nx)
    R_inv = spd_inverse(R_bar)
    K = -mm(R_inv, G)
    return Q_k + mm_sum(transpose(A_k), mm(P_next, A_k)) + mm(transpose(G), K), K, R_inv


def solve_lq(Q, q, R, r, S, A, B, b, x0):
    """`solve(factorize(...), ...)` for a problem solved once: the vectors ride along the
    backward recursion of the matrices (two sweeps instead of three). Same returns as `solve`:
    x (N+1, nx), u (N, nu), costate (N, nx)."""

    def backward(carry, k):
        P_next, p_next = carry
        P_next = symmetrize(P_next)
        Q_k, q_k, R_k, r_k, S_k, A_k, B_k, b_k = (stage(a, k) for a in (Q, q, R, r, S, A, B, b))
        P, K, R_inv = _backward_step(P_next, Q_k, R_k, S_k, A_k, B_k)
        d = mv(P_next, b_k) + p_next                  # gradient of the cost-to-go at b_k
        g = r_k + mv(transpose(B_k), d)
        k_ff = -mv(R_inv, g)
        p = q_k + mv(transpose(A_k), d) + mv(transpose(K), g)
        return (P, p), (P_next, p_next, K, k_ff)

    N = R.shape[0]
    _, (P_next, p_next, K, k_ff) = lax.scan(backward, (Q[-1], q[-1]), jnp.arange(N), reverse=True)
    x = _linear_recursion(A + mm_sum(B, K), mv(B, k_ff) + b, x0)
    u = mv(K, x[:-1]) + k_ff
    return x, u, mv(P_next, x[1:]) + p_next


def _linear_recursion(M, c, v0, reverse=False):
    """All states v (N+1, n) of v_{k+1} = M_k v_k + c_k from v_0 = v0, or with reverse of
    v_k = M_k' v_{k+1} + c_k from v_N = v0."""

    def step(v, k):
        M_k, c_k = stage(M, k), stage(c, k)
        v = mv(transpose(M_k) if reverse else M_k, v) + c_k
        return v, v

    _, v = lax.scan(step, v0, jnp.arange(c.shape[0]), reverse=reverse)
    return jnp.concatenate([v, v0[None]] if reverse else [v0[None], v])


def solve(fac: Factorization, q, r, A, B, b, x0):
    """Solution of the LQ problem with the factorised matrices and vectors (q, r, b, x0).

    Returns (x (N+1, nx), u (N, nu), costate (N, nx)) where costate[k] is the multiplier of
    the dynamics x_{k+1} = A_k x_k + B_k u_k + b_k (stationarity in x_{k+1}:
    ... - costate[k] + A_{k+1}' costate[k+1] = 0).

    With the closed-loop matrices A_cl = A + B K, both sweeps are linear recursions of one
    matrix-vector product per stage; everything else is computed for all stages at once:
        p_k = q_k + K_k' r_k + A_cl_k' (P_{k+1} b_k + p_{k+1}),     p_N = q_N,
        k_k = -R_inv_k (r_k + B_k' (P_{k+1} b_k + p_{k+1})),
        x_{k+1} = A_cl_k x_k + B_k k_k + b_k,   u_k = K_k x_k + k_k.
    """
    P_next = fac.P[1:]
    A_cl = A + mm_sum(B, fac.K)
    Pb = mv(P_next, b)
    h = q[:-1] + mv(transpose(fac.K), r) + mv(transpose(A_cl), Pb)
    p_next = _linear_recursion(A_cl, h, q[-1], reverse=True)[1:]
    k_ff = -mv(fac.R_inv, r + mv(transpose(B), Pb + p_next))
    x = _linear_recursion(A_cl, mv(B, k_ff) + b, x0)
    u = mv(fac.K, x[:-1]) + k_ff
    return x, u, mv(P_next, x[1:]) + p_next
