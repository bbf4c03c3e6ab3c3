"""Multi-modal SV behaviour beyond the paper: braking, speed changes, lane changes, cut-ins.

Every SV follows the IDM of `traffic.py` along x. On top of it, per SV (`Behaviour`):

- sudden braking: from `brake_time` for `brake_duration` seconds the SV decelerates at
  least at `brake_decel` (a = min(a_IDM, -brake_decel));
- a speed change: from `speed_change_time` on, its desired speed is `v_des_new`;
- lane changes (`lane_changes`): a MOBIL-like rule (Kesting, Treiber, Helbing 2007) without
  the old follower's term. The SV moves to an adjacent lane when
      incentive   a~_self - a_self + politeness (a~_follower - a_follower) > gain_threshold,
      safety      a~_follower >= -b_safe,  and both new gaps >= s0,
  where a~ are IDM accelerations after the change (the new leader and new follower in the
  target lane; the EV counts as a vehicle, its own speed as its desired speed);
- a cut-in (`cut_in`): once per episode, when the SV drives ahead of the EV in an adjacent
  lane with a bumper gap in `cut_in_gap` and nobody in between, it moves into the EV's lane
  whatever the incentive and whatever the EV must brake (only its own safety counts: a gap
  >= s0 to its new leader and a~_self >= -b_safe).

A lane change is a lateral motion, not a teleport: oy follows the quintic
y_from + (y_to - y_from) s(tau), s = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = (t - t0) / T,
and vy is its derivative, so the planner's constant-velocity prediction sees the lateral
speed (and is wrong when it stops). During a change an SV occupies both its current and its
target lane: it follows the nearer leader of the two, vehicles of both lanes follow it, and
others deciding to change see it in both. Two SVs that would start into the same lane side
by side in the same step do not: only the lower index goes. The next decision waits
`cooldown` seconds after a change ends. With `Behaviour.idm_only(n)` (every mode off) `step` is exactly
`traffic.traffic_step`: the paper's traffic is one setting of this model.

All functions are branch-free JAX (jit, vmap over scenarios).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxpto.road import LANES, lane_index
from jaxpto.validation import as_floats, check_nonnegative, check_positive

from .traffic import IDMParams, find_leaders, idm_acceleration


class Behaviour(NamedTuple):
    """Per-SV behaviour modes, each (n,) (a batch of scenarios adds a leading axis).

    brake_time (s, inf: never), brake_duration (s), brake_decel (m/s^2, > 0);
    speed_change_time (s, inf: never), v_des_new (m/s);
    lane_changes (bool) MOBIL lane changes allowed; cut_in (bool) cuts in front of the EV once.
    """

    brake_time: jax.Array
    brake_duration: jax.Array
    brake_decel: jax.Array
    speed_change_time: jax.Array
    v_des_new: jax.Array
    lane_changes: jax.Array
    cut_in: jax.Array

    @classmethod
    def idm_only(cls, n: int, v_des=None) -> "Behaviour":
        """Every mode off for n SVs: the paper's IDM-only traffic (v_des: the v_des_new entries,
        default 0; traced values stay traced)."""
        inf, zero, off = np.full((n,), np.inf), np.zeros((n,)), np.zeros((n,), bool)
        return cls(inf, zero, zero, inf, zero if v_des is None else v_des, off, off)


@dataclasses.dataclass(frozen=True)
class BehaviourParams:
    """Static parameters of lane changes (hashable: a jit static argument).

    idm               the IDM along x.
    lanes             lane centre lines (m); an SV changes only between adjacent ones.
    change_duration   T of the lateral quintic (s).
    politeness        MOBIL politeness factor p.
    gain_threshold    MOBIL incentive threshold (m/s^2).
    b_safe            MOBIL safety limit on the deceleration of the new follower and of the
                      changing SV itself (m/s^2; below the IDM's clip, else it never binds).
    cooldown          wait after a change before the next decision (s).
    cut_in_gap        (min, max) bumper gap ahead of the EV (m) at which a cut-in starts.
    """

    idm: IDMParams = IDMParams()
    lanes: tuple = LANES
    change_duration: float = 3.0
    politeness: float = 0.3
    gain_threshold: float = 0.2
    b_safe: float = 2.0
    cooldown: float = 4.0
    cut_in_gap: tuple = (0.5, 10.0)

    def __post_init__(self) -> None:
        if not isinstance(self.idm, IDMParams):
            raise ValueError(f"idm must be an IDMParams, got {type(self.idm).__name__}")
        lanes = as_floats("lanes", self.lanes)
        if not lanes or not all(math.isfinite(y) for y in lanes):
            raise ValueError(f"lanes must be a non-empty sequence of finite lane centres, got {self.lanes!r}")
        object.__setattr__(self, "lanes", lanes)
        for name in ("change_duration", "b_safe"):
            check_positive(f"BehaviourParams.{name}", getattr(self, name))
        for name in ("politeness", "gain_threshold", "cooldown"):
            check_nonnegative(f"BehaviourParams.{name}", getattr(self, name))
        gap = as_floats("cut_in_gap", self.cut_in_gap)
        if len(gap) != 2 or not (0.0 <= gap[0] <= gap[1] < math.inf):
            raise ValueError(f"cut_in_gap must be (min, max) with 0 <= min <= max, got {self.cut_in_gap!r}")
        object.__setattr__(self, "cut_in_gap", gap)


class TrafficState(NamedTuple):
    """What the traffic carries between steps: svs (n, 4) [ox, oy, vx, vy]; per SV (n,):
    lane_from, lane_to (m) of the last or current lane change, change_start (s, -inf: none
    yet), cut_in_done (bool)."""

    svs: jax.Array
    lane_from: jax.Array
    lane_to: jax.Array
    change_start: jax.Array
    cut_in_done: jax.Array

    @classmethod
    def initial(cls, svs) -> "TrafficState":
        svs = jnp.asarray(svs, float)
        n = svs.shape[0]
        return cls(svs, svs[:, 1], svs[:, 1], jnp.full((n,), -jnp.inf), jnp.zeros((n,), bool))


def _lanes_held(state: TrafficState, t, change_duration: float):
    """Per SV (n,): whether a lane change is under way at time t, and the lateral position
    of the second lane it occupies meanwhile (its target; its own oy when not changing)."""
    changing = t < state.change_start + change_duration
    return changing, jnp.where(changing, state.lane_to, state.svs[:, 1])


def _quintic(tau):
    """Position s(tau) and rate ds/dtau of the lateral profile; tau clipped to [0, 1]."""
    tau = jnp.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2), 30.0 * tau ** 2 * (1.0 - tau) ** 2


def neighbours(x, y_lane, cx, cy, cy_target, cv, exclude, half_width):
    """Nearest vehicle ahead of and behind position x in the lane centred at y_lane.

    x, y_lane: (n, k) query points; cx, cy, cy_target, cv (c,) candidate vehicles (a vehicle
    is in the lanes of both cy and cy_target); exclude (n, c) bool.
    Returns gap_ahead, v_ahead, gap_behind (centre distances, inf if none), index_behind
    (n, k); v_ahead and index_behind are arbitrary where there is no such vehicle.
    """
    in_lane = ((jnp.abs(cy - y_lane[..., None]) <= half_width)
               | (jnp.abs(cy_target - y_lane[..., None]) <= half_width)) & ~exclude[:, None, :]
    offset = cx - x[..., None]                                           # (n, k, c)
    ahead = jnp.where(in_lane & (offset > 0), offset, jnp.inf)
    behind = jnp.where(in_lane & (offset <= 0), -offset, jnp.inf)
    lead, follow = jnp.argmin(ahead, -1), jnp.argmin(behind, -1)
    return jnp.min(ahead, -1), cv[lead], jnp.min(behind, -1), follow


class LaneChangeOptions(NamedTuple):
    """The MOBIL view of moving right or left, per decider (d, 2): incentive (m/s^2), allowed
    (there is room and it is safe), follower (index of the new follower among the candidate
    vehicles; any value where there is none), gap_lead (centre distance to the new leader,
    inf if none), a_self_new (the decider's IDM acceleration behind the new leader)."""

    incentive: jax.Array
    allowed: jax.Array
    follower: jax.Array
    gap_lead: jax.Array
    a_self_new: jax.Array


def lane_change_options(x, v, v_des, a_self, y_target, cx, cy, cy_target, cv, c_vdes, exclude,
                        p: BehaviourParams) -> LaneChangeOptions:
    """MOBIL (module docstring) for d deciders at x (d,) with speed v (d,), desired speed
    v_des (d,) and current IDM acceleration a_self (d,), moving to the lane centres y_target
    (d, 2), among the candidate vehicles cx, cy, cy_target, cv, c_vdes (c,) (a vehicle is in
    the lanes of both cy and cy_target); exclude (d, c) bool: the decider itself."""
    L, idm = p.idm.length, p.idm
    gap_lead, v_lead, gap_follow, follower = neighbours(
        jnp.broadcast_to(x[:, None], y_target.shape), y_target, cx, cy, cy_target, cv, exclude,
        idm.lane_half_width)
    a_self_new = idm_acceleration(v[:, None], v_des[:, None], gap_lead - L, v[:, None] - v_lead, idm)
    v_f, vdes_f = cv[follower], c_vdes[follower]
    has_follower = jnp.isfinite(gap_follow)
    # the new follower before (behind the new leader) and after (behind the decider) the change
    a_f = idm_acceleration(v_f, vdes_f, gap_follow + gap_lead - L, v_f - v_lead, idm)
    a_f_new = idm_acceleration(v_f, vdes_f, gap_follow - L, v_f - v[:, None], idm)
    a_f, a_f_new = jnp.where(has_follower, a_f, 0.0), jnp.where(has_follower, a_f_new, 0.0)
    incentive = a_self_new - a_self[:, None] + p.politeness * (a_f_new - a_f)
    room = (gap_lead - L >= idm.s0) & (gap_follow - L >= idm.s0)
    safe = (a_f_new >= -p.b_safe) & (a_self_new >= -p.b_safe)
    return LaneChangeOptions(incentive, room & safe, follower, gap_lead, a_self_new)


def adjacent_lanes(y, lanes):
    """The lanes right and left of the lane nearest to y (any shape): (index (..., 2), exists
    (..., 2) bool, centre (..., 2) m), lanes sorted from right to left."""
    lanes = jnp.sort(jnp.asarray(lanes))
    target = lane_index(y, lanes)[..., None] + jnp.array([-1, 1])
    exists = (target >= 0) & (target < lanes.size)
    return target, exists, lanes[jnp.clip(target, 0, lanes.size - 1)]


def _lane_decisions(state: TrafficState, v_des, behaviour: Behaviour, ego, t, p: BehaviourParams):
    """Per SV: whether a lane change starts now and its target lane centre (n,)."""
    svs = state.svs
    n = svs.shape[0]
    ox, oy, vx = svs[:, 0], svs[:, 1], svs[:, 2]
    target, exists, y_target = adjacent_lanes(oy, p.lanes)                 # (n, 2) right, left
    # every vehicle: the SVs and the EV (speed along x); the EV's desired speed is its speed
    ego_vx = ego[3] * jnp.cos(ego[2])
    cx, cy = jnp.concatenate([ox, ego[:1]]), jnp.concatenate([oy, ego[1:2]])
    cv = jnp.concatenate([vx, ego_vx[None]])
    c_vdes = jnp.concatenate([v_des, ego_vx[None]])
    _, own_target = _lanes_held(state, t, p.change_duration)
    cy_target = jnp.concatenate([own_target, ego[1:2]])
    L, idm = p.idm.length, p.idm
    gap_now, v_lead_now = find_leaders(svs, ego, idm, own_target)
    a_self = idm_acceleration(vx, v_des, gap_now, vx - v_lead_now, idm)
    options = lane_change_options(ox, vx, v_des, a_self, y_target, cx, cy, cy_target, cv, c_vdes,
                                  jnp.eye(n, n + 1, dtype=bool), p)
    mobil = exists & options.allowed & (options.incentive > p.gain_threshold)
    mobil &= behaviour.lane_changes[:, None]
    best = jnp.argmax(jnp.where(mobil, options.incentive, -jnp.inf), axis=1)
    # cut-in: the EV in an adjacent lane, this SV ahead of it within the gap window and
    # nobody in between (its new follower is the EV)
    ego_lane = lane_index(ego[1], p.lanes)
    bumper_gap = ox - ego[0] - L
    to_ego = ((target == ego_lane) & exists & (options.follower == n) & (options.gap_lead - L >= idm.s0)
              & (options.a_self_new >= -p.b_safe))                          # (n, 2)
    cut_in = (behaviour.cut_in & ~state.cut_in_done & jnp.any(to_ego, axis=1)
              & (bumper_gap >= p.cut_in_gap[0]) & (bumper_gap <= p.cut_in_gap[1]))
    direction = jnp.where(cut_in, jnp.argmax(to_ego, axis=1), best)
    free = t >= state.change_start + p.change_duration + p.cooldown
    start = free & (cut_in | jnp.any(mobil, axis=1))
    y_new = y_target[jnp.arange(n), direction]
    # two SVs starting into the same lane within a car length plus the safety gaps of
    # each other: only the first (lowest index) goes
    near = jnp.abs(ox[:, None] - ox[None, :]) < 2.0 * (L + idm.s0)
    conflict = start[None, :] & (y_new[:, None] == y_new[None, :]) & near & jnp.tri(n, k=-1, dtype=bool)
    start &= ~jnp.any(conflict, axis=1)
    return start, cut_in & start, y_new


def step(state: TrafficState, v_des0, behaviour: Behaviour, ego, t, dt: float,
         params: BehaviourParams = BehaviourParams()) -> TrafficState:
    """One step of dt seconds at time t (s) for every SV; ego (5,) the EV at time t.

    Along x: explicit Euler of the IDM (with braking and speed changes); across: a lane
    change that starts now or is under way follows the quintic (module docstring).
    """
    svs = state.svs
    idm = params.idm
    v_des = jnp.where(t >= behaviour.speed_change_time, behaviour.v_des_new, v_des0)
    start, cut_in, y_new = _lane_decisions(state, v_des, behaviour, ego, t, params)
    state = state._replace(
        lane_from=jnp.where(start, svs[:, 1], state.lane_from),
        lane_to=jnp.where(start, y_new, state.lane_to),
        change_start=jnp.where(start, t, state.change_start),
        cut_in_done=state.cut_in_done | cut_in)
    changing, second_lane = _lanes_held(state, t, params.change_duration)
    # longitudinal: the nearer leader of the current and (while changing) the target lane
    vx = svs[:, 2]
    gap, leader_speed = find_leaders(svs, ego, idm, second_lane)
    a = idm_acceleration(vx, v_des, gap, vx - leader_speed, idm)
    braking = (t >= behaviour.brake_time) & (t < behaviour.brake_time + behaviour.brake_duration)
    a = jnp.where(braking, jnp.minimum(a, -behaviour.brake_decel), a)
    ox_next = svs[:, 0] + dt * vx
    vx_next = jnp.maximum(vx + dt * a, 0.0)
    # lateral: the quintic at t + dt (positions and rates), or straight on when not changing
    T = params.change_duration
    s, ds = _quintic((t + dt - state.change_start) / T)      # ds = 0 once the change ends
    lateral = state.lane_to - state.lane_from
    oy_next = jnp.where(changing, state.lane_from + lateral * s, svs[:, 1] + dt * svs[:, 3])
    vy_next = jnp.where(changing, lateral * ds / T, svs[:, 3])
    return state._replace(svs=jnp.stack([ox_next, oy_next, vx_next, vy_next], axis=1))
