"""The EV inside highway-env: a highway-env vehicle that jaxpto's kinematic model moves.

`JaxptoEgo` replaces the environment's controlled vehicle. At every simulation frame of dt
seconds it integrates jaxpto's own model (`jaxpto.model.rk4_step`: the model the planner
plans with) from its state [px, py, theta, v, omega] under the input u0 that the adapter set
for the control step, and writes position, heading and speed back into highway-env's
fields (`sim.highway.frames`). So the planner's one-step prediction is exactly what
happens (with one frame per control step; more frames split the step into RK4 sub-steps),
and no mapping onto highway-env's bicycle-model action, whose steering has no yaw-rate
state, distorts the plan. Everything else stays highway-env's: the other vehicles, the
collision check (with highway-env's 5 m x 2 m box, through the same `impact` and `crashed`
fields its own vehicles use), rendering.

It is a `ControlledVehicle`, so the MOBIL cars see what they see of their own kind:
`target_speed` (the policy's cruise speed, which the MOBIL rule of a car that would cut in
in front of the EV uses to predict the EV's braking; a plain `Vehicle` has none, which makes
MOBIL believe the EV would brake without bound and never cut in) and `target_lane_index`
(the lane the chosen plan drives to, which a MOBIL car checks before it changes into the
same lane).
"""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.controller import ControlledVehicle

from jaxpto.compile import jit
from jaxpto.model import rk4_step
from jaxpto.precision import float64

from . import frames

_rk4 = jit(rk4_step, static_argnums=2)


class JaxptoEgo(ControlledVehicle):
    """An EV of highway-env moved by jaxpto's model. state (5,) jaxpto's EV state; u (2,)
    the input [a, omega_dot] (m/s^2, rad/s^2) held until the adapter sets the next one."""

    def __init__(self, road, state, target_speed: float):
        position, heading, speed, _ = frames.ego_pose(state)
        super().__init__(road, position, heading, speed, target_speed=target_speed)
        self.state = np.asarray(state, float)
        self.u = np.zeros(2)

    @classmethod
    def replacing(cls, vehicle, state, target_speed: float) -> "JaxptoEgo":
        """A JaxptoEgo in `vehicle`'s place: in its road's vehicle list, at jaxpto state `state`."""
        ego = cls(vehicle.road, state, target_speed)
        vehicles = vehicle.road.vehicles
        vehicles[vehicles.index(vehicle)] = ego
        return ego

    def act(self, action=None) -> None:
        """highway-env's per-frame action call: the input is the adapter's (`u`), so nothing."""

    def step(self, dt: float) -> None:
        """One frame: RK4 of jaxpto's model under u for dt s; a crashed EV brakes to a stop as
        highway-env's crashed vehicles do (a = -v) and keeps its yaw rate."""
        u = np.array([-self.state[3], 0.0]) if self.crashed else self.u
        with float64():
            self.state = np.array(_rk4(self.state, u, dt))
        self.position, self.heading, self.speed, _ = frames.ego_pose(self.state)
        if self.impact is not None:          # highway-env's collision response, as Vehicle.step applies it
            self.position = self.position + self.impact
            self.state[1] = frames.Y_OFFSET - self.position[1]
            self.state[0] = self.position[0]
            self.crashed, self.impact = True, None
        self.on_state_update()
