"""The closed loop (SPEC §7): a `lax.scan` over control steps, one compiled program.

Each step asks the policy (`jaxpto.policy.Policy`: the planner, or a baseline driver of
`sim.drivers`) for its input, applies it through the RK4 plant, moves the SVs (IDM and the
scenario's behaviour modes), and records the states, the input and the policy's info.
`simulate` is the pure episode function (vmap it over scenarios of the same size);
`run_episode` compiles it, runs it, times the policy's step as a car would call it (compiled,
from Python, at every recorded state) and returns an `EpisodeLog`.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxpto
from jaxpto.compile import compile_once, jit
from jaxpto.config import PlannerConfig
from jaxpto.model import rk4_step
from jaxpto.policy import Policy
from jaxpto.precision import in_float64, require_float64

from . import behaviour as traffic
from .behaviour import BehaviourParams, TrafficState
from .scenario import Scenario


class EpisodeCarry(NamedTuple):
    """What one closed-loop step hands to the next: ego (5,) the EV state, traffic the SVs'
    TrafficState, policy_state the policy's state."""

    ego: jax.Array
    traffic: TrafficState
    policy_state: Any


class Rollout(NamedTuple):
    """One episode of K steps: ego (K+1, 5) and svs (K+1, n, 4) the states x_0..x_K; inputs
    (K, 2) the applied u_0..u_{K-1}; info the policy's info of every step (a leading K axis
    on each leaf; a `jaxpto.Plan` for the planner)."""

    ego: jax.Array
    svs: jax.Array
    inputs: jax.Array
    info: Any


def simulate(scenario: Scenario, policy: Policy,
             traffic_params: BehaviourParams = BehaviourParams(), policy_state=None) -> Rollout:
    """Run one episode; pure (jit/vmap it, the policy and traffic_params static).
    policy_state: the policy's state at t = 0 (default: policy.init(ego, svs) of the scenario).
    It needs JAX's 64-bit mode (`jaxpto.precision`)."""
    require_float64("sim.simulate")
    dt = scenario.dt

    def step(carry: EpisodeCarry, k):
        svs = carry.traffic.svs
        u0, policy_state, info = policy.step(carry.policy_state, carry.ego, svs)
        ego_next = rk4_step(carry.ego, u0, dt)
        traffic_next = traffic.step(carry.traffic, scenario.sv_v_des, scenario.behaviour, carry.ego,
                                    k * dt, dt, traffic_params)
        return EpisodeCarry(ego_next, traffic_next, policy_state), (carry.ego, svs, u0, info)

    if policy_state is None:
        policy_state = policy.init(scenario.ego, scenario.svs)
    start = EpisodeCarry(scenario.ego, TrafficState.initial(scenario.svs), policy_state)
    final, (ego, svs, inputs, info) = jax.lax.scan(step, start, jnp.arange(scenario.n_steps))
    return Rollout(jnp.concatenate([ego, final.ego[None]]), jnp.concatenate([svs, final.traffic.svs[None]]),
                   inputs, info)


_simulate_jit = jit(simulate, static_argnames=("policy", "traffic_params"))
# any policy's step, compiled once per policy and shapes: called from Python at every control
# step (the T_solve timing here, the highway-env adapter's episodes in `sim.highway`)
policy_step = jit(lambda policy, state, ego, svs, valid=None: policy.step(state, ego, svs, valid), static_argnums=0)


@dataclasses.dataclass(frozen=True)
class EpisodeLog:
    """One episode (K steps, n SVs), as numpy arrays.

    ego (K+1, 5) and svs (K+1, n, 4): states x_0..x_K; inputs (K, 2); info: the policy's
    info of every step (leading axis K; a `jaxpto.Plan` for the planner); policy: the
    `jaxpto.policy.Policy` that drove; solve_times (K,) s: its compiled step called from
    Python at each recorded state (None if not measured); episode_wall_s, compile_s: the
    whole compiled episode (compile_s is 0 when an earlier run with the same shapes compiled it).
    """

    ego: np.ndarray
    svs: np.ndarray
    inputs: np.ndarray
    info: Any
    policy: Policy
    solve_times: np.ndarray | None
    episode_wall_s: float
    compile_s: float

    @property
    def cfg(self) -> PlannerConfig:
        return self.policy.cfg

    @property
    def name(self) -> str:
        return self.policy.name

    @property
    def n_steps(self) -> int:
        return self.inputs.shape[0]


