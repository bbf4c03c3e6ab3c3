"""The warm-started active-set QP method against the KKT conditions, IPOPT and the interior
point: on sequences of similar QPs (as the SQP produces them), on soft bounds, and through
its interior-point fallback."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
from jaxpto import active_set
from ocp_problems import problems
from test_qp import ipopt_qp, kkt_residuals, random_qp

solve = jax.jit(active_set.solve, static_argnames=("max_iter", "tol", "fallback_max_iter"))


def perturbed(qp, seed, scale=0.05):
    """A similar QP: the gradients moved a little (as from one SQP iteration to the next)."""
    rng = np.random.default_rng(100 + seed)
    return qp._replace(q=qp.q + scale * rng.normal(size=qp.q.shape),
                       r=qp.r + scale * rng.normal(size=qp.r.shape))


def multipliers(sol):
    return sol.lam_upper - sol.lam_lower


@pytest.mark.parametrize("seed", range(4))
def test_warm_started_from_a_similar_qp_meets_kkt_and_ipopt(seed):
    first = random_qp(seed)
    start = solve(first, None, max_iter=20, tol=1e-10, fallback_max_iter=60)
    qp = perturbed(first, seed)
    sol = solve(qp, multipliers(start), max_iter=20, tol=1e-10, fallback_max_iter=60)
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
    start = solve(first, None, max_iter=20, tol=1e-10, fallback_max_iter=80)
    qp = perturbed(first, seed)
    sol = solve(qp, multipliers(start), max_iter=20, tol=1e-10, fallback_max_iter=80)
    assert bool(sol.converged) and int(sol.iterations) <= 8
    # a violated side's multiplier is the penalty
    assert np.sum(np.abs(multipliers(sol)) == 50.0) >= 1 and float(sol.violation) > 0.1
    x_ref, u_ref = ipopt_qp(qp)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-6)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-6)


def test_warm_start_at_the_solution_takes_one_iteration():
    qp = random_qp(1)
    exact = solve(qp, None, max_iter=1, tol=1e-11, fallback_max_iter=60)  # the interior point's
    again = solve(qp, multipliers(exact), max_iter=20, tol=1e-10, fallback_max_iter=60)
    assert int(again.iterations) == 1
    np.testing.assert_allclose(again.u, exact.u, atol=1e-6)


def test_unconverged_active_set_falls_back_to_the_interior_point():
    qp = random_qp(2)
    sol = solve(qp, None, max_iter=2, tol=1e-10, fallback_max_iter=60)   # cold, capped at 2
    assert int(sol.iterations) > 2 and bool(sol.converged)
    stationarity, violation, complementarity, lam_min = kkt_residuals(qp, sol)
    assert stationarity < 1e-7 and violation < 1e-9 and lam_min >= 0
    x_ref, u_ref = ipopt_qp(qp)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-6)
    # the fallback's multipliers vanish off the bounds (they name the next warm start's sets)
    z = np.concatenate([np.ravel(sol.x), np.ravel(sol.u)])
    lo = np.concatenate([np.ravel(qp.x_lower.at[0].set(-np.inf)), np.ravel(qp.u_lower)])
    assert np.all(np.asarray(sol.lam_lower)[z - lo > 1e-3] == 0.0)


def test_batched_lanes_with_and_without_fallback_equal_their_own_solves():
    # lane 0 warm-started at its solution (no fallback), lane 1 cold and capped (falls back):
    # the fallback then runs for the batch, and each lane still gets its own solution
    warm_qp, cold_qp = random_qp(1), random_qp(2)
    exact = solve(warm_qp, None, max_iter=1, tol=1e-11, fallback_max_iter=60)
    qps = jax.tree.map(lambda a, b: jnp.stack([a, b]), warm_qp, cold_qp)
    y = jnp.stack([multipliers(exact), jnp.zeros_like(multipliers(exact))])
    batched = jax.jit(jax.vmap(lambda qp, y: active_set.solve(qp, y, 2, 1e-10, 60)))(qps, y)
    for lane, (qp, y_lane) in enumerate([(warm_qp, y[0]), (cold_qp, None)]):
        own = solve(qp, y_lane, max_iter=2, tol=1e-10, fallback_max_iter=60)
        assert bool(batched.converged[lane]) and int(batched.iterations[lane]) == int(own.iterations)
        np.testing.assert_allclose(batched.u[lane], own.u, atol=1e-9)
        np.testing.assert_allclose(batched.x[lane], own.x, atol=1e-9)
    assert int(batched.iterations[0]) == 1 and int(batched.iterations[1]) > 2


@pytest.mark.parametrize("name", ["cut_in_right"])
def test_sqp_reaches_the_same_optimum_with_either_qp_solver(name):
    p = next(p for p in problems() if p["name"] == name)
    args = (p["x0"], p["svs"][p["mask"]], p["y_goal"], jaxpto.PlannerConfig())
    active = jaxpto.solve_ocp(*args, v_ref=p["v_ref"])
    interior = jaxpto.solve_ocp(*args, v_ref=p["v_ref"],
                                options=jaxpto.SolverOptions(qp_solver="interior_point"))
    assert active.status == interior.status == "converged"
    assert abs(active.cost - interior.cost) <= 1e-8 * abs(interior.cost)
    np.testing.assert_allclose(active.x, interior.x, atol=1e-5)
