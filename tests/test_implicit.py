"""Gradients of solves by implicit differentiation (`jaxpto.implicit`), against central finite
differences of converged solves and against a dense solve of the KKT system.

The finite differences are taken only where the solution is smooth: each test checks that the
active set (the multipliers' nonzero pattern) is the same at both perturbed points as at the
solution. One compiled gradient per formulation serves every problem (the SV rows are padded
to 3 with a validity mask).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
from jaxpto import sqp
from jaxpto.config import SolverOptions
from ocp_problems import initial_guesses, problems

OPTS = SolverOptions(tol_stat=1e-11, tol_feas=1e-11, qp_tol=1e-12, max_iter=100)
TUNED = ("q_py", "q_v", "r_a", "qt_py", "safety_lambda", "ell_a", "ell_b", "v_max", "a_min", "a_max",
         "omega_dot_max", "separation_margin", "rss_braking")
PROBLEMS = {p["name"]: p for p in problems()}
STEP = 1e-5   # finite-difference step, relative to each input's scale


class Loss:
    """A random linear functional of a solve's (x, u) and cost, its gradient, both compiled once."""

    def __init__(self, cfg):
        self.cfg = cfg
        key_x, key_u = jax.random.split(jax.random.PRNGKey(0))
        N = cfg.horizon
        self.w_x = jax.random.normal(key_x, (N + 1, 5))
        self.w_u = 10.0 * jax.random.normal(key_u, (N, 2))

        def loss(x0, svs, values, data):
            valid, y_goal, v_ref, xs, us = data
            r = jaxpto.solve_ocp_fn(x0, svs, y_goal, v_ref, (xs, us), cfg, OPTS, values, valid)
            value = jnp.sum(self.w_x * r.x) + jnp.sum(self.w_u * r.u) + 1e-6 * r.cost
            return value, r

        # one compiled program per formulation: the finite differences use its values
        self.value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2), has_aux=True))

    def loss(self, x0, svs, values, data):
        """(loss, SQPResult)."""
        return self.value_and_grad(x0, svs, values, data)[0]

    def grad(self, x0, svs, values, data):
        """((d/dx0, d/dsvs, d/dvalues), SQPResult)."""
        (_, r), g = self.value_and_grad(x0, svs, values, data)
        return g, r

    def point(self, problem):
        """(x0, svs, values, data) at a converged solution of `problem` (data holds it as the
        initial guess of the perturbed solves)."""
        x0, svs = jnp.asarray(problem["x0"]), jnp.asarray(problem["svs"])
        values = {k: jnp.asarray(v) for k, v in self.cfg.tunable().items() if k in TUNED}
        xs, us = initial_guesses(x0, problem["y_goal"], problem["v_ref"], self.cfg)
        data = (jnp.asarray(problem["mask"]), problem["y_goal"], problem["v_ref"], xs[0], us[0])
        _, r = self.loss(x0, svs, values, data)
        assert sqp.STATUS_NAMES[int(r.status)] == "converged"
        return x0, svs, values, data[:3] + (r.x, r.u), r


def _pattern(r):
    return [np.asarray(m != 0.0) for m in r.multipliers if m is not None]


@pytest.fixture(scope="module")
def paper_loss():
    return Loss(jaxpto.PlannerConfig.reproduction())


@pytest.fixture(scope="module")
def safe_loss():
    return Loss(jaxpto.PlannerConfig())


def _directional_check(loss: Loss, problem, seed):
    """g . v against the central difference of the loss along a random direction v."""
    x0, svs, values, data, r = loss.point(problem)
    (g_x0, g_svs, g_values), _ = loss.grad(x0, svs, values, data)
    rng = np.random.default_rng(seed)
    v_x0 = rng.normal(size=5) * np.array([1.0, 0.1, 0.01, 0.1, 0.01])
    v_svs = rng.normal(size=(3, 4)) * np.array([1.0, 0.1, 0.1, 0.01]) * problem["mask"][:, None]
    v_values = {k: rng.normal() * abs(float(v)) for k, v in values.items()}
    predicted = (np.dot(g_x0, v_x0) + np.sum(g_svs * v_svs) + sum(g_values[k] * v_values[k] for k in values))

    def at(t):
        vals = {k: values[k] + t * v_values[k] for k in values}
        value, rt = loss.loss(x0 + t * v_x0, svs + t * v_svs, vals, data)
        assert sqp.STATUS_NAMES[int(rt.status)] == "converged"
        return float(value), _pattern(rt)

    (plus, pat_plus), (minus, pat_minus) = at(STEP), at(-STEP)
    for a, b, c in zip(_pattern(r), pat_plus, pat_minus):
        assert np.array_equal(a, b) and np.array_equal(a, c), "the active set changed within the step"
    numeric = (plus - minus) / (2 * STEP)
    assert abs(predicted - numeric) <= 1e-5 * abs(numeric), (predicted, numeric)
    return r


