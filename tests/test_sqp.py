"""The SQP's three parts, each on its own: the QP step and its fallback policy (`qp_step`),
the merit line search (`line_search`), the termination rule (`sqp.termination_status`); and the
SQP's merit slope against finite differences."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
from jaxpto import active_set, interior_point, line_search, sqp
from jaxpto.costs import OCPParams
from jaxpto.line_search import MeritTerms
from jaxpto.model import predict_svs
from jaxpto.qp_step import QP_NOT_SOLVED, QP_SOLVED, QP_SOLVED_BY_FALLBACK, qp_step
from jaxpto.ocp import ocp_params
from random_qps import ipopt_qp, kkt_residuals, random_qp
from reference_ipopt import default_params, ocp_cost, rk4_step, rollout, separation_g

step = jax.jit(qp_step, static_argnames=("opts",))
CAPPED = jaxpto.SolverOptions(qp_active_set_iter=2, qp_max_iter=60, qp_tol=1e-10)
# the interior point's solution, with the multipliers of the active sides: a warm start
exact = jax.jit(lambda qp: interior_point.solve(qp, 80, 1e-11, active_set_multipliers=True))


# --------------------------------------------------------------------------- QP step
def test_an_unsolved_active_set_qp_goes_to_the_fallback():
    """Cold and capped at two iterations, the active-set method does not solve the QP; the
    interior point does, and the step says so. Its multipliers vanish off the bounds (they
    name the next warm start's sets)."""
    qp = random_qp(2)
    result = step(qp, None, CAPPED)
    sol = result.solution
    assert int(result.status) == QP_SOLVED_BY_FALLBACK and bool(sol.converged) and int(sol.iterations) > 2
    stationarity, violation, _, lam_min = kkt_residuals(qp, sol)
    assert stationarity < 1e-7 and violation < 1e-9 and lam_min >= 0
    x_ref, u_ref = ipopt_qp(qp)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-6)
    z = np.concatenate([np.ravel(sol.x), np.ravel(sol.u)])
    lo = np.concatenate([np.ravel(qp.x_lower.at[0].set(-np.inf)), np.ravel(qp.u_lower)])
    y = np.concatenate([np.ravel(sol.multipliers.x), np.ravel(sol.multipliers.u)])
    assert np.all(y[z - lo > 1e-3] >= 0.0)                 # no lower-side multiplier off the bound


def test_without_a_fallback_an_unsolved_qp_is_reported():
    result = step(random_qp(2), None, CAPPED.__class__(qp_active_set_iter=2, qp_fallback=None))
    assert int(result.status) == QP_NOT_SOLVED and not bool(result.solved)
    assert not bool(result.solution.converged) and int(result.solution.iterations) == 2


def test_a_warm_started_qp_is_solved_by_the_active_set_method():
    qp = random_qp(1)
    cold = step(qp, None, jaxpto.SolverOptions(qp_solver="interior_point", qp_max_iter=60, qp_tol=1e-11))
    assert int(cold.status) == QP_SOLVED
    warm = step(qp, exact(qp).multipliers, CAPPED)
    assert int(warm.status) == QP_SOLVED and int(warm.solution.iterations) == 1
    np.testing.assert_allclose(warm.solution.u, cold.solution.u, atol=1e-6)


@pytest.mark.parametrize("serial", [0, 1])
def test_batched_lanes_with_and_without_fallback_equal_their_own_steps(serial):
    """Lane 0 warm-started at its solution (no fallback), lane 1 cold and capped (falls back):
    the fallback then runs for the batch (`batching.when_any`), or for lane 1 alone
    (`qp_fallback_serial`), and each lane still gets its own solution and status."""
    warm_qp, cold_qp = random_qp(1), random_qp(2)
    start = exact(warm_qp).multipliers
    qps = jax.tree.map(lambda a, b: jnp.stack([a, b]), warm_qp, cold_qp)
    y = jax.tree.map(lambda a: jnp.stack([a, jnp.zeros_like(a)]), start)
    opts = dataclasses.replace(CAPPED, qp_fallback_serial=serial)
    batched = jax.jit(jax.vmap(lambda qp, y: qp_step(qp, y, opts)))(qps, y)
    for lane, (qp, y_lane) in enumerate([(warm_qp, start), (cold_qp, None)]):
        own = step(qp, y_lane, CAPPED)
        assert int(batched.status[lane]) == int(own.status)
        assert int(batched.solution.iterations[lane]) == int(own.solution.iterations)
        np.testing.assert_allclose(batched.solution.u[lane], own.solution.u, atol=1e-9)
        np.testing.assert_allclose(batched.solution.x[lane], own.solution.x, atol=1e-9)
    assert [int(s) for s in batched.status] == [QP_SOLVED, QP_SOLVED_BY_FALLBACK]


