"""The planner's interface (SPEC §10): shapes, warm starts through lax.scan, no
recompilation, real-time mode, hostile input and validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
from jaxpto import ocp as ocp_module
from jaxpto import planner as planner_module
from jaxpto.model import rk4_step
from jaxpto.qp import StageVectors
from jaxpto.sqp import shift_multipliers
from reference_ipopt import rk4_step as reference_rk4

X0 = np.array([0.0, -6.0, 0.0, 15.0, 0.0])
SVS = np.array([[25.0, -6.0, 9.0, 0.0], [10.0, -2.0, 12.0, 0.0], [-8.0, -10.0, 14.0, 0.0],
                [80.0, -6.0, 9.0, 0.0]])


@pytest.fixture(scope="module")
def pto3():
    return jaxpto.Planner(jaxpto.PlannerConfig.reproduction(), "pto3")


@pytest.fixture(scope="module")
def first_step(pto3):
    memory = pto3.init(X0)
    return pto3.step(memory, X0, SVS)


def test_plan_shapes_and_consistency(pto3, first_step):
    plan, memory = first_step
    B, N = 3, pto3.cfg.horizon
    assert plan.x.shape == (B, N + 1, 5) and plan.u.shape == (B, N, 2) and plan.u0.shape == (2,)
    assert plan.status.shape == plan.admissible.shape == plan.cost.shape == (B,)
    np.testing.assert_array_equal(plan.u0, plan.u[plan.choice, 0])
    np.testing.assert_allclose(plan.x[:, 0], np.tile(X0, (B, 1)))
    assert set(np.asarray(plan.status)) <= {0, 1} and np.all(np.isfinite(plan.x))
    assert float(memory.y_prev) == float(plan.y_goal)
    # the perceived SVs are the three nearest; the far one (index 3) is not perceived
    assert sorted(np.asarray(plan.perceived_index)) == [0, 1, 2]


def test_memory_is_the_shifted_plan(pto3, first_step):
    """Every candidate's warm start is its plan one step on: states and inputs drop the first
    stage, the last input is repeated and the last state propagated by RK4 (the reference's
    numpy RK4). (The multipliers' shift: the next test.)"""
    plan, memory = first_step
    cfg = pto3.cfg
    np.testing.assert_array_equal(memory.x[:, :-1], plan.x[:, 1:])
    np.testing.assert_array_equal(memory.u[:, :-1], plan.u[:, 1:])
    np.testing.assert_array_equal(memory.u[:, -1], plan.u[:, -1])
    for b in range(pto3.n_candidates):
        np.testing.assert_allclose(memory.x[b, -1], reference_rk4(cfg, plan.x[b, -1], plan.u[b, -1]),
                                   rtol=1e-12, atol=1e-12)
    assert all(np.all(np.isfinite(y)) for y in jax.tree.leaves(memory.multipliers))


def test_shift_multipliers_moves_every_stage_one_step():
    N = 4
    y_x, y_u = np.arange((N + 1) * 5.0).reshape(N + 1, 5), 100 + np.arange(N * 2.0).reshape(N, 2)
    shifted = shift_multipliers(StageVectors(jnp.asarray(y_x), jnp.asarray(y_u)))
    np.testing.assert_array_equal(shifted.x, np.concatenate([y_x[1:], y_x[-1:]]))   # stage k gets k + 1's
    np.testing.assert_array_equal(shifted.u, np.concatenate([y_u[1:], y_u[-1:]]))
    batch = shift_multipliers(jax.tree.map(lambda a: jnp.stack([a, a]), StageVectors(jnp.asarray(y_x), jnp.asarray(y_u))))
    np.testing.assert_array_equal(batch.x[1], shifted.x)                            # leading batch axes
    np.testing.assert_array_equal(batch.u[1], shifted.u)


def test_a_failed_candidate_reports_failed_with_a_finite_plan_and_restarts_cold(pto3):
    """Non-finite data (here the nearest SV's speed, so its prediction) fails every
    candidate at its first QP: the status says so, the plan stays finite (the last finite
    iterate, the warm start), the cost is inf, never NaN, and the next warm start is the
    cold one from the next state."""
    svs = SVS.copy()
    svs[0, 2] = np.nan
    # the validated step rejects NaN: call its compiled program directly
    plan, memory = planner_module._plan_step_jit(pto3.init(X0), X0, svs, jnp.asarray(pto3.targets), pto3.cfg,
                                                 pto3.options, np.ones(len(svs), bool))
    assert [jaxpto.STATUS_NAMES[int(s)] for s in plan.status] == ["failed"] * pto3.n_candidates
    for name in ("x", "u", "u0"):
        assert np.all(np.isfinite(getattr(plan, name))), name
    assert np.all(np.isposinf(plan.cost))
    fresh = planner_module.cold_memory(plan.x[plan.choice, 1], jnp.asarray(pto3.targets), 0.0, pto3.cfg)
    np.testing.assert_allclose(memory.x, fresh.x, rtol=1e-12, atol=1e-12)     # round-off: jit vs eager
    np.testing.assert_allclose(memory.u, fresh.u, rtol=1e-12, atol=1e-12)
    assert not np.any(memory.multipliers.x) and not np.any(memory.multipliers.u)


def test_step_fn_in_scan_equals_python_loop_without_recompiling(pto3):
    """The pure step in a jitted lax.scan and the validated step called from Python plan the
    same, and the validated one compiles once, with valid given or not."""
    svs = jnp.asarray(SVS)

    def closed_loop_step(carry, _):
        x, memory = carry
        plan, memory = pto3.step_fn(memory, x, svs)
        return (rk4_step(x, plan.u0, 0.1), memory), plan.u0

    _, u_scan = jax.jit(lambda m: jax.lax.scan(closed_loop_step, (jnp.asarray(X0), m), None, length=3))(
        pto3.init(X0))
    memory, x = pto3.init(X0), jnp.asarray(X0)
    pto3.step(memory, x, SVS)                                   # compiled once
    size = planner_module._plan_step_jit._cache_size()
    for k in range(3):
        valid = np.ones(len(SVS), bool) if k == 1 else None     # all rows real: the same program
        plan, memory = pto3.step(memory, x, SVS, valid=valid)
        np.testing.assert_allclose(plan.u0, u_scan[k], rtol=1e-9, atol=1e-9)
        x = rk4_step(x, plan.u0, 0.1)
    assert planner_module._plan_step_jit._cache_size() == size  # same shapes: no recompilation


def test_default_options_follow_the_formulation_and_the_backend(monkeypatch):
    """Planner(cfg) plans with PLANNER_OPTIONS, but for the safe formulation on a CPU, where the
    QP fallback runs serial for up to two candidates (`when_any` keeps a batch of one batched);
    options given are kept."""
    safe, paper = jaxpto.PlannerConfig(), jaxpto.PlannerConfig.reproduction()
    serial = lambda cfg, name="pto3", **kw: jaxpto.Planner(cfg, name, **kw).options.qp_fallback_serial
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert (serial(safe), serial(safe, "pto6"), serial(safe, "pto1"), serial(paper)) == (2, 2, 2, 0)
    assert serial(safe, [(-6.0, 15.0), (-2.0, 15.0)]) == 2
    assert serial(safe, options=jaxpto.SolverOptions()) == 0
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert (serial(safe), serial(paper)) == (0, 0)
    assert jaxpto.Planner(safe, "pto3").options == planner_module.PLANNER_OPTIONS


def test_values_replace_the_config_in_one_compiled_step(pto3, first_step):
    """step(values={"safety_lambda": 5e5}) from the paper's lambda = 5 plans as the fixture's
    planner (lambda = 5e5 in its config); another value runs in the same program and brings
    the plans closer to the SVs; values are checked as a config's fields."""
    paper = jaxpto.Planner(pto3.cfg.replace(safety_lambda=5.0), "pto3")
    memory = paper.init(X0)
    swept, _ = paper.step(memory, X0, SVS, values={"safety_lambda": 5e5})
    compiled = planner_module._plan_step_jit._cache_size()
    weak, _ = paper.step(memory, X0, SVS, values={"safety_lambda": 5.0})
    assert planner_module._plan_step_jit._cache_size() == compiled
    plan = first_step[0]
    np.testing.assert_allclose(swept.x, plan.x, rtol=1e-8, atol=1e-8)
    assert int(swept.choice) == int(plan.choice)
    assert np.all(weak.min_h <= swept.min_h + 1e-9) and np.any(weak.min_h < swept.min_h - 1e-3)
    with pytest.raises(ValueError, match="not tunable"):
        paper.step(memory, X0, SVS, values={"horizon": 10})
    with pytest.raises(ValueError, match="safety_lambda"):
        paper.step(memory, X0, SVS, values={"safety_lambda": -1.0})


def test_real_time_mode_does_one_iteration_which_solves_a_linear_quadratic_problem():
    """One Gauss-Newton iteration is exact where the OCP is linear-quadratic: in its lane
    centre, heading straight and alone, the EV's plan is longitudinal (px' = v, v' = a; py
    stays at the centre, heading and yaw rate at 0), and J = sum_{k<N} q_v (v_k - v_ref)^2
    + r_a a_k^2. So the real-time mode's single iteration, from the cold guess, is that
    least-squares problem's solution, computed here in numpy (no bound active)."""
    cfg = jaxpto.PlannerConfig.reproduction()
    rti = jaxpto.Planner(cfg, "pto1", options=jaxpto.SolverOptions.real_time())
    x0 = np.array([0.0, -6.0, 0.0, 14.0, 0.0])
    plan, _ = rti.step(rti.init(x0), x0, np.zeros((0, 4)))
    assert int(plan.iterations[0]) == 1

    N, dt, v_ref = cfg.horizon, cfg.dt, cfg.v_goal
    speeds = np.tril(np.ones((N, N)), -1) * dt           # v_k - v_0 for k < N, in a_0..a_{N-1}
    lsq = np.vstack([np.sqrt(cfg.q_v) * speeds, np.sqrt(cfg.r_a) * np.eye(N)])
    rhs = np.concatenate([np.sqrt(cfg.q_v) * (v_ref - x0[3]) * np.ones(N), np.zeros(N)])
    a = np.linalg.lstsq(lsq, rhs, rcond=None)[0]
    assert cfg.a_min < a.min() and a.max() < cfg.a_max
    v = x0[3] + dt * np.concatenate([[0.0], np.cumsum(a)])
    px = x0[0] + dt * np.concatenate([[0.0], np.cumsum(v[:-1] + 0.5 * dt * a)])
    np.testing.assert_allclose(plan.u[0, :, 0], a, atol=1e-7)
    np.testing.assert_allclose(plan.x[0, :, 3], v, atol=1e-8)
    np.testing.assert_allclose(plan.x[0, :, 0], px, atol=1e-7)
    lateral = np.asarray(plan.x[0])[:, [1, 2, 4]]           # py, theta, omega
    np.testing.assert_allclose(lateral, np.tile([-6.0, 0.0, 0.0], (N + 1, 1)), atol=1e-9)
    np.testing.assert_allclose(plan.u[0, :, 1], 0.0, atol=1e-9)


@pytest.mark.parametrize("case", ["sv_on_top", "no_svs", "many_svs", "outside_bounds", "standstill"])
def test_hostile_but_valid_input_gives_a_finite_plan(pto3, case):
    x, svs = X0.copy(), SVS
    if case == "sv_on_top":         # on the EV; three far away (the fixture's four rows: no new compile)
        svs = np.array([[0.0, -6.0, 15.0, 0.0], [200.0, -2.0, 10.0, 0.0], [-200.0, -10.0, 10.0, 0.0],
                        [300.0, -6.0, 9.0, 0.0]])
    elif case == "no_svs":
        svs = np.zeros((0, 4))
    elif case == "many_svs":
        rng = np.random.default_rng(0)
        svs = np.column_stack([rng.uniform(-100, 200, 40), rng.choice([-10.0, -6.0, -2.0], 40),
                               rng.uniform(5, 15, 40), np.zeros(40)])
    elif case == "outside_bounds":
        x = np.array([0.0, -11.0, 0.3, 25.0, 0.0])
    elif case == "standstill":
        x = np.array([0.0, -6.0, 0.0, 0.0, 0.0])
    plan, memory = pto3.step(pto3.init(x), x, svs)
    assert np.all(np.isfinite(plan.x)) and np.all(np.isfinite(plan.u)) and np.all(np.isfinite(memory.x))
    names = {jaxpto.STATUS_NAMES[int(s)] for s in plan.status}
    assert "failed" not in names                           # valid data never fails
    lo, hi = np.array([-1.5, -2.0]), np.array([3.0, 2.0])
    assert np.all(plan.u >= lo - 1e-9) and np.all(plan.u <= hi + 1e-9)    # inputs always in bounds
    if case == "outside_bounds":
        # v = 25 > v_max: the state bounds cannot hold at once, and every candidate brakes
        # as hard as it can first
        assert "converged" not in names
        np.testing.assert_allclose(plan.u[:, 0, 0], -1.5, atol=1e-6)
    if case == "standstill":
        assert np.all(plan.x[..., 3] >= -1e-9)             # never plans a negative speed
    if case == "many_svs":
        distance = np.hypot(svs[:, 0] - x[0], svs[:, 1] - x[1])
        np.testing.assert_array_equal(plan.perceived_index, np.argsort(distance)[:3])
    if case == "sv_on_top":
        assert bool(plan.no_safe_candidate)


@pytest.mark.parametrize("call, match", [
    (lambda p, m: p.step(m, X0[:4], SVS), r"x must have shape \(5,\)"),
    (lambda p, m: p.step(m, np.r_[X0[:4], np.nan], SVS), "x contains NaN"),
    (lambda p, m: p.step(m, X0, SVS[:, :3]), r"svs must have shape \(n, 4\)"),
    (lambda p, m: p.step(m, X0, np.full((2, 4), np.inf)), "svs contains NaN or inf"),
    (lambda p, m: p.step(m._replace(x=m.x[:2]), X0, SVS), "memory.x has shape"),
    (lambda p, m: p.step(m._replace(u=m.u.at[0, 3, 0].set(np.nan)), X0, SVS), "memory.u contains NaN"),
    (lambda p, m: p.step(m._replace(y_prev=jnp.asarray(np.inf)), X0, SVS), "memory.y_prev contains NaN or inf"),
    (lambda p, m: p.step((1, 2), X0, SVS), "memory must be the PlannerMemory"),
    (lambda p, m: p.step(m._replace(multipliers=m.multipliers.x), X0, SVS), "memory.multipliers must be a StageVectors"),
    (lambda p, m: p.step(m._replace(multipliers=m.multipliers._replace(u=m.multipliers.u[:1])), X0, SVS),
     "memory.multipliers.u has shape"),
])
def test_bad_input_raises_value_error_naming_it(pto3, call, match):
    with pytest.raises(ValueError, match=match):
        call(pto3, pto3.init(X0))


@pytest.mark.parametrize("make, match", [
    (lambda: jaxpto.Planner(candidates="pto7"), "unknown candidates name"),
    (lambda: jaxpto.PlannerConfig(horizon=-5), "horizon"),
    (lambda: jaxpto.PlannerConfig(dt=0.0), "dt"),
    (lambda: jaxpto.PlannerConfig(v_min=30.0), "v_min"),
    (lambda: jaxpto.PlannerConfig(r_a=0.0), "r_a"),
    (lambda: jaxpto.SolverOptions(max_iter=0), "max_iter"),
    (lambda: jaxpto.SolverOptions(qp_solver="simplex"), "qp_solver must be"),
    (lambda: jaxpto.SolverOptions(qp_active_set_iter=0), "qp_active_set_iter"),
    (lambda: jaxpto.SolverOptions(qp_fallback_serial=-1), "qp_fallback_serial"),
    (lambda: jaxpto.SolverOptions(qp_fallback_marks_violated=1), "qp_fallback_marks_violated must be a bool"),
    (lambda: jaxpto.SolverOptions(separation_method="barrier"), "separation_method must be"),
    (lambda: jaxpto.SolverOptions(separation_al_weight=0.0), "separation_al_weight"),
    (lambda: jaxpto.SolverOptions(separation_al_margin=-0.01), "separation_al_margin"),
    (lambda: jaxpto.SolverOptions(separation_al_pieces=-1), "separation_al_pieces"),
    (lambda: jaxpto.SolverOptions(separation_al_pieces=1.5), "separation_al_pieces"),
    (lambda: jaxpto.solve_ocp(X0, SVS, np.nan), "y_goal"),
    (lambda: jaxpto.solve_ocp(X0, SVS, -6.0, init=(np.zeros((3, 5)), np.zeros((50, 2)))), "init"),
    (lambda: jaxpto.solve_ocp(np.r_[X0[:4], np.nan], SVS, -6.0), "x0 contains NaN"),
    (lambda: jaxpto.solve_ocp(X0[:3], SVS, -6.0), r"x0 must have shape \(5,\)"),
    (lambda: jaxpto.solve_ocp(X0, SVS[:, :2], -6.0), r"svs must have shape \(n, 4\)"),
    (lambda: jaxpto.solve_ocp(X0, SVS, -6.0, v_ref=np.inf), "v_ref"),
    (lambda: jaxpto.solve_ocp(X0, SVS, -14.0), "y_goal outside the road"),
    (lambda: jaxpto.solve_ocp(X0, SVS, -6.0, v_ref=-50.0), "v_ref outside the speed bounds"),
    (lambda: jaxpto.solve_ocp(X0, SVS, -6.0, options={}), "options must be a SolverOptions"),
    (lambda: jaxpto.PlannerConfig(safety_eta=0.5), "safety_eta must be >= 1"),
    (lambda: jaxpto.PlannerConfig(lanes=(-14.0, -6.0, -2.0)), "lanes must be .* within"),
    (lambda: jaxpto.PlannerConfig(lanes=-6.0), "lanes must be a sequence"),
    (lambda: jaxpto.PlannerConfig(lanes=(-2.0, -10.0, -6.0)), "lanes must be strictly increasing"),
    (lambda: jaxpto.PlannerConfig(lanes=(-10.0, -6.0, -6.0)), "lanes must be strictly increasing"),
    (lambda: jaxpto.PlannerConfig(v_goal=30.0), "v_goal must lie in"),
    (lambda: jaxpto.PlannerConfig(dt=True), "dt must be"),
])
def test_invalid_configuration_raises(make, match):
    """Rejected before anything is compiled: the solver's compile cache does not grow."""
    size = ocp_module._solve_starts._cache_size()
    with pytest.raises(ValueError, match=match):
        make()
    assert ocp_module._solve_starts._cache_size() == size


def test_presets():
    paper, reproduction, default = jaxpto.PlannerConfig.paper(), jaxpto.PlannerConfig.reproduction(), jaxpto.PlannerConfig()
    assert (paper.safety_lambda, paper.safety) == (5.0, "paper")
    assert (reproduction.safety_lambda, reproduction.safety) == (5e5, "paper")
    assert (default.safety_lambda, default.safety) == (5e5, "safe")
    assert paper.replace(safety_lambda=5e5) == reproduction and hash(paper.replace(safety_lambda=5e5)) == hash(reproduction)
    assert reproduction.replace(safety="safe") == default
    with pytest.raises(ValueError, match="safety must be"):
        jaxpto.PlannerConfig(safety="careful")
    with pytest.raises(ValueError, match="a_emergency"):
        jaxpto.PlannerConfig(a_emergency=-1.0)
    with pytest.raises(Exception):
        default.horizon = 3                                # frozen