def time_policy_steps(policy: Policy, ego, svs) -> np.ndarray:
    """Wall time (s) of each compiled policy step called from Python on the recorded states
    ego (K, 5), svs (K, n, 4), its state carried step by step as in the episode. The first
    call (compilation) is made before timing."""
    state = policy.init(jnp.asarray(ego[0]), jnp.asarray(svs[0]))
    jax.block_until_ready(policy_step(policy, state, ego[0], svs[0]))
    times = np.empty(len(ego))
    for k in range(len(ego)):
        start = time.perf_counter()
        u0, state, _ = policy_step(policy, state, ego[k], svs[k])
        jax.block_until_ready(u0)
        times[k] = time.perf_counter() - start
    return times


def as_policy(driver) -> Policy:
    """A `jaxpto.Planner` as its policy, a policy as itself; ValueError for anything else."""
    if isinstance(driver, jaxpto.Planner):
        return driver.policy()
    if isinstance(driver, Policy) and isinstance(getattr(driver, "cfg", None), PlannerConfig):
        return driver
    raise ValueError(f"expected a jaxpto.Planner or a policy (jaxpto.policy.Policy), got {type(driver).__name__}")


def check_dt(dt: float, cfg: PlannerConfig) -> None:
    """ValueError unless a scenario's step dt (s) is the policy's."""
    if abs(dt - cfg.dt) > 1e-12:
        raise ValueError(f"scenario dt ({dt} s) differs from the planner's dt ({cfg.dt} s)")


def check_traffic_params(traffic_params) -> None:
    """ValueError unless traffic_params is a `sim.BehaviourParams` (which validates its values)."""
    if not isinstance(traffic_params, BehaviourParams):
        raise ValueError(f"traffic_params must be a sim.BehaviourParams, got {type(traffic_params).__name__}")


@in_float64
def run_episode(scenario: Scenario, driver, *, time_steps: bool = True,
                traffic_params: BehaviourParams = BehaviourParams()) -> EpisodeLog:
    """Run `scenario` in closed loop with `driver` (a `jaxpto.Planner` or any policy), as one
    compiled program.

    time_steps: also measure the policy's per-step latency (T_solve) by calling its compiled
    step from Python at every recorded state (what a car does at 10 Hz).
    traffic_params: the SVs' IDM and lane-change parameters (`sim.BehaviourParams`).
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
    policy = as_policy(driver)
    check_traffic_params(traffic_params)
    check_dt(scenario.dt, policy.cfg)
    if np.ndim(scenario.ego) != 1:
        raise ValueError("run_episode runs one scenario; vmap `simulate` for a batch")
    # the initial state outside the program, as a car computes it before its first step
    args = (scenario, policy.init(scenario.ego, scenario.svs))
    lower = lambda scenario, state: _simulate_jit.lower(scenario, policy=policy, traffic_params=traffic_params,
                                                        policy_state=state)
    compiled, compile_s = compile_once((policy, traffic_params), lower, *args)
    start = time.perf_counter()
    rollout = jax.block_until_ready(compiled(args[0], policy_state=args[1]))
    wall_s = time.perf_counter() - start
    rollout = jax.device_get(rollout)
    solve_times = time_policy_steps(policy, rollout.ego[:-1], rollout.svs[:-1]) if time_steps else None
    return EpisodeLog(ego=rollout.ego, svs=rollout.svs, inputs=rollout.inputs, info=rollout.info,
                      policy=policy, solve_times=solve_times, episode_wall_s=wall_s, compile_s=compile_s)
