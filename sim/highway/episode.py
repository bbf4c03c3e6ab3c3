"""Episodes of highway-env with any jaxpto policy as the EV, and how each ends.

    env = make_env(highway_config(density=2.0))
    log = run_episode(env, jaxpto.Planner(jaxpto.PlannerConfig(v_goal=22.5), "pto6").policy(), seed=0)
    episode_metrics(log)        # crashed, ev_at_fault, mean speed, distance, lane changes, timings

At every control step (the policy's dt; highway-env's policy_frequency must be 1 / dt) the
adapter reads every other vehicle of highway-env's road into jaxpto's frame
(`sim.highway.frames`), gives the policy the `n_sensed` nearest along the road (padded, with a
`valid` mask, so one compiled step serves every step), sets the policy's input u0 on the EV
(`sim.highway.ego.JaxptoEgo`, moved by jaxpto's model) and its target lane, and steps the
environment through its public `step` with no action (the EV's input is already set; the
other vehicles drive as highway-env's own). `HighwayEnvDriver` puts highway-env's own IDM +
MOBIL vehicle in the EV's place instead: the baseline on the same seeds.

Crashes are highway-env's: its flag fires when two boxes would intersect within the next frame
and pushes them apart, so the recorded states may never overlap. Who is responsible follows
the project's rules (`sim.responsibility.ev_responsible`, with highway-env's 5 m x 2 m cars) for
the vehicle struck (the one whose crash flag rose in the same step, the nearest if several)
at the step of the crash: a rear-end is the rear car's unless the front one cut in closer than
the RSS distance within 3 s; a lateral contact is the fault of whoever moved into the other.

The EV starts at highway-env's 25 m/s clipped to `v_start_max` (24 m/s, jaxpto's v_max), for
every driver alike.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, NamedTuple

import gymnasium
import highway_env  # noqa: F401  (registers the environments)
import jax
import jax.numpy as jnp
import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from jaxpto.policy import Policy
from jaxpto.precision import float64

from ..closed_loop import EpisodeLog, policy_step
from ..responsibility import ResponsibilityParams, ev_responsible
from . import frames
from .ego import JaxptoEgo
from .road import use_vectorised_road

V_START_MAX = 24.0          # m/s, jaxpto's v_max: the EV's start speed is clipped to it
N_SENSED = 24               # vehicles the policy sees: the nearest along the road


@dataclasses.dataclass(frozen=True)
class HighwayEnvDriver:
    """highway-env's own IDM + MOBIL vehicle (`IDMVehicle`) as the EV, with desired speed v_goal (m/s)."""

    v_goal: float
    name: str = "highway-idm"


def highway_config(density: float = 1.0, *, lanes: int = 3, vehicles: int = 50, duration: float = 40.0,
                   dt: float = 0.1, frames_per_step: int = 1, **overrides) -> dict:
    """A `highway-v0` configuration: `lanes` lanes, `vehicles` other cars at `vehicles_density`
    `density`, `duration` s, control at 1 / dt Hz with `frames_per_step` simulation frames per
    control step, and the cheapest observation (the adapter reads the road, not the
    observation). overrides: any other highway-env setting."""
    return dict(lanes_count=lanes, vehicles_count=vehicles, vehicles_density=density, duration=duration,
                policy_frequency=round(1.0 / dt), simulation_frequency=round(frames_per_step / dt),
                observation=dict(type="AttributesObservation", attributes=["time"]), **overrides)


def make_env(config: dict):
    """`highway-v0` with `config` (e.g. `highway_config(...)`), without gymnasium's observation
    checker (the adapter's observation is a placeholder: it reads the road)."""
    return gymnasium.make("highway-v0", config=config, disable_env_checker=True)


class HighwayLog(NamedTuple):
    """One highway-env episode of K control steps, in jaxpto's frame.

    ego (K+1, 5) the EV's states; svs (K+1, n, 4) every other vehicle's [ox, oy, vx, vy] (road
    order); inputs (K, 2) the policy's u0 (NaN for highway-env's own driver); info the
    policy's info of every step, stacked (leading axis K; kept with `record=True`, else
    None); lane (K+1,) the EV's highway-env lane id; crashed () bool; ev_at_fault () bool;
    struck () index into svs of the vehicle hit (-1: none); policy_ms, adapter_ms, env_ms (K,)
    wall time per step of the compiled policy step (NaN for highway-env's own driver), of the adapter's own work (reading the
    road, sensing, writing the input) and of highway-env's `step`; dt (s); name."""

    ego: np.ndarray
    svs: np.ndarray
    inputs: np.ndarray
    info: Any
    lane: np.ndarray
    crashed: bool
    ev_at_fault: bool
    struck: int
    policy_ms: np.ndarray
    adapter_ms: np.ndarray
    env_ms: np.ndarray
    dt: float
    name: str


