"""Diverse single-candidate OCP test problems (SPEC §4) for cross-checking solvers.

Each problem is a dict:
    name:   str
    x0:     [5] EV state [px, py, theta, v, omega]      (m, m, rad, m/s, rad/s)
    svs:    [3, 4] SVs at time 0 [ox, oy, vx, vy]       (m, m, m/s, m/s)
    mask:   [3] bool, False = not perceived (row contents then irrelevant)
    y_goal: lane centre -10, -6 or -2 (m)
    v_ref:  speed reference (m/s)

No two vehicles overlap at t = 0 (EV 5.6 m x 2.0 m rotated by theta, SVs axis-aligned);
``problems()`` checks this.  Road: lane centres y = -10, -6, -2; py bounds [-10.5, -1.5].

`initial_guesses` is jaxpto's multi-start family, compiled once per config, for the tests that
start their own solves or IPOPT from it.
"""

from __future__ import annotations

import numpy as np

from jaxpto.compile import jit
from jaxpto.guesses import initial_guesses as _initial_guesses

# jaxpto's multi-start family (xs (G, N+1, 5), us (G, N, 2)) of one problem, compiled once per
# config: called outside jit, its three scans are traced and compiled again at every call
initial_guesses = jit(_initial_guesses, static_argnums=3)

LENGTH, WIDTH = 5.6, 2.0
OFF = [0.0, 0.0, 0.0, 0.0]  # filler row for masked-out SVs


def _corners(cx, cy, theta):
    """[4, 2] corners of a LENGTH x WIDTH rectangle centred at (cx, cy), heading theta."""
    c, s = np.cos(theta), np.sin(theta)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [LENGTH / 2, WIDTH / 2]
    return local @ np.array([[c, s], [-s, c]]) + [cx, cy]


def overlap(p, q) -> bool:
    """Separating-axis test for two rectangles given as (cx, cy, theta)."""
    a, b = _corners(*p), _corners(*q)
    for th in (p[2], q[2]):
        for ax in (np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])):
            pa, pb = a @ ax, b @ ax
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def _problem(name, x0, svs, mask, y_goal, v_ref=15.0):
    svs = np.array([OFF if r is None else r for r in svs], np.float64)
    return dict(name=name, x0=np.array(x0, np.float64), svs=svs,
                mask=np.array(mask, bool), y_goal=float(y_goal), v_ref=float(v_ref))


def problems() -> list[dict]:
    """The test set (14 problems, 3 SV slots each)."""
    T, F = True, False
    P = [
        # SV 12 m ahead in the EV's lane, 7 m/s slower: follow (brake) or pass.
        _problem("lead_close_keep", [0, -6, 0, 15, 0],
                 [[12, -6, 8, 0], [30, -10, 9, 0], [-15, -2, 12, 0]], [T, T, T], -6),
        _problem("lead_close_pass_left", [0, -6, 0, 15, 0],
                 [[12, -6, 8, 0], [30, -10, 9, 0], [-15, -2, 12, 0]], [T, T, T], -2),
        # lane change right into a lane with SVs beside, ahead and behind the EV.
        _problem("lc_into_occupied_lane", [0, -6, 0, 15, 0],
                 [[4, -10, 14, 0], [-12, -10, 15, 0], [25, -10, 13, 0]], [T, T, T], -10),
        # EV at the right road edge, slower SV ahead, traffic in the centre lane.
        _problem("edge_right_lead", [0, -10.4, 0, 12, 0],
                 [[15, -10, 10, 0], [-10, -6, 14, 0], [20, -6, 12, 0]], [T, T, T], -10),
        # EV at the left road edge changing to the centre lane between two SVs.
        _problem("edge_left_merge", [0, -1.6, 0, 18, 0],
                 [[10, -6, 12, 0], [-8, -6, 16, 0], [30, -2, 15, 0]], [T, T, T], -6),
        # EV at standstill behind a stopped SV (v = 0 at its bound).
        _problem("standstill_blocked", [0, -6, 0, 0, 0],
                 [[8, -6, 0, 0], [3, -10, 2, 0], None], [T, T, F], -6),
        # EV at standstill pulling out into the left lane with a car coming.
        _problem("standstill_pull_out", [0, -6, 0, 0, 0],
                 [[8, -6, 0, 0], [-15, -2, 12, 0], [20, -2, 10, 0]], [T, T, T], -2),
        # SV cutting in from the right lane towards the EV's lane.
        _problem("cut_in_right", [0, -6, 0, 15, 0],
                 [[9, -10, 12, 0.8], [30, -6, 14, 0], [-10, -2, 15, 0]], [T, T, T], -6),
        # SVs on both sides of the EV and one ahead; EV wants the left lane.
        _problem("both_sides", [0, -6, 0, 15, 0],
                 [[2, -10, 15, 0], [-3, -2, 15, 0], [20, -6, 13, 0]], [T, T, T], -2),
        # a single perceived SV ahead; lane change right.
        _problem("one_sv", [0, -6, 0, 15, 0],
                 [[15, -6, 10, 0], None, None], [T, F, F], -10),
        # no SV perceived; two-lane change from the left edge lane at high speed.
        _problem("zero_sv_double_lc", [0, -2, 0, 20, 0],
                 [None, None, None], [F, F, F], -10),
        # slow traffic in all three lanes just ahead of the EV.
        _problem("slow_traffic_all_lanes", [0, -6, 0, 15, 0],
                 [[12, -10, 6, 0], [15, -6, 5, 0], [10, -2, 7, 0]], [T, T, T], -6),
        # fast SV approaching from behind in the EV's lane: stay, or get out of its way.
        _problem("fast_behind_keep", [0, -6, 0, 10, 0],
                 [[-12, -6, 22, 0], [20, -10, 10, 0], [25, -2, 11, 0]], [T, T, T], -6),
        _problem("fast_behind_lc", [0, -6, 0, 10, 0],
                 [[-12, -6, 22, 0], [20, -10, 10, 0], [25, -2, 11, 0]], [T, T, T], -10),
        # EV yawing and heading towards the right edge, goal in the left lane, lower v_ref.
        _problem("yawing_reverse", [0, -8, -0.15, 16, -0.3],
                 [[14, -6, 12, 0], [-6, -10, 16, 0], None], [T, T, F], -2, v_ref=12.0),
    ]
    for p in P:
        _check(p)
    return P


def _check(p):
    """Raise ValueError if vehicles overlap at t = 0 or the EV starts outside its bounds."""
    x0, svs, mask = p["x0"], p["svs"], p["mask"]
    assert x0.shape == (5,) and svs.shape == (3, 4) and mask.shape == (3,)
    if not (-10.5 <= x0[1] <= -1.5 and 0 <= x0[3] <= 24 and abs(x0[2]) <= 0.227):
        raise ValueError(f"{p['name']}: EV state out of bounds")
    cars = [(x0[0], x0[1], x0[2])] + [(s[0], s[1], 0.0) for s, m in zip(svs, mask) if m]
    for i in range(len(cars)):
        for j in range(i + 1, len(cars)):
            if overlap(cars[i], cars[j]):
                raise ValueError(f"{p['name']}: vehicles {i} and {j} overlap at t = 0")
