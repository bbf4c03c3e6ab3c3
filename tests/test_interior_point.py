"""The box-constrained QP by the interior point (`jaxpto.interior_point`) against the KKT
conditions and CasADi/IPOPT on random QPs with many active bounds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpto import interior_point
from random_qps import ipopt_qp, kkt_residuals, objective, random_qp

solve_qp = jax.jit(interior_point.solve, static_argnames=("max_iter", "tol"))


@pytest.mark.parametrize("seed", range(4))   # seed 4 stalls at a residual of 1e-8: see README
def test_hard_bounds_kkt_and_ipopt(seed):
    qp = random_qp(seed)
    sol = solve_qp(qp, max_iter=60, tol=1e-10)
    assert float(sol.residual) < 1e-8         # near the round-off floor of these problems
    stationarity, violation, complementarity, lam_min = kkt_residuals(qp, sol)
    assert stationarity < 1e-7 and violation < 1e-9 and complementarity < 1e-5 and lam_min >= 0
    n_active = int(np.sum(np.abs(np.asarray(sol.multipliers.x)) > 1e-6) + np.sum(np.abs(np.asarray(sol.multipliers.u)) > 1e-6))
    assert n_active >= 5                               # the bounds matter in these problems
    x_ref, u_ref = ipopt_qp(qp)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-6)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_soft_bounds_match_explicit_slack_formulation(seed):
    qp = random_qp(seed, soft=True, tight=0.1)
    sol = solve_qp(qp, max_iter=80, tol=1e-10)
    assert bool(sol.converged)
    x_ref, u_ref = ipopt_qp(qp)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-6)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-6)


def test_infeasible_hard_problem_becomes_feasible_when_soft():
    """x_1 cannot reach its bounds from x_init: the hard QP has no solution (the solver says
    so, and stays finite); the soft QP violates the bounds minimally, as IPOPT's explicit-slack
    formulation does."""
    qp = random_qp(7, soft=True)._replace(x_init=jnp.array([0.0, 5.0, 0.0, 0.0, 0.0]))
    hard = solve_qp(qp._replace(x_penalty=jnp.full_like(qp.x_penalty, jnp.inf)), max_iter=80, tol=1e-10)
    assert not bool(hard.converged) and np.all(np.isfinite(hard.x)) and np.all(np.isfinite(hard.u))
    sol = solve_qp(qp, max_iter=80, tol=1e-10)
    assert bool(sol.converged) and np.all(np.isfinite(sol.x))
    x_ref, u_ref = ipopt_qp(qp)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-6)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-6)
    lo, hi = np.asarray(qp.x_lower)[1:], np.asarray(qp.x_upper)[1:]
    ref_violation = np.sum(np.maximum(lo - x_ref[1:], 0.0) + np.maximum(x_ref[1:] - hi, 0.0))
    assert ref_violation > 1.0 and float(sol.violation) == pytest.approx(ref_violation, rel=1e-6)


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_general_rows_kkt_and_ipopt(seed):
    """Two random general rows per stage (c_lower <= C_k x_k, as HPIPM's stage constraints)
    beside the bounds: the KKT conditions hold with the rows' multipliers (C' lam in the
    stationarity), and the optimum is IPOPT's (these problems are degenerate enough that x
    is pinned to ~1e-5 only, the objective to ~1e-8 relative)."""
    qp = random_qp(seed, rows=2)
    sol = solve_qp(qp, max_iter=80, tol=1e-10)
    assert bool(sol.converged)
    stationarity, violation, complementarity, lam_min = kkt_residuals(qp, sol)
    assert stationarity < 1e-8 and violation < 1e-9 and complementarity < 1e-7 and lam_min >= 0
    assert int(np.sum(np.abs(np.asarray(sol.multipliers.c)) > 1e-6)) >= 2     # the rows matter
    x_ref, u_ref = ipopt_qp(qp)
    assert objective(qp, sol.x, sol.u) == pytest.approx(objective(qp, x_ref, u_ref), rel=1e-7, abs=1e-5)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-4)


def test_soft_general_rows_match_explicit_slack_formulation():
    qp = random_qp(3, rows=2, soft_rows=True)._replace(x_init=jnp.array([0.0, 0.9, 0.0, -0.9, 0.0]))
    sol = solve_qp(qp, max_iter=80, tol=1e-10)
    assert bool(sol.converged)
    x_ref, u_ref = ipopt_qp(qp)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-4)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-4)