def _sense(ego, svs, n_sensed: int):
    """The n_sensed SVs (of svs (n, 4)) nearest the EV along the road, padded far ahead, and
    their valid mask: (n_sensed, 4), (n_sensed,)."""
    order = np.argsort(np.abs(svs[:, 0] - ego[0]), kind="stable")[:n_sensed]
    sensed = np.tile(np.array([ego[0] + 1e4, ego[1], 0.0, 0.0]), (n_sensed, 1))
    sensed[:len(order)] = svs[order]
    valid = np.zeros(n_sensed, bool)
    valid[:len(order)] = True
    return sensed, valid


def _read(others) -> tuple[np.ndarray, np.ndarray]:
    """jaxpto's states (n, 4) of the highway-env vehicles `others` and their crash flags (n,),
    read in one pass (a vehicle's velocity is its speed along its heading, as highway-env's
    `Vehicle.velocity`)."""
    rows = np.array([(v.position[0], v.position[1], v.heading, v.speed, v.crashed) for v in others],
                    float).reshape(-1, 5)
    heading, speed = rows[:, 2], rows[:, 3]
    velocity = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    return frames.sv_states(rows[:, :2], velocity), rows[:, 4].astype(bool)


def run_episode(env, driver, seed: int, *, vectorised: bool = True, n_sensed: int = N_SENSED,
                v_start_max: float = V_START_MAX, setup=None, record: bool = False) -> HighwayLog:
    """One episode of `env` (a highway-env environment, see `make_env`) from `seed` with
    `driver` (a jaxpto policy or a `HighwayEnvDriver`) as the EV, until highway-env ends it
    (crash or duration). vectorised: use `sim.highway.road.VectorisedRoad` (the same traffic,
    bit for bit, faster). setup: None, or a function of the environment called after its
    reset, before the EV takes over (to construct a scene: move or add vehicles; the EV
    starts where highway-env's controlled vehicle is then). record: keep the policy's info
    of every step (for a Rerun recording: `episode_log`)."""
    is_policy = isinstance(driver, Policy)
    if not is_policy and not isinstance(driver, HighwayEnvDriver):
        raise ValueError(f"driver must be a jaxpto policy or a HighwayEnvDriver, got {type(driver).__name__}")
    env.reset(seed=seed)
    if setup is not None:
        setup(env.unwrapped)
    if vectorised:
        use_vectorised_road(env)
    ego, centres = _take_the_wheel(env.unwrapped, driver, v_start_max)
    dt = 1.0 / env.unwrapped.config["policy_frequency"]
    others = [v for v in env.unwrapped.road.vehicles if v is not ego]
    svs, crashed = _read(others)
    egos, all_svs, lanes, flags = [_state_of(ego)], [svs], [ego.lane_index[2]], [crashed]
    times, inputs, infos = [], [], []
    with float64():
        state = driver.init(jnp.asarray(egos[0]), jnp.asarray(svs)) if is_policy else None
        done = False
        while not done:
            t0 = time.perf_counter()
            u0, policy_s = np.full(2, np.nan), np.nan          # highway-env's own driver: no policy step
            if is_policy:
                sensed, valid = _sense(egos[-1], svs, n_sensed)
                t1 = time.perf_counter()
                u0, state, info = policy_step(driver, state, egos[-1], sensed, valid)
                u0 = np.asarray(u0)
                policy_s = time.perf_counter() - t1
                ego.u = u0
                if hasattr(info, "y_goal"):       # the planner's and the drivers' target lane
                    ego.target_lane_index = ego.lane_index[:2] + (frames.highway_lane_id(float(info.y_goal), centres),)
            t2 = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(None)
            t3 = time.perf_counter()
            svs, crashed = _read(others)
            egos.append(_state_of(ego)), all_svs.append(svs), lanes.append(ego.lane_index[2]), flags.append(crashed)
            adapter_s = (t2 - t0) - np.nan_to_num(policy_s) + (time.perf_counter() - t3)
            times.append((policy_s, adapter_s, t3 - t2))
            inputs.append(u0)
            if record and is_policy:
                infos.append(jax.device_get(info))
            done = terminated or truncated
    ego_log, sv_log, flags = np.stack(egos), np.stack(all_svs), np.stack(flags)
    struck, at_fault = _attribute(ego, ego_log, sv_log, flags, dt)
    ms = 1e3 * np.asarray(times).reshape(-1, 3)
    info = jax.tree.map(lambda *leaves: np.stack(leaves), *infos) if infos else None
    return HighwayLog(ego_log, sv_log, np.stack(inputs), info, np.asarray(lanes), bool(ego.crashed), at_fault,
                      struck, ms[:, 0], ms[:, 1], ms[:, 2], dt, getattr(driver, "name", type(driver).__name__))


