"""Random congested three-lane scenarios with multi-modal SV behaviour, from a `jax.random` key.

Each scenario: the EV at x = 0 in a random lane at a random speed; n SVs, each in a random
lane, queued along x with random bumper gaps (the EV's lane starts ahead of the EV, the other
lanes start behind it), random speeds and desired speeds near them. Nobody overlaps at
t = 0 by construction. Each SV draws its behaviour modes (`sim.behaviour.Behaviour`)
independently with the rates of `TrafficSettings`; `SETTINGS["idm"]` is the paper's
IDM-only traffic.

    scenarios = random_scenarios(jax.random.key(0), 1000, SETTINGS["mixed"])   # a batch
    one = scenario_at(scenarios, 17)
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxpto.geometry import LENGTH
from jaxpto.precision import in_float64
from jaxpto.road import LANES

from .behaviour import Behaviour
from .scenario import DT, Scenario
from .traffic import IDMParams


@dataclasses.dataclass(frozen=True)
class TrafficSettings:
    """How random scenarios are drawn (ranges are (low, high), uniform).

    n_svs            number of SVs per scenario.
    duration         episode length (s).
    ev_speed         the EV's initial speed (m/s).
    ev_gap           bumper gap from the EV to the first SV ahead in its lane (m), on top of
                     (v_EV - v_SV)^2 / (2 ev_brake), so that no collision is unavoidable.
    ev_brake         the EV's braking capability assumed for that (m/s^2; the planner's a_min).
    sv_speed         SV initial speeds (m/s).
    v_des_spread     desired speed = initial speed + uniform(-spread, spread), >= 0 (m/s).
    headway          bumper gap between consecutive SVs of a lane = s0 + headway * max SV speed
                     (s; at least safe to stop from the largest closing speed).
    rear_start       x of the last SV of the other lanes, behind the EV (m).
    brake, speed_change, lane_change, cut_in: probability that an SV has the mode.
    brake_decel      sudden braking deceleration (m/s^2); brake_duration (s);
    event_window     when braking and speed changes happen (s).
    v_des_new        the desired speed after a speed change (m/s).
    """

    n_svs: int = 12
    duration: float = 20.0
    ev_speed: tuple = (10.0, 15.0)
    ev_gap: tuple = (5.0, 25.0)
    ev_brake: float = 1.5
    sv_speed: tuple = (6.0, 12.0)
    v_des_spread: float = 1.5
    headway: tuple = (0.5, 2.0)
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


def _uniform(key, shape, bounds):
    return jax.random.uniform(key, shape, minval=bounds[0], maxval=bounds[1])


def _sample(key, s: TrafficSettings) -> Scenario:
    """One random scenario (traced: built from tracers, it is not validated here)."""
    n, lanes = s.n_svs, jnp.asarray(LANES)
    k = iter(jax.random.split(key, 20))   # more than enough draws
    ev_lane = jax.random.randint(next(k), (), 0, lanes.size)
    lane = jax.random.randint(next(k), (n,), 0, lanes.size)
    gap = IDMParams().s0 + _uniform(next(k), (n,), s.headway) * s.sv_speed[1]
    step = LENGTH + gap                                              # centre-to-centre spacing
    vx = _uniform(next(k), (n,), s.sv_speed)
    ev_speed = _uniform(next(k), (), s.ev_speed)
    # queue starts: ahead of the EV in its lane (beyond the gap the EV needs to slow down
    # to the first SV's speed), behind it in the others
    mine = lane == ev_lane
    first_speed = jnp.sum(jnp.where(mine & (jnp.cumsum(mine) == 1), vx, 0.0))   # 0 if none
    closing = jnp.where(jnp.any(mine), jnp.maximum(ev_speed - first_speed, 0.0), 0.0)
    ev_start = LENGTH + _uniform(next(k), (), s.ev_gap) + closing ** 2 / (2.0 * s.ev_brake)
    start = jnp.where(jnp.arange(lanes.size) == ev_lane, ev_start,
                      _uniform(next(k), (lanes.size,), s.rear_start))
    in_lane = lane[:, None] == jnp.arange(lanes.size)               # (n, lanes)
    before = jnp.cumsum(jnp.where(in_lane, step[:, None], 0.0), axis=0) - jnp.where(in_lane, step[:, None], 0.0)
    ox = start[lane] + jnp.sum(jnp.where(in_lane, before, 0.0), axis=1)
    v_des = jnp.maximum(vx + _uniform(next(k), (n,), (-s.v_des_spread, s.v_des_spread)), 0.0)
    svs = jnp.stack([ox, lanes[lane], vx, jnp.zeros(n)], axis=1)
    ego = jnp.array([0.0, 0.0, 0.0, 0.0, 0.0]).at[1].set(lanes[ev_lane]).at[3].set(ev_speed)
    has = {mode: jax.random.bernoulli(next(k), getattr(s, mode), (n,))
           for mode in ("brake", "speed_change", "lane_change", "cut_in")}
    behaviour = Behaviour(
        brake_time=jnp.where(has["brake"], _uniform(next(k), (n,), s.event_window), jnp.inf),
        brake_duration=_uniform(next(k), (n,), s.brake_duration),
        brake_decel=_uniform(next(k), (n,), s.brake_decel),
        speed_change_time=jnp.where(has["speed_change"], _uniform(next(k), (n,), s.event_window), jnp.inf),
        v_des_new=_uniform(next(k), (n,), s.v_des_new),
        lane_changes=has["lane_change"], cut_in=has["cut_in"])
    return Scenario(ego, svs, v_des, s.duration, DT, behaviour)


_sample_batch = jax.jit(jax.vmap(_sample, in_axes=(0, None)), static_argnums=1)


@in_float64
def random_scenarios(key, n_scenarios: int, settings: TrafficSettings = TrafficSettings()) -> Scenario:
    """n_scenarios random scenarios as one batched Scenario (a leading axis on every array).

    key: a `jax.random` key (`jax.random.key(seed)`); the same key gives the same scenarios,
    and scenario i depends only on (key, i), not on n_scenarios.
    """
    if not isinstance(settings, TrafficSettings):
        raise ValueError(f"settings must be a sim.TrafficSettings, got {type(settings).__name__}")
    if int(n_scenarios) < 1 or settings.n_svs < 0:
        raise ValueError(f"need n_scenarios >= 1 and n_svs >= 0, got {n_scenarios}, {settings.n_svs}")
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(int(n_scenarios)))
    return _sample_batch(keys, settings)


def scenario_at(batch: Scenario, i: int) -> Scenario:
    """Scenario i of a batch, validated (a ValueError if it is not a valid scenario)."""
    one = jax.tree.map(lambda a: a[i], batch)
    return Scenario(one.ego, one.svs, one.sv_v_des, batch.duration, batch.dt, one.behaviour)