def test_the_fallback_can_hand_its_violated_sides_on_as_violated():
    """An infeasible QP (x_1 cannot reach its soft bounds, nor the soft rows, from x_init):
    its solution violates many sides, at the penalty's cost. The fallback solves it as IPOPT
    does either way. Warm-started with the fallback's multipliers, the active-set method
    stops after one iteration at that solution where they mark the violated sides violated
    (`qp_fallback_marks_violated`); from the interior point's own multipliers, which only
    approach the penalty, it imposes those sides and does not converge in 40 iterations."""
    qp = random_qp(3, soft=True, rows=2, soft_rows=True)._replace(x_init=jnp.array([0.0, 4.0, 0.0, 0.0, 0.0]))
    x_ref, u_ref = ipopt_qp(qp)
    warm_active_set = jax.jit(lambda qp, y: active_set.solve(qp, y, 40, 1e-10))
    for marks in (False, True):
        fallback = step(qp, None, dataclasses.replace(CAPPED, qp_fallback_marks_violated=marks))
        assert int(fallback.status) == QP_SOLVED_BY_FALLBACK and float(fallback.solution.violation) > 1.0
        np.testing.assert_allclose(fallback.solution.u, u_ref, atol=1e-6)
        warm = warm_active_set(qp, fallback.solution.multipliers)
        assert bool(warm.converged) == marks, marks
        if marks:
            assert int(warm.iterations) == 1
            np.testing.assert_allclose(warm.u, u_ref, atol=1e-6)
            np.testing.assert_allclose(warm.x, x_ref, atol=1e-6)


# --------------------------------------------------------------------------- line search
def _armijo_reference(phi, slope, steps):
    """The longest step of `steps` with phi(a) <= phi(0) + 1e-4 a min(slope, 0), else the last."""
    for k, a in enumerate(steps):
        if phi(a) <= phi(0.0) + 1e-4 * a * min(slope, 0.0):
            return k
    return len(steps) - 1


@pytest.mark.parametrize("centre", [1.5, 0.3, 0.04, 1e-5, -0.2])
def test_backtracking_takes_the_longest_armijo_step(centre):
    """On phi(a) = (a - c)^2 (slope -2c at 0), the step taken is the first of 1, 1/2, ...
    that decreases phi enough, found here by brute force; without one, the shortest."""
    phi = lambda a: (a - centre) ** 2
    steps = jnp.asarray(0.5 ** np.arange(12))
    k, aux, full = jax.jit(lambda: line_search.backtrack(lambda a: (phi(a), 2.0 * a), phi(0.0), -2.0 * centre, steps))()
    assert int(k) == _armijo_reference(phi, -2.0 * centre, np.asarray(steps))
    assert float(aux) == pytest.approx(2.0 * float(steps[int(k)]))      # the point of that step
    assert float(full) == pytest.approx(phi(1.0))                        # the full step's merit


def test_merit_is_the_exact_penalty():
    terms = MeritTerms(cost=jnp.array(3.0), defect_sum=jnp.array(0.5), violation_sum=jnp.array(0.25),
                       defect_max=jnp.array(0.4), violation_max=jnp.array(0.2))
    assert float(line_search.merit(terms, 10.0, 100.0)) == 3.0 + 5.0 + 25.0
    assert float(terms.feasibility) == 0.4


# --------------------------------------------------------------------------- termination
def _terms(defect_max, violation_max):
    return MeritTerms(jnp.array(1.0), jnp.array(0.0), jnp.array(0.0), jnp.array(defect_max), jnp.array(violation_max))


@pytest.mark.parametrize("finite, stationary, defect, violation, iteration, expected", [
    (True, True, 1e-12, 0.0, 3, sqp.CONVERGED),
    (True, True, 1e-12, 0.5, 3, sqp.INFEASIBLE),        # stationary, dynamics met, a bound not
    (True, True, 1e-3, 0.0, 3, sqp.MAX_ITER),           # stationary but the defects are not closed
    (True, False, 0.0, 0.0, 3, sqp.MAX_ITER),           # not stationary: go on
    (True, False, 0.0, 0.0, 5, sqp.MAX_ITER),           # ... until the cap
    (False, True, 0.0, 0.0, 3, sqp.FAILED),             # a non-finite value wins over everything
])
def test_termination_status(finite, stationary, defect, violation, iteration, expected):
    opts = jaxpto.SolverOptions(max_iter=5, tol_feas=1e-9)
    status = sqp.termination_status(jnp.array(finite), jnp.array(stationary), _terms(defect, violation),
                                    jnp.array(iteration), opts)
    assert int(status) == expected


