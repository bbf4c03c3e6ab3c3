"""`solve_ocp` against an independent NLP solver (CasADi + IPOPT, tests/reference_ipopt.py)
on diverse problems (tests/ocp_problems.py), for both presets.

These problems have several local optima (SPEC §5 notes; IPOPT from one start often
misses the best known one). Each problem is checked three ways:
- our optimum is a local optimum IPOPT agrees with: IPOPT started from it (without pushing
  the start off its active bounds, which would move it into another basin) does not lower
  the objective by more than 1e-6 relative; and it is feasible to 1e-6 (independent check);
- it is at least as good as the best of IPOPT's solves from our starts and its default one,
  to 1e-6 relative, in at least 80 % of the problems.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
from jaxpto.costs import barrier
from jaxpto.model import predict_svs
from jaxpto.ocp import _solve_starts
from ocp_problems import initial_guesses, problems
from reference_ipopt import IpoptOCP, default_params, max_violation

PROBLEMS = problems()
PRESETS = {"default": jaxpto.PlannerConfig.reproduction(), "paper": jaxpto.PlannerConfig.paper()}


@pytest.fixture(scope="module", params=list(PRESETS))
def comparison(request):
    """For every problem: our solution, IPOPT from our solution, IPOPT's best start."""
    preset = request.param
    cfg, ref_cfg = PRESETS[preset], default_params(preset)
    ipopt = IpoptOCP(ref_cfg)
    polish = IpoptOCP(ref_cfg, extra_options={"bound_push": 1e-12, "bound_frac": 1e-12})
    rows = []
    for p in PROBLEMS:      # every problem's three SV rows, the masked ones invalid: one compile
        ours = jaxpto.solve_ocp(p["x0"], p["svs"], p["y_goal"], cfg, v_ref=p["v_ref"], valid=p["mask"])
        polished = polish.solve(p["x0"], p["svs"], p["mask"], p["y_goal"], p["v_ref"], init=(ours.x, ours.u))
        xs, us = initial_guesses(jnp.asarray(p["x0"]), p["y_goal"], p["v_ref"], cfg)
        best, _ = ipopt.solve_multistart(p["x0"], p["svs"], p["mask"], p["y_goal"], p["v_ref"],
                                         [(np.asarray(a), np.asarray(b)) for a, b in zip(xs, us)])
        rows.append(dict(name=p["name"], ours=ours, polished=polished, best=best,
                         violation=max_violation(ref_cfg, ours.x, ours.u, p["x0"])))
    return preset, rows


def test_converged_feasible_local_optima(comparison):
    preset, rows = comparison
    for row in rows:
        ours = row["ours"]
        assert ours.status == "converged", (preset, row["name"], ours.status)
        assert row["violation"] <= 1e-6, (preset, row["name"], row["violation"])
        assert row["polished"]["success"]
        assert row["polished"]["cost"] >= ours.cost * (1 - 1e-6), (preset, row["name"])


def test_reaches_the_best_known_optimum(comparison):
    preset, rows = comparison
    best = [row["ours"].cost <= row["best"]["cost"] * (1 + 1e-6) for row in rows]
    assert len(rows) >= 8
    assert np.mean(best) >= 0.8, (preset, [r["name"] for r, ok in zip(rows, best) if not ok])


def test_an_optimum_as_initial_guess_stays_the_optimum():
    """`init=`: started from its own converged solution, solve_ocp is done in one or two
    iterations (the first confirms stationarity) at the same cost, from the one start given."""
    cfg, p = PRESETS["default"], PROBLEMS[0]
    args = (p["x0"], p["svs"], p["y_goal"], cfg)
    ours = jaxpto.solve_ocp(*args, v_ref=p["v_ref"], valid=p["mask"])
    again = jaxpto.solve_ocp(*args, v_ref=p["v_ref"], init=(ours.x, ours.u), valid=p["mask"])
    assert ours.status == again.status == "converged" and again.iterations <= 2 and again.start == 0
    assert len(again.start_costs) == 1
    assert again.cost == pytest.approx(ours.cost, rel=1e-9)
    np.testing.assert_allclose(again.x, ours.x, atol=1e-6)


def test_invalid_rows_are_not_there():
    """`valid=`: padding svs with invalid rows solves the same problem as the real rows alone
    (masked SVs cost exactly zero), so a fixed-size array avoids recompiling."""
    p = next(p for p in PROBLEMS if not all(p["mask"]))
    cfg = PRESETS["default"]
    padded = jaxpto.solve_ocp(p["x0"], p["svs"], p["y_goal"], cfg, v_ref=p["v_ref"], valid=p["mask"])
    alone = jaxpto.solve_ocp(p["x0"], p["svs"][p["mask"]], p["y_goal"], cfg, v_ref=p["v_ref"])
    assert padded.status == alone.status and padded.cost == pytest.approx(alone.cost, rel=1e-12)
    np.testing.assert_allclose(padded.x, alone.x, rtol=1e-12, atol=1e-12)


def _three_rows(svs):
    """svs (n <= 3, 4) padded to three rows with invalid ones (`valid=`): the tests below,
    which solve in the default (safe) formulation, share one compiled program."""
    svs = np.asarray(svs, float)
    return np.concatenate([svs, np.zeros((3 - len(svs), 4))]), np.arange(3) < len(svs)


