"""What drives the EV in a simulator: a policy, a pair of pure functions.

    state = policy.init(ego, svs)                        # before the first step
    u0, state, info = policy.step(state, ego, svs)       # at every control step

ego (5,) [px, py, theta, v, omega], svs (n, 4) [ox, oy, vx, vy] (any n >= 0; `valid`, an
optional (n,) bool, marks the real rows of a padded array); u0 (2,) [a, omega_dot] the input to
apply for one step of `cfg.dt`; state and info are pytrees: what the policy carries to its
next step, and what a log records of this one. Both functions are traceable (jit, scan, vmap),
so a simulator can run a whole episode, and a batch of episodes, as one program.

A policy is a hashable value (a frozen dataclass): two equal policies share a compiled
episode. `cfg` is the `PlannerConfig` it drives with (step dt, bounds, lanes, cruise speed
v_goal), which the episode metrics use too. The planner is one policy
(`jaxpto.Planner.policy()`); the simulator's baseline drivers are others (`sim.drivers`).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from .config import PlannerConfig


@runtime_checkable
class Policy(Protocol):
    """The interface the simulators take (module docstring)."""

    name: str
    cfg: PlannerConfig

    def init(self, ego, svs) -> Any:
        ...

    def step(self, state, ego, svs, valid=None) -> tuple[Any, Any, Any]:
        ...
