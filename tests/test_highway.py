"""The highway-env adapter (`sim.highway`): frames, the EV following a planned lane change in
highway-env, crash attribution on constructed crashes, and short episodes through the CLI."""

from __future__ import annotations

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

highway_env = pytest.importorskip("highway_env")

from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

import jaxpto  # noqa: E402
from jaxpto.road import LANES  # noqa: E402
from sim.highway import (HighwayEnvDriver, ego_pose, ego_state, episode_metrics, highway_config,  # noqa: E402
                         make_env, planner_config_for, run_episode, sv_states)
from sim.highway.cli import main as highway_main  # noqa: E402


@dataclasses.dataclass(frozen=True)
class ConstantInput:
    """A policy that applies the same input u = (a, omega_dot) at every step."""

    cfg: jaxpto.PlannerConfig
    u: tuple = (0.0, 0.0)
    name: str = "constant"

    def init(self, ego, svs):
        return jnp.zeros(())

    def step(self, state, ego, svs, valid=None):
        return jnp.asarray(self.u), state, None


def test_frames_round_trip_and_agree_with_highway_env_motion():
    rng = np.random.default_rng(0)
    for _ in range(20):
        state = rng.uniform([-100, -11, -0.3, 0, -1], [100, -1, 0.3, 30, 1])
        position, heading, speed, yaw_rate = ego_pose(state)
        np.testing.assert_allclose(ego_state(position, heading, speed, yaw_rate), state, rtol=0, atol=1e-12)
    env = make_env(highway_config(1.0, vehicles=0))
    env.reset(seed=0)
    road = env.unwrapped.road
    assert planner_config_for(road, jaxpto.PlannerConfig()).lanes == LANES   # three lanes: jaxpto's road
    # highway-env's own motion, read in jaxpto's frame: a car heading towards highway-env's
    # +y (its lane 1 from lane 0) moves to jaxpto's -py, at theta = -heading
    car = Vehicle(road, road.network.get_lane(("0", "1", 0)).position(50.0, 0.0), heading=0.1, speed=20.0)
    before = ego_state(car.position, car.heading, car.speed, 0.0)
    car.step(0.1)
    after = ego_state(car.position, car.heading, car.speed, 0.0)
    assert before[1] == pytest.approx(-2.0) and before[2] == pytest.approx(-0.1)
    assert after[1] < before[1]
    np.testing.assert_allclose(sv_states([car.position], [car.velocity])[0, 2:],
                               [20 * np.cos(before[2]), 20 * np.sin(after[2])], rtol=1e-9)


@pytest.fixture(scope="module")
def lane_change_policy():
    """PTO1 towards jaxpto's centre lane (highway-env's lane 1), the safe formulation."""
    return jaxpto.Planner(jaxpto.PlannerConfig(v_goal=20.0), [(-6.0, 20.0)]).policy()


def _place(env, ego_lane: int, ego_x: float, ego_speed: float, cars=(), ego_heading: float = 0.0, kind=Vehicle):
    """A constructed scene: the EV and highway-env cars (lane, x, speed, heading) of class
    `kind` (plain constant-input cars by default)."""
    road = env.road
    lane = lambda i: road.network.get_lane(("0", "1", i))
    road.vehicles = [road.vehicles[0]]
    ego = env.vehicle
    ego.position, ego.heading, ego.speed = lane(ego_lane).position(ego_x, 0.0), ego_heading, ego_speed
    ego.on_state_update()
    for i, x, speed, heading in cars:
        road.vehicles.append(kind(road, lane(i).position(x, 0.0), heading=heading, speed=speed))


def test_ev_follows_a_planned_lane_change(lane_change_policy):
    env = make_env(highway_config(1.0, vehicles=0, duration=8.0))
    log = run_episode(env, lane_change_policy, seed=0, setup=lambda e: _place(e, 0, 20.0, 20.0))
    assert not log.crashed and log.lane[0] == 0 and log.lane[-1] == 1       # highway-env's own lane record
    assert env.unwrapped.vehicle.target_lane_index[2] == 1                  # exposed to the MOBIL cars
    np.testing.assert_allclose(env.unwrapped.vehicle.position[1], 4.0, atol=0.3)
    assert np.all(np.diff(log.ego[:, 0]) > 0) and episode_metrics(log)["lane_changes"] == 1


