"""The closed loop (SPEC §7-§8): the paper's behaviour, bounds, determinism, vmap."""

import jax
import numpy as np
import pytest

import jaxpto
import sim
from reference_ipopt import rk4_step as reference_rk4
from sim.metrics import collision_steps

SHORT_CFG = jaxpto.PlannerConfig.reproduction(horizon=20)


@pytest.fixture(scope="module")
def paper_runs():
    """The paper's scenario with the three planners, default preset."""
    cfg = jaxpto.PlannerConfig.reproduction()
    logs = {name: sim.run_episode(sim.paper_scenario(), jaxpto.Planner(cfg, name), time_steps=False)
            for name in ("pto1", "pto3", "pto6")}
    return logs, {name: sim.episode_metrics(log) for name, log in logs.items()}


# The independent CasADi + IPOPT reproduction of SPEC §8 (its `default` preset, our
# `reproduction`), and how far a closed loop may drift from it: 200 steps of a capped
# iterative solver amplify round-off and solver differences, so the bounds allow 10-20 %
# (S_min, e_max) and 50 % (e_mean ~ 0.1), on either side: a closed loop far better than the
# reference's is as suspect as one far worse.
REFERENCE = {"pto1": dict(e_mean=3.79, L_long=223.0), "pto3": dict(e_mean=0.063, e_max=0.35, S_min=2.58,
                                                                     L_long=298.1, P_LC=99.0),
             "pto6": dict(e_mean=0.134, e_max=1.04, S_min=3.06, L_long=296.2, P_LC=99.5)}


def test_paper_behaviour(paper_runs):
    """PTO1 stays stuck behind the slow centre lane, PTO3 and PTO6 escape it, as the
    reference does; every step has an admissible candidate; PTO1 and PTO6 never touch an SV,
    PTO3 at most briefly (the reference's touch, SPEC §9.8)."""
    _, m = paper_runs
    ref = REFERENCE
    assert m["pto1"]["e_mean"] == pytest.approx(ref["pto1"]["e_mean"], rel=0.1)
    assert m["pto1"]["L_long"] == pytest.approx(ref["pto1"]["L_long"], abs=5.0)
    for name in ("pto3", "pto6"):
        assert m[name]["e_mean"] == pytest.approx(ref[name]["e_mean"], rel=0.5)
        assert m[name]["e_max"] == pytest.approx(ref[name]["e_max"], rel=0.2)
        assert m[name]["S_min"] == pytest.approx(ref[name]["S_min"], rel=0.1)
        assert m[name]["L_long"] == pytest.approx(ref[name]["L_long"], abs=3.0)
        assert m[name]["P_LC"] >= ref[name]["P_LC"] - 1.0
    for name in m:
        assert m[name]["P_safe"] == 100.0
    assert m["pto1"]["collisions"] == 0 and m["pto6"]["collisions"] == 0
    assert m["pto3"]["collisions"] <= 2            # the reference's two steps


def test_ev_stays_within_bounds_and_inputs_are_admissible(paper_runs):
    logs, _ = paper_runs
    cfg = jaxpto.PlannerConfig.reproduction()
    for log in logs.values():
        py, theta, v = log.ego[:, 1], log.ego[:, 2], log.ego[:, 3]
        assert np.all((py >= cfg.py_min - 1e-6) & (py <= cfg.py_max + 1e-6))
        assert np.all(np.abs(theta) <= cfg.theta_max + 1e-6) and np.all((v >= -1e-6) & (v <= cfg.v_max))
        a, omega_dot = log.inputs[:, 0], log.inputs[:, 1]
        assert np.all((a >= cfg.a_min - 1e-9) & (a <= cfg.a_max + 1e-9))
        assert np.all(np.abs(omega_dot) <= cfg.omega_dot_max + 1e-9)
        # the EV follows the RK4 plant with the applied inputs (the reference's numpy RK4)
        plant = np.stack([reference_rk4(cfg, x, u) for x, u in zip(log.ego[:-1], log.inputs)])
        np.testing.assert_allclose(plant, log.ego[1:], rtol=1e-12, atol=1e-9)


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
    np.testing.assert_array_equal(a.info.x, b.info.x)
    assert b.compile_s == 0.0                      # the second run reuses the compiled episode
    assert a.solve_times.shape == (20,) and np.all(a.solve_times > 0)
    assert sim.episode_metrics(a)["T_solve_ms"] > 0


def test_vmap_over_scenarios_equals_separate_runs():
    planner = jaxpto.Planner(SHORT_CFG, "pto3")
    scenarios = [short_scenario(0.0), short_scenario(6.0)]
    batch = sim.stack_scenarios(scenarios)
    run = jax.jit(jax.vmap(lambda s: sim.simulate(s, planner.policy())))
    rollout = run(batch)
    for i, scenario in enumerate(scenarios):
        log = sim.run_episode(scenario, planner, time_steps=False)
        assert rollout.ego[i].shape == log.ego.shape == (21, 5)      # x_0..x_K
        np.testing.assert_allclose(rollout.ego[i], log.ego, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rollout.svs[i], log.svs, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rollout.info.x[i], log.info.x, rtol=1e-8, atol=1e-8)


def test_run_episode_rejects_bad_arguments():
    planner = jaxpto.Planner(SHORT_CFG, "pto1")
    with pytest.raises(ValueError, match="scenario"):
        sim.run_episode("paper", planner)
    with pytest.raises(ValueError, match="jaxpto.Planner or a policy"):
        sim.run_episode(short_scenario(), "pto1")
