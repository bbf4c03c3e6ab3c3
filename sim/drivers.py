"""Baseline drivers of the EV, as policies (`jaxpto.policy.Policy`): what a planner is compared with.

`IDMDriver(cfg)` drives the EV by the traffic model the SVs use (`sim.traffic`,
`sim.behaviour`), within the EV's own bounds (cfg):

- along the road, the IDM with the desired speed cfg.v_goal behind the nearest SV ahead in
  its lane (while it changes lanes: the nearer leader of both lanes), its acceleration
  clipped to [a_min, a_max];
- with `lane_changes=True` (the name "idm-mobil"), MOBIL lane changes to an adjacent lane of
  cfg.lanes by the SVs' rule (`behaviour.lane_change_options`: incentive above the threshold,
  a safe new follower and room), at most one every change_duration + cooldown seconds; with
  `lane_changes=False` ("idm-lane") it keeps its lane.

The EV sees the SVs' states only: an SV with a lateral speed above 0.1 m/s counts in the lane
it moves towards as well as its own. A lane change is steered through the EV's kinematic
model (input omega_dot) by the lane-keeping cascade of `jaxpto.lateral`.

`EmergencyBraking(cfg)` brakes in its lane at cfg.a_emergency down to standstill (the
planner's fail-safe, `jaxpto.failsafe`): the driver the scenario generator's avoidability
check assumes.

Everything is branch-free JAX: the drivers run inside the compiled episode like the planner.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxpto.config import PlannerConfig
from jaxpto.failsafe import braking_input
from jaxpto.lateral import TAU_THETA, TAU_Y, steer_to
from jaxpto.road import LANE_WIDTH, nearest_lane_centre

from .behaviour import BehaviourParams, adjacent_lanes, lane_change_options, neighbours
from .traffic import idm_acceleration

DRIVERS = ("idm-mobil", "idm-lane")
_MOVING_SIDEWAYS = 0.1   # m/s: an SV this fast across the road also occupies the lane it moves to


class DriverState(NamedTuple):
    """y_target () the lane centre the EV drives in or changes to (m); since_change () time
    since the last lane change started (s)."""

    y_target: jax.Array
    since_change: jax.Array


class DriverInfo(NamedTuple):
    """What a log records of a driver's step: y_goal () its target lane centre (m); v_ref ()
    its desired speed (m/s); gap () bumper gap to its leader (m, inf: none); lane_change ()
    bool, a lane change starts at this step."""

    y_goal: jax.Array
    v_ref: jax.Array
    gap: jax.Array
    lane_change: jax.Array


@dataclasses.dataclass(frozen=True)
class IDMDriver:
    """The EV driven by the IDM, with (`lane_changes`) or without MOBIL lane changes.

    cfg: the EV's bounds, lanes, step and desired speed (v_goal); traffic: the IDM and MOBIL
    parameters (those of the SVs by default); tau_y, tau_theta: the lateral controller's time
    constants (s)."""

    cfg: PlannerConfig = PlannerConfig()
    lane_changes: bool = True
    traffic: BehaviourParams = BehaviourParams()
    tau_y: float = TAU_Y
    tau_theta: float = TAU_THETA

    @property
    def name(self) -> str:
        return DRIVERS[0] if self.lane_changes else DRIVERS[1]

    def init(self, ego, svs=None) -> DriverState:
        ego = jnp.asarray(ego)
        return DriverState(nearest_lane_centre(ego[1], self.cfg.lanes), jnp.asarray(jnp.inf))

    def step(self, state: DriverState, ego, svs, valid=None):
        cfg, p = self.cfg, self.traffic
        n = svs.shape[0]
        valid = jnp.ones((n,), bool) if valid is None else valid
        px, py, v = ego[0], ego[1], ego[3]
        vx = v * jnp.cos(ego[2])
        # the candidate vehicles: the SVs, then the EV itself (excluded from its own search)
        sideways = jnp.where(jnp.abs(svs[:, 3]) > _MOVING_SIDEWAYS, jnp.sign(svs[:, 3]) * LANE_WIDTH, 0.0)
        cx, cy = jnp.concatenate([svs[:, 0], px[None]]), jnp.concatenate([svs[:, 1], py[None]])
        cy_target = jnp.concatenate([svs[:, 1] + sideways, py[None]])
        cv = jnp.concatenate([svs[:, 2], vx[None]])
        exclude = jnp.concatenate([~valid, jnp.ones((1,), bool)])[None]                  # (1, n+1)
        # the leader: the nearer of those in the current lane and the target lane
        lanes_now = jnp.stack([nearest_lane_centre(py, cfg.lanes), state.y_target])[None]  # (1, 2)
        gap_ahead, v_ahead, _, _ = neighbours(jnp.stack([px, px])[None], lanes_now, cx, cy, cy_target, cv,
                                              exclude, p.idm.lane_half_width)
        lead = jnp.argmin(gap_ahead[0])
        gap = gap_ahead[0, lead] - p.idm.length
        a_idm = idm_acceleration(vx, cfg.v_goal, gap, vx - jnp.where(jnp.isfinite(gap), v_ahead[0, lead], vx), p.idm)
        y_target, started = self._lane_choice(state, ego, a_idm, cx, cy, cy_target, cv, exclude)
        since = jnp.where(started, 0.0, state.since_change + cfg.dt)
        u0 = jnp.stack([jnp.clip(a_idm, cfg.a_min, cfg.a_max), steer_to(ego, y_target, cfg, self.tau_y, self.tau_theta)])
        return u0, DriverState(y_target, since), DriverInfo(y_target, jnp.asarray(cfg.v_goal), gap, started)

    def _lane_choice(self, state: DriverState, ego, a_self, cx, cy, cy_target, cv, exclude):
        """(target lane centre, whether a change starts now) by MOBIL, when allowed."""
        cfg, p = self.cfg, self.traffic
        if not self.lane_changes:
            return state.y_target, jnp.asarray(False)
        _, exists, y_side = adjacent_lanes(state.y_target[None], cfg.lanes)              # (1, 2)
        vx = cv[-1]
        c_vdes = jnp.where(jnp.arange(cv.shape[0]) == cv.shape[0] - 1, cfg.v_goal, cv)   # SVs: their speed
        options = lane_change_options(ego[:1], vx[None], jnp.asarray(cfg.v_goal)[None], a_self[None], y_side,
                                      cx, cy, cy_target, cv, c_vdes, exclude, p)
        mobil = exists & options.allowed & (options.incentive > p.gain_threshold)       # (1, 2)
        settled = jnp.abs(ego[1] - state.y_target) < 0.5
        start = jnp.any(mobil) & settled & (state.since_change >= p.change_duration + p.cooldown)
        best = jnp.argmax(jnp.where(mobil[0], options.incentive[0], -jnp.inf))
        return jnp.where(start, y_side[0, best], state.y_target), start


@dataclasses.dataclass(frozen=True)
class EmergencyBraking:
    """Braking in the lane at cfg.a_emergency from the first step to standstill; state: the
    lane centre it keeps (m); info: a DriverInfo (v_ref 0)."""

    cfg: PlannerConfig = PlannerConfig()
    name: str = "emergency-braking"

    def init(self, ego, svs=None):
        return nearest_lane_centre(jnp.asarray(ego)[1], self.cfg.lanes)

    def step(self, y_lane, ego, svs, valid=None):
        u0 = braking_input(ego, y_lane, self.cfg)
        return u0, y_lane, DriverInfo(y_lane, jnp.zeros(()), jnp.full((), jnp.inf), jnp.asarray(False))


def driver(name: str, cfg: PlannerConfig) -> IDMDriver:
    """The baseline driver called `name` ("idm-mobil" or "idm-lane") with the EV's cfg."""
    if name not in DRIVERS:
        raise ValueError(f"unknown driver {name!r}: expected one of {DRIVERS}")
    if not isinstance(cfg, PlannerConfig):
        raise ValueError(f"cfg must be a PlannerConfig, got {type(cfg).__name__}")
    return IDMDriver(cfg, lane_changes=name == DRIVERS[0])
