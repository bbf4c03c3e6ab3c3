"""The warm-started active-set QP method against the KKT conditions, IPOPT and the interior
point: on sequences of similar QPs (as the SQP produces them) and on soft bounds. (Its
fallback, the policy of `qp_step`: tests/test_sqp.py.)"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpto import active_set, interior_point
from random_qps import ipopt_qp, kkt_residuals, objective, random_qp

solve = jax.jit(active_set.solve, static_argnames=("max_iter", "tol"))
# the interior point's solution, with the multipliers of the active sides: a warm start
exact = jax.jit(lambda qp: interior_point.solve(qp, 80, 1e-11, active_set_multipliers=True))


def perturbed(qp, seed, scale=0.05):
    """A similar QP: the gradients moved a little (as from one SQP iteration to the next)."""
    rng = np.random.default_rng(100 + seed)
    return qp._replace(q=qp.q + scale * rng.normal(size=qp.q.shape),
                       r=qp.r + scale * rng.normal(size=qp.r.shape))


def multipliers(sol):
    return np.concatenate([np.ravel(sol.multipliers.x), np.ravel(sol.multipliers.u)])


@pytest.mark.parametrize("seed", range(4))
def test_warm_started_from_a_similar_qp_meets_kkt_and_ipopt(seed):
    first = random_qp(seed)
    start = exact(first)
    qp = perturbed(first, seed)
    sol = solve(qp, start.multipliers, max_iter=20, tol=1e-10)
    assert bool(sol.converged) and int(sol.iterations) <= 6     # no fallback: a few set changes
    stationarity, violation, complementarity, lam_min = kkt_residuals(qp, sol)
    assert stationarity < 1e-7 and violation < 1e-9 and complementarity < 1e-8 and lam_min >= 0
    assert int(np.sum(multipliers(sol) != 0)) >= 5               # the bounds matter
    x_ref, u_ref = ipopt_qp(qp)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-6)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 4])
def test_soft_bounds_warm_started_match_explicit_slack_formulation(seed):
    # x_1 cannot reach its bounds from this x_init: the first states violate them
    first = random_qp(seed, soft=True, tight=1.0)._replace(x_init=jnp.array([0.0, 1.5, 0.0, 0.0, 0.0]))
    start = exact(first)
    qp = perturbed(first, seed)
    sol = solve(qp, start.multipliers, max_iter=20, tol=1e-10)
    assert bool(sol.converged) and int(sol.iterations) <= 8
    # a violated side's multiplier is the penalty
    assert np.sum(np.abs(multipliers(sol)) == 50.0) >= 1 and float(sol.violation) > 0.1
    x_ref, u_ref = ipopt_qp(qp)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-6)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-6)


def test_warm_start_at_the_solution_takes_one_iteration():
    qp = random_qp(1)
    start = exact(qp)
    again = solve(qp, start.multipliers, max_iter=20, tol=1e-10)
    assert int(again.iterations) == 1 and bool(again.converged)
    np.testing.assert_allclose(again.u, start.u, atol=1e-6)


def test_a_capped_cold_start_reports_not_converged():
    """From nothing, two iterations do not find the active set of a QP with many active
    bounds: the method says so (and stays finite); its caller decides what follows."""
    sol = solve(random_qp(2), None, max_iter=2, tol=1e-10)
    assert not bool(sol.converged) and int(sol.iterations) == 2
    assert np.all(np.isfinite(sol.x)) and np.isfinite(float(sol.residual))


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_general_rows_warm_started_meet_kkt_and_ipopt(seed):
    """With general rows beside the bounds, warm-started from a similar QP's multipliers
    (rows included): the rows' augmented-Lagrangian terms (sigma c c') hold the active ones."""
    first = random_qp(seed, rows=2)
    start = exact(first)
    qp = perturbed(first, seed)
    sol = solve(qp, start.multipliers, max_iter=20, tol=1e-10)
    assert bool(sol.converged) and int(sol.iterations) <= 8
    stationarity, violation, complementarity, lam_min = kkt_residuals(qp, sol)
    assert stationarity < 1e-7 and violation < 1e-9 and complementarity < 1e-8 and lam_min >= 0
    x_ref, u_ref = ipopt_qp(qp)
    assert objective(qp, sol.x, sol.u) == pytest.approx(objective(qp, x_ref, u_ref), rel=1e-7, abs=1e-5)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-4)