def _take_the_wheel(env, driver, v_start_max: float):
    """Put the driver's EV in place of highway-env's controlled vehicle (`env` unwrapped), at
    its pose and its speed clipped to v_start_max: (the EV, the road's lane centres in
    jaxpto's frame)."""
    road, start = env.road, env.vehicle
    centres = frames.road_lanes(road)                            # a road the adapter can drive on
    state0 = frames.ego_state(start.position, start.heading, min(start.speed, v_start_max), 0.0)
    if isinstance(driver, HighwayEnvDriver):
        ego = IDMVehicle(road, start.position, start.heading, state0[3], target_speed=driver.v_goal)
        road.vehicles[road.vehicles.index(start)] = ego
    else:
        dt = 1.0 / env.config["policy_frequency"]
        if abs(dt - driver.cfg.dt) > 1e-9:
            raise ValueError(f"highway-env's policy_frequency gives a {dt:g} s step; the policy plans with "
                             f"dt = {driver.cfg.dt:g} s: set policy_frequency to {1 / driver.cfg.dt:g}")
        if tuple(driver.cfg.lanes) != centres:
            raise ValueError(f"the policy plans on lanes {tuple(driver.cfg.lanes)}, the road's are {centres}: "
                             "give it sim.highway.planner_config_for(road, cfg)")
        ego = JaxptoEgo.replacing(start, state0, driver.cfg.v_goal)
    env.vehicle = ego
    return ego, centres


def _attribute(ego, ego_log, sv_log, flags, dt: float) -> tuple[int, bool]:
    """(index of the vehicle struck, whether the EV is responsible), (-1, False) without a
    crash: the module docstring's rule, with highway-env's car size."""
    if not ego.crashed:
        return -1, False
    struck = _struck(ego_log[-1], sv_log[-1], flags[-1] & ~flags[-2] if len(flags) > 1 else flags[-1])
    params = ResponsibilityParams(length=float(ego.LENGTH), width=float(ego.WIDTH))
    with float64():
        return struck, bool(ev_responsible(ego_log, sv_log, dt, params)[-1, struck])


def episode_log(log: HighwayLog, policy: Policy) -> EpisodeLog:
    """A highway-env episode of `policy` (run with `record=True`) as the project's own
    `sim.EpisodeLog`, so that its metrics and Rerun recordings (`sim.rerun_log`, the same
    entity layout) serve it too."""
    if log.info is None:
        raise ValueError("the episode was run without record=True: no plans to log")
    return EpisodeLog(ego=log.ego, svs=log.svs, inputs=log.inputs, info=log.info, policy=policy,
                      solve_times=log.policy_ms / 1e3, episode_wall_s=float(np.sum(log.policy_ms + log.env_ms) / 1e3),
                      compile_s=0.0)


def _state_of(ego) -> np.ndarray:
    """The EV's jaxpto state: its own for a JaxptoEgo, read off highway-env's fields otherwise
    (yaw rate from the bicycle model's steering, as highway-env integrates it)."""
    if isinstance(ego, JaxptoEgo):
        return ego.state.copy()
    beta = np.arctan(0.5 * np.tan(ego.action["steering"]))
    return frames.ego_state(ego.position, ego.heading, ego.speed, ego.speed * np.sin(beta) / (ego.LENGTH / 2))


def _struck(ego, svs, newly_crashed) -> int:
    """Index of the vehicle the EV hit: the nearest among those whose crash flag rose with
    the EV's (among all, if none did: the EV drove into an already crashed one)."""
    distance = np.hypot(svs[:, 0] - ego[0], svs[:, 1] - ego[1])
    return int(np.argmin(np.where(newly_crashed, distance, np.inf) if newly_crashed.any() else distance))


def episode_metrics(log: HighwayLog) -> dict:
    """crashed, ev_at_fault (bool); mean_speed (m/s, over the steps driven); distance (m);
    lane_changes (changes of the EV's lane id); duration (s); the median policy, adapter and
    highway-env step times (ms)."""
    return dict(crashed=log.crashed, ev_at_fault=log.ev_at_fault,
                mean_speed=float(np.mean(log.ego[:, 3])), distance=float(log.ego[-1, 0] - log.ego[0, 0]),
                lane_changes=int(np.count_nonzero(np.diff(log.lane))), duration=(len(log.ego) - 1) * log.dt,
                policy_ms=float(np.median(log.policy_ms)), adapter_ms=float(np.median(log.adapter_ms)),
                env_ms=float(np.median(log.env_ms)))
