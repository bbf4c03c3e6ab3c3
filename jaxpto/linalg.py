"""Small dense matrix algebra for stacks of stage matrices (nx, nu of a few entries).

Written out as broadcast products rather than `jnp.dot`: under `vmap` XLA's CPU backend
dispatches batched tiny dot products one by one, and hands large reductions of tiny axes to
a slow library call. `mm` is a reduction (which bounds the fusion); `mv` and `mm_sum` are sums
of element-wise products, which fuse with their neighbours. `stage` indexes a stage of a
stacked array inside a `lax.scan`. Every function broadcasts over leading axes.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax


def mm(a, b):
    """Matrix product a (..., n, m) @ b (..., m, p) as one fused reduction."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def mv(a, v):
    """Matrix-vector product a (..., n, m) @ v (..., m), as a sum of m element-wise products."""
    return sum(a[..., :, j] * v[..., j, None] for j in range(a.shape[-1]))


def mm_sum(a, b):
    """`mm` written out as a sum of element-wise products (as `mv`), for stacks of stages."""
    return sum(a[..., :, k, None] * b[..., None, k, :] for k in range(a.shape[-1]))


def transpose(a):
    """The transpose of the last two axes."""
    return jnp.swapaxes(a, -1, -2)


def symmetrize(p):
    """(p + p') / 2 of the last two axes."""
    return 0.5 * (p + transpose(p))


def stage(a, k):
    """a[k] for a traced stage index k. Stage data is indexed rather than passed to `lax.scan`
    as xs: under vmap a scan moves the stage axis of its xs in front of the batch axis, which
    copies them on every call, while this index stays a dynamic slice."""
    return lax.dynamic_index_in_dim(a, k, keepdims=False)


def spd_inverse(m):
    """Inverse of a small symmetric positive definite matrix (n, n), n static, from its lower
    triangle: for n = 2 in closed form, else via a written-out Cholesky factorisation (no
    LAPACK call per matrix)."""
    n = m.shape[-1]
    if n == 2:
        a, b, d = m[0, 0], m[1, 0], m[1, 1]
        return jnp.stack([jnp.stack([d, -b]), jnp.stack([-b, a])]) / (a * d - b * b)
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
    return mm(transpose(Linv), Linv)