@pytest.mark.parametrize("scene, at_fault", [
    # the EV rear-ends a slow car in its lane
    (dict(ego_lane=1, ego_x=20.0, ego_speed=20.0, cars=[(1, 45.0, 5.0, 0.0)]), True),
    # a car beside the EV swerves into it
    (dict(ego_lane=1, ego_x=20.0, ego_speed=20.0, cars=[(0, 20.0, 20.0, 0.25)]), False),
    # the EV swerves into a car beside it
    (dict(ego_lane=1, ego_x=20.0, ego_speed=20.0, cars=[(2, 20.0, 20.0, 0.0)], ego_heading=0.25), True),
    # a fast car runs into the EV from behind
    (dict(ego_lane=1, ego_x=40.0, ego_speed=10.0, cars=[(1, 10.0, 24.0, 0.0)]), False),
])
def test_constructed_crashes_are_attributed(scene, at_fault):
    env = make_env(highway_config(1.0, vehicles=0, duration=5.0))
    log = run_episode(env, ConstantInput(jaxpto.PlannerConfig()), seed=0, setup=lambda e: _place(e, **scene))
    assert log.crashed and log.struck == 0
    assert log.ev_at_fault == at_fault


@pytest.mark.parametrize("v_goal, cuts_in", [(20.0, True), (1e-3, False)])
def test_mobil_cars_cut_in_in_front_of_the_ego_by_its_target_speed(v_goal, cuts_in):
    """A MOBIL car stuck behind a slow one changes into the EV's lane, 70 m ahead of it,
    when the EV shows a cruise speed as highway-env's own cars do (its target_speed, the
    policy's v_goal); with (almost) none, what a plain highway-env Vehicle shows, MOBIL
    predicts a braking of the EV beyond any bound and the car stays behind the slow one."""
    def scene(env):
        _place(env, 1, 30.0, 20.0, [(0, 100.0, 20.0, 0.0)], kind=IDMVehicle)
        env.road.vehicles[1].timer = 0.95           # MOBIL decides at its second frame
        env.road.vehicles.append(Vehicle(env.road, env.road.network.get_lane(("0", "1", 0)).position(120.0, 0.0),
                                         speed=10.0))
    env = make_env(highway_config(1.0, vehicles=0, duration=1.0))
    run_episode(env, ConstantInput(jaxpto.PlannerConfig(v_goal=v_goal)), seed=0, setup=scene)
    assert env.unwrapped.vehicle.target_speed == v_goal
    assert (env.unwrapped.road.vehicles[1].target_lane_index[2] == 1) == cuts_in


def test_short_episode_in_traffic(lane_change_policy):
    env = make_env(highway_config(2.0, duration=8.0))
    log = run_episode(env, lane_change_policy, seed=3)
    m = episode_metrics(log)
    assert np.all(np.isfinite(log.ego)) and np.all(np.isfinite(log.svs))
    assert log.svs.shape[1:] == (50, 4) and len(log.policy_ms) == len(log.ego) - 1
    assert 0 < m["mean_speed"] <= jaxpto.PlannerConfig().v_max + 1e-9
    # distance: the integral of the speed along the road (trapezoid) over the steps driven
    vx = log.ego[:, 3] * np.cos(log.ego[:, 2])
    assert m["distance"] == pytest.approx(np.sum(0.5 * (vx[1:] + vx[:-1])) * log.dt, rel=2e-3)
    # the same episode with highway-env's own road: the same traffic, so the same episode
    stock = run_episode(env, lane_change_policy, seed=3, vectorised=False)
    np.testing.assert_array_equal(stock.svs, log.svs)
    np.testing.assert_array_equal(stock.ego, log.ego)


def test_cli_runs_a_driver_beside_highway_envs_own(tmp_path, capsys):
    out, recording = tmp_path / "highway.json", tmp_path / "highway.rrd"
    assert highway_main(["--planner", "idm-lane", "--episodes", "2", "--density", "1", "--duration", "2",
                         "--out", str(out), "--rerun", str(recording), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| idm-lane | 1 | 2 |" in printed and "| highway-idm | 1 | 2 |" in printed
    assert recording.stat().st_size > 0
    results = json.loads(out.read_text())["results"]
    assert [r["driver"] for r in results] == ["idm-lane", "highway-idm"]
    for r in results:
        assert [e["seed"] for e in r["episodes"]] == [0, 1]
        assert all(e["duration"] == pytest.approx(2.0) for e in r["episodes"])
    with pytest.raises(SystemExit):
        highway_main(["--planner", "pto9"])
    env = make_env(highway_config(1.0, lanes=4))
    with pytest.raises(ValueError, match="planner_config_for"):
        run_episode(env, ConstantInput(jaxpto.PlannerConfig()), seed=0)
    with pytest.raises(ValueError, match="policy_frequency"):
        run_episode(make_env(highway_config(1.0, dt=0.2)), ConstantInput(jaxpto.PlannerConfig()), seed=0)