# --------------------------------------------------------------------------- merit slope
def test_merit_slope_is_the_directional_derivative():
    """The slope the line search uses, grad J' d - mu |defects|_1 + rho (|viol(x + d)|_1 -
    |viol(x)|_1), is the exact-penalty merit's directional derivative along a QP step that
    meets the linearised dynamics (the defects' and violations' terms are then exact to first
    order): checked against a one-sided finite difference of the merit."""
    cfg = jaxpto.PlannerConfig.reproduction(horizon=20)
    opts = jaxpto.SolverOptions()
    x0 = jnp.array([0.0, -6.0, 0.0, 14.0, 0.0])
    svs = predict_svs(jnp.array([[25.0, -6.0, 9.0, 0.0]]), cfg.horizon, cfg.dt)
    params = OCPParams(x0, svs, jnp.array([True]), jnp.asarray(-2.0), jnp.asarray(15.0))
    rng = np.random.default_rng(0)
    xs = jnp.asarray(np.cumsum(np.tile([[1.4, 0.0, 0.0, 0.0, 0.0]], (cfg.horizon + 1, 1)), 0)
                     + np.array([0.0, -6.0, 0.0, 14.0, 0.0]) + 0.01 * rng.normal(size=(cfg.horizon + 1, 5)))
    xs = xs.at[0].set(x0)
    us = jnp.zeros((cfg.horizon, 2))
    bd = sqp.Bounds.of(cfg)
    rho, h = opts.bound_penalty, 1e-6

    @jax.jit
    def slope_and_difference(xs, us):
        model, sub = sqp.linearise(xs, us, params, cfg, opts, bd)
        qp = qp_step(sub, None, opts).solution
        terms = sqp.merit_terms(xs, us, params, cfg, bd)
        mu = 1.1 * jnp.max(jnp.abs(qp.costate))
        slope = sqp.merit_slope(model, sub, xs, qp.x, qp.u, terms, mu, opts, bd)
        merit = lambda a: line_search.merit(sqp.merit_terms(xs + a * qp.x, us + a * qp.u, params, cfg, bd), mu, rho)
        return slope, (merit(h) - merit(0.0)) / h

    slope, difference = slope_and_difference(xs, us)
    assert float(slope) < 0.0                                        # a descent direction
    assert float(difference) == pytest.approx(float(slope), rel=1e-3)


# --------------------------------------------------------------------------- merit terms
@pytest.mark.parametrize("preset", ["reproduction", "default"])
def test_merit_terms_are_the_reference_sums(preset):
    """`merit_terms` at a point that violates the dynamics, the state bounds and, in the safe
    formulation, the separation: J is the numpy reference's J (SPEC §4), the defect terms the
    sum and maximum of |F(x_k, u_k) - x_{k+1}| (the reference's RK4), the bound terms those of
    the state-bound violations on x_1..x_N, and the separation terms those of max(0, -g) over
    x_1..x_N and the SVs the OCP keeps apart (the reference's g)."""
    cfg = jaxpto.PlannerConfig.reproduction(horizon=20) if preset == "reproduction" else jaxpto.PlannerConfig(horizon=20)
    ref = default_params("default", horizon=20)                  # lambda = 5e5, as both presets
    rng = np.random.default_rng(3)
    x0 = np.array([0.0, -2.5, 0.05, 14.0, 0.1])
    svs = np.array([[12.0, -2.0, 9.0, 0.0], [5.0, -6.0, 13.0, 0.0], [-15.0, -2.0, 15.0, 0.0]])
    us = rng.uniform([-1.0, -1.0], [2.5, 1.0], size=(cfg.horizon, 2))
    xs = rollout(ref, x0, us) + 0.05 * rng.normal(size=(cfg.horizon + 1, 5))
    xs[0] = x0
    xs[8:12, 1] = -1.2                                          # above py_max = -1.5
    params = ocp_params(jnp.asarray(x0), jnp.asarray(svs), -2.0, 15.0, cfg)
    terms = sqp.merit_terms(jnp.asarray(xs), jnp.asarray(us), params, cfg, sqp.Bounds.of(cfg))

    mask = np.asarray(params.mask)
    perceived = np.asarray(params.svs[0])                       # the perceived SVs at t = 0
    assert float(terms.cost) == pytest.approx(ocp_cost(ref, xs, us, perceived, mask, -2.0, 15.0), rel=1e-10)
    defects = np.abs(np.stack([rk4_step(ref, xs[k], us[k]) for k in range(cfg.horizon)]) - xs[1:])
    lower = np.array([-np.inf, cfg.py_min, -cfg.theta_max, cfg.v_min, -cfg.omega_max])
    upper = np.array([np.inf, cfg.py_max, cfg.theta_max, cfg.v_max, cfg.omega_max])
    violation = np.maximum(lower - xs[1:], 0.0) + np.maximum(xs[1:] - upper, 0.0)
    assert violation.max() > 0.2 and defects.max() > 0.01
    np.testing.assert_allclose([terms.defect_sum, terms.defect_max], [defects.sum(), defects.max()], rtol=1e-12)
    np.testing.assert_allclose([terms.violation_sum, terms.violation_max], [violation.sum(), violation.max()],
                               rtol=1e-12)
    if not cfg.safe:
        assert terms.separation_sum is None
        return
    sep = params.separation
    g = np.array([[separation_g(ref, xs[k], np.asarray(sep.svs[k, i]), int(sep.side[i]), np)
                   for i in np.flatnonzero(np.asarray(sep.mask))] for k in range(1, cfg.horizon + 1)])
    shortfall = np.maximum(-g, 0.0)
    assert shortfall.max() > 0.1
    np.testing.assert_allclose([terms.separation_sum, terms.separation_max], [shortfall.sum(), shortfall.max()],
                               rtol=1e-9)