def test_an_sv_on_the_ev_gives_a_finite_solution_and_says_it_is_infeasible():
    """An SV centred on the EV at its speed: no plan can separate them, and the solve says so
    (status "infeasible", the violation reported) instead of failing or returning NaN."""
    svs, valid = _three_rows([[0.0, -6.0, 15.0, 0.0]])                  # SV centre on the EV
    sol = jaxpto.solve_ocp(np.array([0.0, -6.0, 0.0, 15.0, 0.0]), svs, -6.0, valid=valid)
    assert sol.status == "infeasible" and sol.separation > 0.1
    assert np.all(np.isfinite(sol.x)) and np.isfinite(sol.cost)
    assert sol.x.shape == (51, 5) and sol.u.shape == (50, 2) and isinstance(sol.iterations, int)


def test_outside_the_bounds_is_infeasible_by_the_least_possible_violation():
    """From v = 25 > v_max = 24 even braking at a_min leaves v_1 = 25 - 1.5 * 0.1 = 24.85:
    no plan meets the state bounds, so the status is `infeasible`, and the exact penalty
    finds the least violation, 0.85 at k = 1, by braking as hard as possible (the other
    bounds are violated less: theta_1 >= 0.3 - 2 * 0.1^2 / 2 = 0.29, 0.063 above its bound)."""
    x0 = np.array([0.0, -11.0, 0.3, 25.0, 0.0])
    svs, valid = _three_rows([[200.0, -2.0, 10.0, 0.0]])
    sol = jaxpto.solve_ocp(x0, svs, -6.0, valid=valid)
    assert sol.status == "infeasible" and set(sol.start_status) == {"infeasible"}
    assert sol.feasibility == pytest.approx(0.85, abs=1e-9)
    assert sol.u[0, 0] == pytest.approx(-1.5, abs=1e-9)
    assert np.all(np.isfinite(sol.x)) and np.isfinite(sol.cost)


def test_the_sqp_reaches_the_same_optimum_with_either_qp_solver():
    """The SQP with the active-set QP (default) and with the interior point alone, from the
    same starts, on a problem with active bounds: the same optimum."""
    p = next(p for p in PROBLEMS if p["name"] == "cut_in_right")
    args = (p["x0"], p["svs"], p["y_goal"], PRESETS["default"])
    active = jaxpto.solve_ocp(*args, v_ref=p["v_ref"], valid=p["mask"])
    interior = jaxpto.solve_ocp(*args, v_ref=p["v_ref"], valid=p["mask"],
                                options=jaxpto.SolverOptions(qp_solver="interior_point"))
    assert active.status == interior.status == "converged"
    assert abs(active.cost - interior.cost) <= 1e-8 * abs(interior.cost)
    np.testing.assert_allclose(active.x, interior.x, atol=1e-5)


def test_tunable_values_are_inputs_of_one_compiled_program():
    """values={"safety_lambda": lam} solves the OCP of cfg.replace(safety_lambda=lam), and a
    sweep over lam compiles one program (notebook 03's problem: it loads that program); bad
    names and numbers are refused before anything is compiled."""
    cfg = jaxpto.PlannerConfig.reproduction()
    x0 = np.array([40.0, -6.0, 0.0, 15.0, 0.0])
    svs = np.array([[65.0, -6.0, 8.0, 0.0], [45.0, -2.0, 9.0, 0.0], [30.0, -10.0, 9.5, 0.0]])
    solve_at = lambda lam: jaxpto.solve_ocp(x0, svs, -6.0, cfg, v_ref=15.0, values={"safety_lambda": lam})
    swept = {5.0: solve_at(5.0)}
    compiled = _solve_starts._cache_size()
    swept.update({lam: solve_at(lam) for lam in (5e4, 5e5)})
    assert _solve_starts._cache_size() == compiled
    fixed = jaxpto.solve_ocp(x0, svs, -6.0, cfg.replace(safety_lambda=5.0), v_ref=15.0)
    assert swept[5.0].status == fixed.status == "converged"
    assert swept[5.0].cost == pytest.approx(fixed.cost, rel=1e-9)
    np.testing.assert_allclose(swept[5.0].x, fixed.x, atol=1e-6)
    # a larger weight keeps the plan further from the SVs (the smallest barrier value h over
    # the horizon grows): the values do take effect
    prediction = predict_svs(jnp.asarray(svs), cfg.horizon, cfg.dt)
    min_h = {lam: float(jnp.min(barrier(jnp.asarray(s.x)[:, None, :], prediction, cfg.ellipse)))
             for lam, s in swept.items()}
    assert min_h[5.0] < min_h[5e4] < min_h[5e5], min_h
    with pytest.raises(ValueError, match="not tunable"):
        jaxpto.solve_ocp(x0, svs, -6.0, cfg, values={"horizon": 40})
    with pytest.raises(ValueError, match="safety_lambda"):
        jaxpto.solve_ocp(x0, svs, -6.0, cfg, values={"safety_lambda": -1.0})
    with pytest.raises(ValueError, match="safety_lambda"):
        jaxpto.solve_ocp(x0, svs, -6.0, cfg, values={"safety_lambda": float("nan")})
