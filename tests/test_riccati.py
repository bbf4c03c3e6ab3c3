"""The Riccati recursion (`jaxpto.riccati`) and the small dense algebra under it (`jaxpto.linalg`)
against dense linear algebra: the LQ problem's KKT system solved by numpy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpto import linalg, riccati
from random_qps import NU, NX, N, random_qp


def test_riccati_matches_dense_kkt_solve():
    qp = random_qp(0)
    fac = riccati.factorize(qp.Q, qp.R, qp.S, qp.A, qp.B)
    x, u, costate = riccati.solve(fac, qp.q, qp.r, qp.A, qp.B, qp.b, qp.x_init)
    # dense KKT of the equality-constrained LQ problem in z = [x_0, u_0, x_1, u_1, ..., x_N]
    P = {k: np.asarray(v) for k, v in qp._asdict().items()}
    nz = (N + 1) * NX + N * NU
    ix = lambda k: slice(k * (NX + NU), k * (NX + NU) + NX)
    iu = lambda k: slice(k * (NX + NU) + NX, (k + 1) * (NX + NU))
    H, g = np.zeros((nz, nz)), np.zeros(nz)
    for k in range(N + 1):
        H[ix(k), ix(k)], g[ix(k)] = P["Q"][k], P["q"][k]
    for k in range(N):
        H[iu(k), iu(k)], g[iu(k)] = P["R"][k], P["r"][k]
        H[iu(k), ix(k)], H[ix(k), iu(k)] = P["S"][k], P["S"][k].T
    G, h = np.zeros(((N + 1) * NX, nz)), np.zeros((N + 1) * NX)
    G[:NX, ix(0)], h[:NX] = np.eye(NX), P["x_init"]
    for k in range(N):
        rows = slice((k + 1) * NX, (k + 2) * NX)
        G[rows, ix(k)], G[rows, iu(k)], G[rows, ix(k + 1)] = P["A"][k], P["B"][k], -np.eye(NX)
        h[rows] = -P["b"][k]
    K = np.block([[H, G.T], [G, np.zeros((G.shape[0], G.shape[0]))]])
    z = np.linalg.solve(K, np.concatenate([-g, h]))
    np.testing.assert_allclose(x, np.stack([z[ix(k)] for k in range(N + 1)]), atol=1e-9)
    np.testing.assert_allclose(u, np.stack([z[iu(k)] for k in range(N)]), atol=1e-9)
    # the dynamics multipliers are the dense solution's multipliers of its dynamics rows
    np.testing.assert_allclose(costate, z[nz + NX:].reshape(N, NX), atol=1e-8)


def test_fused_sweep_equals_factorisation_and_solve():
    """`solve_lq` (vectors riding along the matrix recursion) solves the same LQ problem as
    `factorize` + `solve`, for any right-hand side."""
    qp = random_qp(3)
    fac = riccati.factorize(qp.Q, qp.R, qp.S, qp.A, qp.B)
    two_step = riccati.solve(fac, qp.q, qp.r, qp.A, qp.B, qp.b, qp.x_init)
    fused = riccati.solve_lq(qp.Q, qp.q, qp.R, qp.r, qp.S, qp.A, qp.B, qp.b, qp.x_init)
    for a, b in zip(fused, two_step):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def test_cost_to_go_is_the_optimal_value_function():
    """P_0 of the factorisation is the Hessian of the optimal cost as a function of x_0 (with
    q = r = b = 0 the optimal cost is x0' P_0 x0 / 2), checked on random initial states."""
    qp = random_qp(5)
    fac = riccati.factorize(qp.Q, qp.R, qp.S, qp.A, qp.B)
    zero = lambda a: jnp.zeros_like(a)
    rng = np.random.default_rng(0)
    for _ in range(3):
        x0 = jnp.asarray(rng.normal(size=NX))
        x, u, _ = riccati.solve(fac, zero(qp.q), zero(qp.r), qp.A, qp.B, zero(qp.b), x0)
        cost = 0.5 * (jnp.einsum("ki,kij,kj->", x, qp.Q, x) + jnp.einsum("ki,kij,kj->", u, qp.R, u)) \
            + jnp.einsum("ki,kij,kj->", u, qp.S, x[:-1])
        assert float(cost) == pytest.approx(0.5 * float(x0 @ fac.P[0] @ x0), rel=1e-10)


@pytest.mark.parametrize("n", [2, 3, 5])
def test_spd_inverse_against_numpy(n):
    rng = np.random.default_rng(n)
    M = rng.normal(size=(n, n))
    m = M @ M.T + n * np.eye(n)
    np.testing.assert_allclose(linalg.spd_inverse(jnp.asarray(m)), np.linalg.inv(m), rtol=1e-12, atol=1e-12)


def test_written_out_products_equal_einsum():
    rng = np.random.default_rng(1)
    a, b, v = rng.normal(size=(4, 3, 5)), rng.normal(size=(4, 5, 2)), rng.normal(size=(4, 5))
    np.testing.assert_allclose(linalg.mm(a, b), np.einsum("kij,kjl->kil", a, b), rtol=1e-12)
    np.testing.assert_allclose(linalg.mm_sum(a, b), np.einsum("kij,kjl->kil", a, b), rtol=1e-12)
    np.testing.assert_allclose(linalg.mv(a, v), np.einsum("kij,kj->ki", a, v), rtol=1e-12)
    np.testing.assert_array_equal(linalg.transpose(a), np.swapaxes(a, -1, -2))
    k = jax.jit(lambda a, k: linalg.stage(a, k))(jnp.asarray(a), 2)
    np.testing.assert_array_equal(k, a[2])
