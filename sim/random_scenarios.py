"""Random congested three-lane scenarios with multi-modal SV behaviour, from a `jax.random` key.

Each scenario: the EV at x = 0 in a random lane at a random speed; n SVs, each in a random
lane, queued along x (the EV's lane starts ahead of the EV, the other lanes start behind it),
at random speeds below random desired speeds. A queue starts in the IDM's equilibrium: each
SV's gap to the one ahead is the gap at which its IDM acceleration is zero (times a random
factor >= 1; for an SV near its desired speed the gap is capped at 3 s*, and it eases off by
at most a_max / 9), so nobody brakes at t = 0; the EV starts beyond its RSS distance behind the
first SV of its lane. Nobody overlaps at t = 0. Each SV draws its behaviour modes
(`sim.behaviour.Behaviour`) independently with the rates of `TrafficSettings`;
`SETTINGS["idm"]` is the paper's IDM-only traffic.

Every scenario is avoidable: a drawn candidate is kept only if the EV, braking in its lane
from t = 0 at `ev_brake` (the planner's emergency limit, `PlannerConfig.a_emergency`) with
the traffic reacting, is responsible for no contact (`sim.responsibility`); the others are
rejected and the next candidate drawn (`sample` reports how many).

    scenarios = random_scenarios(jax.random.key(0), 1000, SETTINGS["mixed"])   # a batch
    one = scenario_at(scenarios, 17)
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxpto.compile import jit
from jaxpto.config import PlannerConfig
from jaxpto.geometry import LENGTH
from jaxpto.precision import in_float64
from jaxpto.road import LANES

from .behaviour import Behaviour
from .closed_loop import simulate
from .drivers import EmergencyBraking
from .responsibility import ResponsibilityParams, contacts, rss_distance
from .scenario import DT, Scenario
from .traffic import IDMParams

_CANDIDATES = 256   # candidates drawn and checked per round
_STATIC = dict(static=True)   # a field that fixes the sampler's program (a shape, or the driver's braking)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TrafficSettings:
    """How random scenarios are drawn (ranges are (low, high), uniform).

    n_svs            number of SVs per scenario.
    duration         episode length (s).
    ev_speed         the EV's initial speed (m/s).
    ev_gap           bumper gap from the EV to the first SV ahead in its lane (m), on top of
                     the EV's RSS distance behind it (braking at ev_brake).
    ev_brake         the EV's braking capability (m/s^2) that the gap and the avoidability
                     check assume: the planner's emergency limit (-PlannerConfig.a_emergency).
    sv_speed         SV initial speeds (m/s).
    v_des_spread     desired speed = initial speed + uniform(0, spread) (m/s): nobody starts
                     above its desired speed (the IDM would brake at once).
    gap_factor       a queued SV's gap = its IDM equilibrium gap to the one ahead times this.
    rear_start       x of the last SV of the other lanes, behind the EV (m).
    brake, speed_change, lane_change, cut_in: probability that an SV has the mode.
    brake_decel      sudden braking deceleration (m/s^2); brake_duration (s);
    event_window     when braking and speed changes happen (s).
    v_des_new        the desired speed after a speed change (m/s).

    A pytree: n_svs, duration and ev_brake are static (they fix the sampler's compiled
    program); the rates and ranges are its inputs, so changing them compiles nothing new.
    """

    n_svs: int = dataclasses.field(default=12, metadata=_STATIC)
    duration: float = dataclasses.field(default=20.0, metadata=_STATIC)
    ev_speed: tuple = (10.0, 15.0)
    ev_gap: tuple = (5.0, 25.0)
    ev_brake: float = dataclasses.field(default=6.0, metadata=_STATIC)
    sv_speed: tuple = (6.0, 12.0)
    v_des_spread: float = 1.5
    gap_factor: tuple = (1.0, 1.5)
    rear_start: tuple = (-50.0, -10.0)
    brake: float = 0.0
    speed_change: float = 0.0
    lane_change: float = 0.0
    cut_in: float = 0.0
    brake_decel: tuple = (3.0, 6.0)
    brake_duration: tuple = (1.0, 3.0)
    event_window: tuple = (1.0, 15.0)
    v_des_new: tuple = (3.0, 14.0)


SETTINGS = {
    "idm": TrafficSettings(),
    "mixed": TrafficSettings(brake=0.15, speed_change=0.3, lane_change=0.4, cut_in=0.2),
}


def equilibrium_gap(v, v_des, v_leader, p: IDMParams = IDMParams()):
    """The bumper gap (m) at which the IDM acceleration of a vehicle at speed v (desired
    v_des) behind one at v_leader is zero, s*(v, v - v_leader) / sqrt(1 - (v / v_des)^delta),
    the free-road factor capped at 3 (a vehicle near its desired speed gets 3 s*)."""
    s_star = p.s0 + jnp.maximum(0.0, v * p.T + v * (v - v_leader) / (2.0 * jnp.sqrt(p.a_max * p.b)))
    free = 1.0 - (v / jnp.maximum(v_des, 1e-9)) ** p.delta
    return s_star / jnp.sqrt(jnp.maximum(free, 1.0 / 9.0))


# The draws of one candidate, by index into jax.random.split(its key, 20). Each jax.random
# call compiles a threefry program of its own (about 0.5 s on the CPU), so the draws of one
# shape are made by one vmapped call: the same values as a call per key, and the sampler's
# program compiles in half the time (4.3-4.7 s against 9.6-10.7 s for 18 calls, 2026-12-24).
_EV_LANE, _LANE, _EV_SPEED, _EV_GAP, _REAR_START = 0, 1, 4, 6, 7
_PER_SV = dict(vx=2, v_des=3, gap=5, brake=8, speed_change=9, lane_change=10, cut_in=11,
               brake_time=12, brake_duration=13, brake_decel=14, speed_change_time=15, v_des_new=16)


def _uniforms(keys, shape):
    """jax.random.uniform(key, shape) for each key of keys (k,): (k, *shape)."""
    return jax.vmap(lambda key: jax.random.uniform(key, shape))(keys)


def _scaled(u, bounds):
    """u in [0, 1) mapped to [low, high), as jax.random.uniform maps its draws."""
    low, high = bounds
    return jnp.maximum(low, u * (high - low) + low)


def _sample(key, s: TrafficSettings) -> Scenario:
    """One random candidate scenario (traced: built from tracers, it is not validated here)."""
    n, lanes = s.n_svs, jnp.asarray(LANES)
    keys = jax.random.split(key, 20)
    per_sv = dict(zip(_PER_SV, _uniforms(keys[jnp.array(list(_PER_SV.values()))], (n,))))
    u_ev_speed, u_ev_gap = _uniforms(keys[jnp.array([_EV_SPEED, _EV_GAP])], ())
    ev_lane = jax.random.randint(keys[_EV_LANE], (), 0, lanes.size)
    lane = jax.random.randint(keys[_LANE], (n,), 0, lanes.size)
    vx = _scaled(per_sv["vx"], s.sv_speed)
    v_des = vx + _scaled(per_sv["v_des"], (0.0, s.v_des_spread))
    ev_speed = _scaled(u_ev_speed, s.ev_speed)
    # a lane's SVs queue in index order, each behind the next one of its lane (its leader)
    same = lane[:, None] == lane[None, :]
    later = jnp.arange(n)[None, :] > jnp.arange(n)[:, None]
    ahead = same & later
    first = ahead & (jnp.cumsum(ahead, axis=1) == 1)                  # the next SV of its lane
    v_leader = jnp.where(jnp.any(ahead, axis=1), jnp.sum(jnp.where(first, vx[None, :], 0.0), axis=1), vx)
    gap = equilibrium_gap(vx, v_des, v_leader) * _scaled(per_sv["gap"], s.gap_factor)
    step = LENGTH + gap                                              # centre-to-centre spacing
    # queue starts: ahead of the EV in its lane (beyond its RSS distance to the first SV),
    # behind it in the others
    mine = lane == ev_lane
    first_speed = jnp.sum(jnp.where(mine & (jnp.cumsum(mine) == 1), vx, 0.0))   # 0 if none
    rss = rss_distance(ev_speed, first_speed, ResponsibilityParams(braking=s.ev_brake))
    ev_start = LENGTH + _scaled(u_ev_gap, s.ev_gap) + jnp.where(jnp.any(mine), rss, 0.0)
    start = jnp.where(jnp.arange(lanes.size) == ev_lane, ev_start,
                      jax.random.uniform(keys[_REAR_START], (lanes.size,), minval=s.rear_start[0],
                                         maxval=s.rear_start[1]))
    in_lane = lane[:, None] == jnp.arange(lanes.size)               # (n, lanes)
    before = jnp.cumsum(jnp.where(in_lane, step[:, None], 0.0), axis=0) - jnp.where(in_lane, step[:, None], 0.0)
    ox = start[lane] + jnp.sum(jnp.where(in_lane, before, 0.0), axis=1)
    svs = jnp.stack([ox, lanes[lane], vx, jnp.zeros(n)], axis=1)
    ego = jnp.array([0.0, 0.0, 0.0, 0.0, 0.0]).at[1].set(lanes[ev_lane]).at[3].set(ev_speed)
    has = {mode: per_sv[mode] < getattr(s, mode) for mode in ("brake", "speed_change", "lane_change", "cut_in")}
    behaviour = Behaviour(
        brake_time=jnp.where(has["brake"], _scaled(per_sv["brake_time"], s.event_window), jnp.inf),
        brake_duration=_scaled(per_sv["brake_duration"], s.brake_duration),
        brake_decel=_scaled(per_sv["brake_decel"], s.brake_decel),
        speed_change_time=jnp.where(has["speed_change"], _scaled(per_sv["speed_change_time"], s.event_window),
                                    jnp.inf),
        v_des_new=_scaled(per_sv["v_des_new"], s.v_des_new),
        lane_changes=has["lane_change"], cut_in=has["cut_in"])
    return Scenario(ego, svs, v_des, s.duration, DT, behaviour)


def avoidable(scenario: Scenario, ev_brake: float = 6.0):
    """Whether the EV, braking in its lane from t = 0 at ev_brake (m/s^2) down to standstill
    while the traffic reacts, is responsible for no contact: () bool. Traceable (vmap it)."""
    braking = EmergencyBraking(PlannerConfig(a_emergency=-ev_brake))
    rollout = simulate(scenario, braking)
    return ~jnp.any(contacts(rollout.ego, rollout.svs, scenario.dt,
                             ResponsibilityParams(braking=ev_brake)).ev_at_fault)


@jit
def _indexed_keys(key, first):
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(first + jnp.arange(_CANDIDATES))


# the settings are a pytree: one program per shape (n_svs, duration) and ev_brake, whatever the
# rates and ranges
_candidates = jit(jax.vmap(lambda key, s: (lambda c: (c, avoidable(c, s.ev_brake)))(_sample(key, s)),
                           in_axes=(0, None)))


class Sampled(NamedTuple):
    """scenarios: the batch; candidates: how many were drawn; rejected: how many of them were
    not avoidable."""

    scenarios: Scenario
    candidates: int
    rejected: int


@in_float64
def sample(key, n_scenarios: int, settings: TrafficSettings = TrafficSettings()) -> Sampled:
    """n_scenarios avoidable random scenarios as one batched Scenario (a leading axis on every
    array), and how many candidates were drawn and rejected to find them.

    key: a `jax.random` key (`jax.random.key(seed)`). Candidate i is drawn from (key, i); the
    scenarios are the avoidable candidates in order, so the same key gives the same
    scenarios and a larger batch begins with a smaller one.
    """
    if not isinstance(settings, TrafficSettings):
        raise ValueError(f"settings must be a sim.TrafficSettings, got {type(settings).__name__}")
    if int(n_scenarios) < 1 or settings.n_svs < 0:
        raise ValueError(f"need n_scenarios >= 1 and n_svs >= 0, got {n_scenarios}, {settings.n_svs}")
    kept, drawn = [], 0
    while sum(len(np.flatnonzero(ok)) for _, ok in kept) < int(n_scenarios):
        batch, ok = jax.device_get(_candidates(_indexed_keys(key, drawn), settings))
        kept.append((batch, np.asarray(ok)))
        drawn += _CANDIDATES
        if drawn >= 100 * int(n_scenarios) and not any(np.any(ok) for _, ok in kept):
            raise ValueError("no avoidable scenario among the first candidates: check the settings")
    index = np.concatenate([np.flatnonzero(ok) + i * _CANDIDATES for i, (_, ok) in enumerate(kept)])
    last = int(index[int(n_scenarios) - 1])               # the last candidate used
    leaves = jax.tree.map(lambda *a: np.concatenate(a), *[b for b, _ in kept])
    scenarios = jax.tree.map(lambda a: a[index[:int(n_scenarios)]], leaves)
    rejected = (last + 1) - int(n_scenarios)
    return Sampled(scenarios, last + 1, rejected)


def random_scenarios(key, n_scenarios: int, settings: TrafficSettings = TrafficSettings()) -> Scenario:
    """n_scenarios avoidable random scenarios as one batched Scenario (`sample`)."""
    return sample(key, n_scenarios, settings).scenarios


def scenario_at(batch: Scenario, i: int) -> Scenario:
    """Scenario i of a batch, validated (a ValueError if it is not a valid scenario)."""
    one = jax.tree.map(lambda a: a[i], batch)
    return Scenario(one.ego, one.svs, one.sv_v_des, batch.duration, batch.dt, one.behaviour)
