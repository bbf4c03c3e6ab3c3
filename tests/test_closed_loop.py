"""The closed loop (SPEC §7-§8): the paper's behaviour, bounds, determinism, vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
import sim
from sim.metrics import collision_steps

SHORT_CFG = jaxpto.PlannerConfig(horizon=20)


@pytest.fixture(scope="module")
def paper_runs():
    """The paper's scenario with the three planners, default preset."""
    cfg = jaxpto.PlannerConfig()
    logs = {name: sim.run_episode(sim.paper_scenario(), jaxpto.Planner(cfg, name), time_steps=False)
            for name in ("pto1", "pto3", "pto6")}
    return logs, {name: sim.episode_metrics(log) for name, log in logs.items()}


def test_paper_behaviour(paper_runs):
    _, m = paper_runs
    # PTO1 is stuck behind the slow centre lane; PTO3 and PTO6 escape (SPEC §8 reference)
    assert m["pto1"]["e_mean"] > 1.5 and m["pto1"]["L_long"] < 240
    for name in ("pto3", "pto6"):
        assert m[name]["e_mean"] < 0.3 and m[name]["L_long"] > 290 and m[name]["P_LC"] >= 98
    for name in m:
        assert m[name]["S_min"] > 0 and m[name]["P_safe"] >= 99
    assert m["pto1"]["collisions"] == 0 and m["pto6"]["collisions"] == 0
    assert m["pto3"]["collisions"] <= 3          # the reference's brief touch (SPEC §9.8)


def test_ev_stays_within_bounds_and_inputs_are_admissible(paper_runs):
    logs, _ = paper_runs
    cfg = jaxpto.PlannerConfig()
    for log in logs.values():
        py, theta, v = log.ego[:, 1], log.ego[:, 2], log.ego[:, 3]
        assert np.all((py >= cfg.py_min - 1e-6) & (py <= cfg.py_max + 1e-6))
        assert np.all(np.abs(theta) <= cfg.theta_max + 1e-6) and np.all((v >= -1e-6) & (v <= cfg.v_max))
        a, omega_dot = log.inputs[:, 0], log.inputs[:, 1]
        assert np.all((a >= cfg.a_min - 1e-9) & (a <= cfg.a_max + 1e-9))
        assert np.all(np.abs(omega_dot) <= cfg.omega_dot_max + 1e-9)
        # the EV follows the RK4 plant with the applied inputs
        step = jax.vmap(jaxpto.model.rk4_step, in_axes=(0, 0, None))
        np.testing.assert_allclose(step(log.ego[:-1], log.inputs, cfg.dt), log.ego[1:], atol=1e-9)


def test_paper_preset_drives_through_the_svs():
    log = sim.run_episode(sim.paper_scenario(), jaxpto.Planner(jaxpto.PlannerConfig.paper(), "pto3"),
                          time_steps=False)
    m = sim.episode_metrics(log)
    assert m["S_min"] < 0 and m["collisions"] > 0 and collision_steps(log).any()


def short_scenario(shift=0.0):
    return sim.Scenario(ego=[0.0, -6.0, 0.0, 14.0, 0.0],
                        svs=[[20.0 + shift, -6.0, 8.0, 0.0], [5.0, -2.0, 12.0, 0.0], [-15.0, -10.0, 10.0, 0.0]],
                        sv_v_des=[8.0, 12.0, 11.0], duration=2.0)


def test_episodes_are_deterministic_and_timed():
    planner = jaxpto.Planner(SHORT_CFG, "pto3")
    a = sim.run_episode(short_scenario(), planner)
    b = sim.run_episode(short_scenario(), planner, time_steps=False)
    np.testing.assert_array_equal(a.ego, b.ego)
    np.testing.assert_array_equal(a.steps.plan_x, b.steps.plan_x)
    assert b.compile_s == 0.0                      # the second run reuses the compiled episode
    assert a.solve_times.shape == (20,) and np.all(a.solve_times > 0)
    assert sim.episode_metrics(a)["T_solve_ms"] > 0


def test_vmap_over_scenarios_equals_separate_runs():
    planner = jaxpto.Planner(SHORT_CFG, "pto3")
    scenarios = [short_scenario(0.0), short_scenario(6.0)]
    batch = sim.stack_scenarios(scenarios)
    memory = planner.init(np.asarray(scenarios[0].ego))
    run = jax.jit(jax.vmap(lambda s: sim.simulate(s, jnp.asarray(planner.targets), memory,
                                                  planner.cfg, planner.options)))
    steps, ego_final, _ = run(batch)
    for i, scenario in enumerate(scenarios):
        log = sim.run_episode(scenario, planner, time_steps=False)
        np.testing.assert_allclose(steps.ego[i], log.steps.ego, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ego_final[i], log.ego[-1], rtol=1e-9, atol=1e-9)


def test_run_episode_rejects_bad_arguments():
    planner = jaxpto.Planner(SHORT_CFG, "pto1")
    with pytest.raises(ValueError, match="scenario"):
        sim.run_episode("paper", planner)
    with pytest.raises(ValueError, match="planner"):
        sim.run_episode(short_scenario(), "pto1")
