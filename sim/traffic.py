"""True motion of the surrounding vehicles: the intelligent driver model (SPEC §7).

Each SV keeps its lane (vy unchanged, 0 in the paper's scenario) and accelerates along x by
the IDM (Treiber, Hennecke, Helbing 2000):

    a = a_max [1 - (v / v_des)^delta - (s* / s)^2],
    s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b))),

with s the bumper-to-bumper gap to its leader and dv = v - v_leader (closing speed); the
result is clipped to [-accel_clip, accel_clip]. Free road: s = inf, the interaction term
vanishes. The leader of an SV is the nearest vehicle ahead in the same lane: another SV
within `lane_half_width` laterally, or the EV within `ego_lateral` laterally (whose speed
along x is v cos(theta)). Everything is branch-free JAX; any n >= 0 SVs.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from jaxpto.geometry import LENGTH
from jaxpto.validation import check_nonnegative, check_positive


@dataclasses.dataclass(frozen=True)
class IDMParams:
    """IDM parameters (SPEC §7; the simulator the paper cites).

    s0               minimum gap, m.
    T                desired time headway, s.
    a_max            maximum acceleration, m/s^2.
    b                comfortable deceleration, m/s^2.
    delta            acceleration exponent.
    length           vehicle length (every vehicle, the EV included), m.
    accel_clip       the acceleration is clipped to [-accel_clip, accel_clip], m/s^2.
    lane_half_width  another SV is in the same lane when |dy| <= this, m.
    ego_lateral      the EV is in an SV's lane when |py_EV - oy| <= this, m.
    """

    s0: float = 1.0
    T: float = 1.0
    a_max: float = 4.0
    b: float = 3.0
    delta: float = 4.0
    length: float = LENGTH
    accel_clip: float = 4.0
    lane_half_width: float = 2.0
    ego_lateral: float = 3.0

    def __post_init__(self) -> None:
        for name in ("a_max", "b", "delta", "length", "accel_clip", "lane_half_width"):
            check_positive(f"IDMParams.{name}", getattr(self, name))
        for name in ("s0", "T", "ego_lateral"):
            check_nonnegative(f"IDMParams.{name}", getattr(self, name))


def idm_acceleration(v, v_des, gap, dv, params: IDMParams = IDMParams()):
    """IDM acceleration (m/s^2), clipped to [-accel_clip, accel_clip]; arrays broadcast.

    v: own speed (m/s) >= 0; v_des: desired speed (m/s) >= 0; gap: bumper-to-bumper gap to
    the leader (m), inf on a free road; dv = v - v_leader (m/s), positive when closing in.
    A desired speed of 0 makes a moving vehicle brake and a stopped one stay stopped.
    """
    v, v_des, gap, dv = (jnp.asarray(a, float) for a in (v, v_des, gap, dv))
    p = params
    moving = v > 0
    ratio = jnp.where(v_des > 0, v / jnp.where(v_des > 0, v_des, 1.0),
                      jnp.where(moving, jnp.inf, 1.0))          # v_des = 0: stop, stay stopped
    free = ratio ** p.delta
    s_star = p.s0 + jnp.maximum(0.0, v * p.T + v * dv / (2.0 * jnp.sqrt(p.a_max * p.b)))
    # a gap <= 0 (overlap) asks for the hardest braking; keep the quotient finite
    interaction = (s_star / jnp.maximum(gap, 1e-9)) ** 2
    a = p.a_max * (1.0 - free - interaction)
    return jnp.clip(a, -p.accel_clip, p.accel_clip)


def find_leaders(svs, ego, params: IDMParams = IDMParams(), lane_y=None):
    """Gap to and speed of each SV's leader.

    svs: (n, 4) [ox, oy, vx, vy]; ego: (5,) [px, py, theta, v, omega]; lane_y: optional
    (n,) a second lateral position per SV (m: the target lane of a lane change; default oy).
    An SV occupies, and looks for its leader in, the lanes of both oy and lane_y.
    Returns gap (n,) bumper-to-bumper gap in m (leader centre x - own centre x - length),
    inf without a leader; leader_speed (n,) the leader's speed along x in m/s (the SV's own
    vx without a leader, so that dv = 0).
    The candidates of SV i are the other SVs j with |oy_j - oy_i| <= lane_half_width (or
    the same with lane_y in place of either oy) and ox_j > ox_i, and the EV when
    |py - oy_i| <= ego_lateral (or |py - lane_y_i| <= ego_lateral) and px > ox_i.
    """
    n = svs.shape[0]
    ox, oy, vx = svs[:, 0], svs[:, 1], svs[:, 2]
    # candidate leaders: the n SVs, then the EV as column n
    cx = jnp.concatenate([ox, ego[:1]])                              # (n+1,)
    cy = jnp.concatenate([oy, ego[1:2]])
    cv = jnp.concatenate([vx, (ego[3] * jnp.cos(ego[2]))[None]])
    lateral = jnp.concatenate([jnp.full((n,), params.lane_half_width),
                               jnp.array([params.ego_lateral])])
    ahead = cx[None, :] - ox[:, None]                                # (n, n+1) centre offset
    same_lane = jnp.abs(cy[None, :] - oy[:, None]) <= lateral[None, :]
    if lane_y is not None:
        cy_target = jnp.concatenate([lane_y, ego[1:2]])
        for a, b in ((cy, lane_y), (cy_target, oy), (cy_target, lane_y)):
            same_lane |= jnp.abs(a[None, :] - b[:, None]) <= lateral[None, :]
    not_self = ~jnp.eye(n, n + 1, dtype=bool)
    candidate = same_lane & (ahead > 0) & not_self
    distance = jnp.where(candidate, ahead, jnp.inf)
    nearest = jnp.argmin(distance, axis=1)                           # (n,)
    has_leader = jnp.any(candidate, axis=1)
    gap = jnp.where(has_leader, jnp.min(distance, axis=1) - params.length, jnp.inf)
    leader_speed = jnp.where(has_leader, cv[nearest], vx)
    return gap, leader_speed


def traffic_step(svs, sv_v_des, ego, dt: float, params: IDMParams = IDMParams()):
    """One explicit Euler step of dt seconds for every SV.

    svs: (n, 4) [ox, oy, vx, vy]; sv_v_des: (n,) m/s; ego: (5,) EV state at the same time.
    Returns svs_next (n, 4): position += dt * velocity, vx += dt * a (kept >= 0),
    vy unchanged.
    """
    gap, leader_speed = find_leaders(svs, ego, params)
    vx = svs[:, 2]
    a = idm_acceleration(vx, sv_v_des, gap, vx - leader_speed, params)
    position = svs[:, :2] + dt * svs[:, 2:]
    vx_next = jnp.maximum(vx + dt * a, 0.0)
    return jnp.concatenate([position, vx_next[:, None], svs[:, 3:]], axis=1)