# problems whose solutions have active bounds are marked by the number they have
PAPER_CASES = ["lead_close_keep", "lc_into_occupied_lane", "edge_right_lead", "edge_left_merge",
               "standstill_blocked", "zero_sv_double_lc", "fast_behind_keep", "yawing_reverse"]


@pytest.mark.parametrize("name", PAPER_CASES)
def test_gradient_matches_finite_differences_in_the_papers_formulation(paper_loss, name):
    _directional_check(paper_loss, PROBLEMS[name], seed=1)


def test_the_checked_paper_problems_include_active_bounds(paper_loss):
    active = [sum(int(np.sum(p)) for p in _pattern(paper_loss.point(PROBLEMS[n])[-1])) for n in PAPER_CASES]
    assert sum(a > 10 for a in active) >= 4, active


SAFE_CASES = ["lc_into_occupied_lane", "edge_left_merge", "cut_in_right", "edge_right_lead"]


@pytest.mark.parametrize("name", SAFE_CASES)
def test_gradient_matches_finite_differences_with_separation_constraints(safe_loss, name):
    r = _directional_check(safe_loss, PROBLEMS[name], seed=2)
    assert np.any(r.multipliers.c != 0.0), "no separation constraint is active"


def test_the_gradient_in_x0_solves_the_dense_kkt_system(paper_loss):
    """The loss's gradient in x0 (implicit: Riccati sweeps on the stage blocks) against the
    chain rule with dz/dx0 from numpy's solve of the dense KKT matrix [[H, G'], [G, 0]] (the
    exact Hessian of the Lagrangian, the dynamics and the active bounds as rows)."""
    problem = PROBLEMS["standstill_blocked"]       # 47 active bounds
    cfg = paper_loss.cfg
    x0, svs, values, data, r = paper_loss.point(problem)
    (g_x0, _, _), _ = paper_loss.grad(x0, svs, values, data)
    valid, y_goal, v_ref = data[:3]
    params = jaxpto.ocp.ocp_params(x0, svs, y_goal, v_ref, cfg, valid)
    N = cfg.horizon
    split = lambda z, x0: (jnp.concatenate([x0[None], z[:5 * N].reshape(N, 5)]), z[5 * N:].reshape(N, 2))
    y = jnp.concatenate([r.multipliers.x[1:].ravel(), r.multipliers.u.ravel()])
    active = np.asarray(y != 0.0)
    cost = lambda z, x0: jaxpto.costs.objective(*split(z, x0), params._replace(x0=x0), cfg)

    def lagrangian(z, x0):
        return cost(z, x0) + jnp.sum(r.costate * sqp.defects(*split(z, x0), cfg.dt)) + jnp.sum(y * z)

    def constraints(z, x0):
        return jnp.concatenate([sqp.defects(*split(z, x0), cfg.dt).ravel(), z[active]])

    z = jnp.concatenate([r.x[1:].ravel(), r.u.ravel()])
    H, H_x0 = (np.asarray(J) for J in jax.jit(jax.jacfwd(jax.grad(lagrangian), argnums=(0, 1)))(z, x0))
    G, G_x0 = (np.asarray(J) for J in jax.jit(jax.jacfwd(constraints, argnums=(0, 1)))(z, x0))
    m = G.shape[0]
    K = np.block([[H, G.T], [G, np.zeros((m, m))]])
    dz_dx0 = -np.linalg.solve(K, np.vstack([H_x0, G_x0]))[:z.size]                 # (n, 5)
    w_z = np.concatenate([np.asarray(paper_loss.w_x[1:]).ravel(), np.asarray(paper_loss.w_u).ravel()])
    dcost = [np.asarray(d) for d in jax.grad(cost, argnums=(0, 1))(z, x0)]
    expected = (np.asarray(paper_loss.w_x[0]) + dz_dx0.T @ w_z + 1e-6 * (dcost[1] + dz_dx0.T @ dcost[0]))
    np.testing.assert_allclose(g_x0, expected, rtol=1e-8, atol=1e-8 * np.max(np.abs(expected)))


def test_unknown_tunable_names_are_refused():
    cfg = jaxpto.PlannerConfig()
    with pytest.raises(ValueError, match="not tunable.*horizon"):
        cfg.with_values({"horizon": 3.0})


def test_a_failed_solve_passes_a_zero_gradient_not_nan(paper_loss):
    x0, svs, values, data, _ = paper_loss.point(PROBLEMS["one_sv"])
    (g_x0, g_svs, g_values), r = paper_loss.grad(x0.at[3].set(jnp.nan), svs, values, data)
    assert sqp.STATUS_NAMES[int(r.status)] == "failed"
    for g in (g_x0, g_svs, *g_values.values()):
        assert np.all(np.asarray(g) == 0.0)
