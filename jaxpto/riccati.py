"""Riccati recursion for equality-constrained linear-quadratic (LQ) optimal control problems.

    minimise   sum_{k<N} 1/2 [x_k; u_k]' [[Q_k, S_k'], [S_k, R_k]] [x_k; u_k] + q_k' x_k + r_k' u_k
               + 1/2 x_N' Q_N x_N + q_N' x_N
    subject to x_{k+1} = A_k x_k + B_k u_k + b_k,   x_0 given.

Shapes (one problem; `jax.vmap` adds a batch axis): Q (N+1, nx, nx), q (N+1, nx),
R (N, nu, nu), r (N, nu), S (N, nu, nx), A (N, nx, nx), B (N, nx, nu), b (N, nx), x0 (nx,).

`factorize` runs the backward recursion of the matrices once; `solve` reuses it for any
right-hand side (q, r, b, x0), so that an interior-point method pays one factorisation
per iteration for both its predictor and corrector. The small matrix algebra is written
out as broadcast products (`_mm`) rather than `jnp.dot`: under `vmap` these stay
element-wise and fuse, where batched tiny dot products are dispatched one by one.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


def _mm(a, b):
    """Matrix product of small matrices, a (..., n, m) @ b (..., m, p), as a fused reduction."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def _mv(a, v):
    """Matrix-vector product a (..., n, m) @ v (..., m)."""
    return jnp.sum(a * v[..., None, :], axis=-1)


def _t(a):
    return jnp.swapaxes(a, -1, -2)


def spd_inverse(m):
    """Inverse of a small symmetric positive definite matrix (n, n), n static, via a
    written-out Cholesky factorisation (no LAPACK call per matrix)."""
    n = m.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = m[j, j] - sum(L[j][k] ** 2 for k in range(j))
        L[j][j] = jnp.sqrt(d)
        for i in range(j + 1, n):
            L[i][j] = (m[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    # inverse of the lower-triangular factor, column by column
    Linv = [[jnp.zeros_like(m[0, 0])] * n for _ in range(n)]
    for j in range(n):
        Linv[j][j] = 1.0 / L[j][j]
        for i in range(j + 1, n):
            Linv[i][j] = -sum(L[i][k] * Linv[k][j] for k in range(j, i)) / L[i][i]
    Linv = jnp.stack([jnp.stack(row) for row in Linv])
    return _mm(_t(Linv), Linv)


class Factorization(NamedTuple):
    """Per-stage data of the backward recursion: P (N+1, nx, nx) cost-to-go Hessians,
    K (N, nu, nx) feedback gains, R_inv (N, nu, nu) inverses of the reduced input Hessians."""

    P: jax.Array
    K: jax.Array
    R_inv: jax.Array


def factorize(Q, R, S, A, B) -> Factorization:
    """Backward Riccati recursion of the matrices. Requires R_k + B_k' P_{k+1} B_k > 0."""

    def backward(P_next, stage):
        Q_k, R_k, S_k, A_k, B_k = stage
        BtP = _mm(_t(B_k), P_next)                        # (nu, nx)
        R_bar = R_k + _mm(BtP, B_k)
        G = S_k + _mm(BtP, A_k)                            # (nu, nx)
        R_inv = spd_inverse(R_bar)
        K = -_mm(R_inv, G)
        P = Q_k + _mm(_t(A_k), _mm(P_next, A_k)) + _mm(_t(G), K)
        P = 0.5 * (P + _t(P))
        return P, (P, K, R_inv)

    _, (P, K, R_inv) = jax.lax.scan(backward, Q[-1], (Q[:-1], R, S, A, B), reverse=True, unroll=10)
    return Factorization(jnp.concatenate([P, Q[-1:]]), K, R_inv)


def solve(fac: Factorization, q, r, A, B, b, x0):
    """Solution of the LQ problem with the factorised matrices and vectors (q, r, b, x0).

    Returns (x (N+1, nx), u (N, nu), costate (N, nx)) where costate[k] is the multiplier of
    the dynamics x_{k+1} = A_k x_k + B_k u_k + b_k (stationarity in x_{k+1}:
    ... - costate[k] + A_{k+1}' costate[k+1] = 0).
    """

    def backward(p_next, stage):
        P_next, K, R_inv, q_k, r_k, A_k, B_k, b_k = stage
        Pb = _mv(P_next, b_k) + p_next
        g_u = r_k + _mv(_t(B_k), Pb)
        p = q_k + _mv(_t(A_k), Pb) + _mv(_t(K), g_u)
        return p, (p_next, -_mv(R_inv, g_u))

    _, (p_next, k_ff) = jax.lax.scan(
        backward, q[-1], (fac.P[1:], fac.K, fac.R_inv, q[:-1], r, A, B, b), reverse=True, unroll=10)

    def forward(x, stage):
        K, k, A_k, B_k, b_k = stage
        u = _mv(K, x) + k
        return _mv(A_k, x) + _mv(B_k, u) + b_k, (x, u)

    x_N, (x, u) = jax.lax.scan(forward, x0, (fac.K, k_ff, A, B, b), unroll=10)
    x = jnp.concatenate([x, x_N[None]])
    costate = _mv(fac.P[1:], x[1:]) + p_next
    return x, u, costate
