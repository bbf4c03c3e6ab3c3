"""highway-env's frame and jaxpto's, and the planner's road for a highway-env road.

highway-env's straight lanes lie at y = 0, 4, 8, ... with y to the right of the driving
direction (lane 0 is the leftmost); jaxpto's y points to the left and its three lanes lie at
-10, -6, -2 (lane 0 the rightmost). So

    px = x,  py = -2 - y,  theta = -heading,  omega = -yaw rate,  (vx, vy) -> (vx, -vy),

which maps highway-env's lanes 0, 1, 2 onto jaxpto's centre lines -2, -6, -10: the same road.
Everything here is plain numpy (the adapter calls it at every control step).
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import StraightLane

from jaxpto.config import PlannerConfig
from jaxpto.road import LANE_WIDTH

Y_OFFSET = -2.0   # m: highway-env's y = 0 is jaxpto's py = -2


def ego_state(position, heading: float, speed: float, yaw_rate: float) -> np.ndarray:
    """jaxpto's EV state (5,) [px, py, theta, v, omega] of a highway-env vehicle at
    position (2,) (m), heading (rad), speed (m/s) and yaw rate (rad/s, highway-env's sign)."""
    x, y = position
    return np.array([x, Y_OFFSET - y, -heading, speed, -yaw_rate], float)


def ego_pose(state) -> tuple[np.ndarray, float, float, float]:
    """The inverse of `ego_state`: highway-env's position (2,), heading, speed and yaw rate."""
    px, py, theta, v, omega = np.asarray(state, float)
    return np.array([px, Y_OFFSET - py]), -theta, v, -omega


def sv_states(positions, velocities) -> np.ndarray:
    """jaxpto's SV states (n, 4) [ox, oy, vx, vy] of highway-env positions and velocities (n, 2)."""
    positions, velocities = np.asarray(positions, float).reshape(-1, 2), np.asarray(velocities, float).reshape(-1, 2)
    return np.stack([positions[:, 0], Y_OFFSET - positions[:, 1], velocities[:, 0], -velocities[:, 1]], axis=-1)


def road_lanes(road) -> tuple[float, ...]:
    """jaxpto's lane centre lines (ascending, m) of a highway-env road of straight parallel
    lanes along +x, LANE_WIDTH (4 m) wide; ValueError for any other road."""
    lanes = [lane for ends in road.network.graph.values() for group in ends.values() for lane in group]
    ok = lanes and all(isinstance(lane, StraightLane) and np.allclose(lane.direction, (1.0, 0.0))
                       and lane.width == LANE_WIDTH for lane in lanes)
    if not ok:
        raise ValueError("the jaxpto adapter drives on straight highway-env roads of 4 m lanes along +x "
                         "(highway-v0 and its relatives); this road has other lanes")
    centres = sorted({Y_OFFSET - float(lane.start[1]) for lane in lanes})
    if not np.allclose(np.diff(centres), LANE_WIDTH):
        raise ValueError(f"the lanes must be adjacent, 4 m apart; their centres (jaxpto's py) are {centres}")
    return tuple(centres)


def planner_config_for(road, cfg: PlannerConfig) -> PlannerConfig:
    """cfg on a highway-env road's lanes: its lane centres, and py bounds half a metre beyond
    the outer ones (as jaxpto's own road: lanes -10..-2, py in [-10.5, -1.5])."""
    lanes = road_lanes(road)
    margin = cfg.lanes[0] - cfg.py_min, cfg.py_max - cfg.lanes[-1]
    if lanes == tuple(cfg.lanes):
        return cfg
    return cfg.replace(lanes=lanes, py_min=lanes[0] - margin[0], py_max=lanes[-1] + margin[1])


def highway_lane_id(py: float, lanes: tuple[float, ...]) -> int:
    """highway-env's lane id (0 = its leftmost lane) of the lane, among jaxpto's lane centres
    `lanes` (ascending, as `road_lanes` gives them), whose centre is nearest jaxpto's py."""
    return len(lanes) - 1 - int(np.argmin(np.abs(np.asarray(lanes) - py)))
