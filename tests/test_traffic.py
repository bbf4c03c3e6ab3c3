"""IDM traffic (sim/traffic.py) against known facts of the model: free-road acceleration,
the equilibrium gap, leader detection across lanes, and a platoon that never collides."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
from jaxpto.geometry import sv_overlaps
from sim import traffic
from sim.traffic import IDMParams
from property_examples import examples

P = IDMParams()
# jitted once per shape: cheaper than running the functions op by op
idm_acceleration = jax.jit(traffic.idm_acceleration, static_argnums=4)
find_leaders = jax.jit(traffic.find_leaders, static_argnums=2)
traffic_step = jax.jit(traffic.traffic_step, static_argnums=(3, 4))
FAR_EGO = jnp.array([-500.0, -2.0, 0.0, 10.0, 0.0])   # far behind, in another lane


def test_parameters_of_the_spec():
    assert (P.s0, P.T, P.a_max, P.b, P.delta, P.length) == (1.0, 1.0, 4.0, 3.0, 4.0, 5.6)
    assert (P.accel_clip, P.lane_half_width, P.ego_lateral) == (4.0, 2.0, 3.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.s0 = 2.0


# --------------------------------------------------------------------------- IDM law
@pytest.mark.parametrize("v, v0, expected", [
    (0.0, 10.0, 4.0),                 # standing start: a_max
    (10.0, 10.0, 0.0),                # at the desired speed
    (5.0, 10.0, 4.0 * (1 - 1 / 16)),  # half the desired speed: a_max (1 - 0.5^4) = 3.75
    (12.0, 8.0, -4.0),                # too fast: 4 (1 - 1.5^4) = -16.25, clipped to -4
    (8.8, 8.0, 4.0 * (1 - 1.1 ** 4)), # 10% too fast: -1.8564, within the clip
])
def test_free_road(v, v0, expected):
    a = idm_acceleration(v, v0, jnp.inf, 0.0, P)
    assert float(a) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("v, v0", [(8.0, 10.0), (5.0, 15.0), (14.0, 15.0), (0.5, 9.0)])
def test_equilibrium_gap_keeps_speed(v, v0):
    # steady following at the leader's speed: the IDM equilibrium gap
    # s_e = (s0 + v T) / sqrt(1 - (v / v0)^delta) gives zero acceleration
    s_e = (1.0 + v * 1.0) / math.sqrt(1.0 - (v / v0) ** 4)
    assert abs(float(idm_acceleration(v, v0, s_e, 0.0, P))) < 1e-9
    # closer than s_e: brake; further: accelerate
    assert float(idm_acceleration(v, v0, 0.9 * s_e, 0.0, P)) < 0.0
    assert float(idm_acceleration(v, v0, 1.1 * s_e, 0.0, P)) > 0.0


def test_standing_queue():
    # a stopped vehicle at exactly the minimum gap s0 behind a stopped leader stays
    assert float(idm_acceleration(0.0, 10.0, 1.0, 0.0, P)) == pytest.approx(0.0, abs=1e-12)
    # closing in fast on a near leader: the hardest braking allowed
    assert float(idm_acceleration(15.0, 15.0, 3.0, 10.0, P)) == -4.0
    # overlapping (gap <= 0): hardest braking, never NaN
    assert float(idm_acceleration(5.0, 10.0, 0.0, 0.0, P)) == -4.0
    assert float(idm_acceleration(5.0, 10.0, -2.0, 0.0, P)) == -4.0


def test_zero_desired_speed():
    assert float(idm_acceleration(0.0, 0.0, jnp.inf, 0.0, P)) == 0.0     # stays stopped
    assert float(idm_acceleration(3.0, 0.0, jnp.inf, 0.0, P)) == -4.0    # brakes
    assert np.all(np.isfinite(np.asarray(
        jax.grad(lambda v: traffic.idm_acceleration(v, 0.0, jnp.inf, 0.0, P))(3.0))))


def test_faster_leader_does_not_pull():
    # a leader pulling away does not make the follower accelerate beyond the free road
    free = float(idm_acceleration(10.0, 15.0, jnp.inf, 0.0, P))
    assert float(idm_acceleration(10.0, 15.0, 30.0, -5.0, P)) <= free


# --------------------------------------------------------------------------- leaders
def svs_of(*rows):
    return jnp.array(rows, dtype=float).reshape(-1, 4)


def test_nearest_ahead_in_the_same_lane():
    svs = svs_of([0.0, -6.0, 10.0, 0.0],      # 0: follower
                 [30.0, -6.0, 8.0, 0.0],      # 1: far leader
                 [15.0, -6.0, 9.0, 0.0],      # 2: nearest ahead -> leader of 0
                 [8.0, -2.0, 7.0, 0.0],       # 3: next lane, nearer: not a leader of 0
                 [-20.0, -6.0, 12.0, 0.0])    # 4: behind everyone in the lane
    gap, speed = find_leaders(svs, FAR_EGO, P)
    np.testing.assert_allclose(np.asarray(gap), [15.0 - 5.6, math.inf, 30.0 - 15.0 - 5.6,
                                                 math.inf, 20.0 - 5.6])
    np.testing.assert_allclose(np.asarray(speed)[[0, 2, 4]], [9.0, 8.0, 10.0])
    # without a leader the reported speed is the SV's own (dv = 0)
    np.testing.assert_allclose(np.asarray(speed)[[1, 3]], [8.0, 7.0])


def test_lane_boundaries():
    # another SV counts within 2 m laterally (same lane), not at 2.5 m
    gap, _ = find_leaders(svs_of([0.0, -6.0, 10.0, 0.0], [20.0, -4.0, 5.0, 0.0]), FAR_EGO, P)
    assert float(gap[0]) == pytest.approx(20.0 - 5.6)
    gap, _ = find_leaders(svs_of([0.0, -6.0, 10.0, 0.0], [20.0, -3.5, 5.0, 0.0]), FAR_EGO, P)
    assert float(gap[0]) == math.inf


@pytest.mark.parametrize("ego_px, ego_py, is_leader", [
    (20.0, -6.0, True),      # same lane, ahead
    (20.0, -3.2, True),      # 2.8 m off: between lanes, still within 3 m
    (20.0, -3.0, True),      # exactly 3 m: the boundary counts
    (20.0, -2.5, False),     # 3.5 m off: the next lane
    (-20.0, -6.0, False),    # behind the SV
])
def test_ego_as_leader(ego_px, ego_py, is_leader):
    theta = 0.1
    ego = jnp.array([ego_px, ego_py, theta, 12.0, 0.0])
    gap, speed = find_leaders(svs_of([0.0, -6.0, 10.0, 0.0]), ego, P)
    if is_leader:
        assert float(gap[0]) == pytest.approx(ego_px - 5.6)
        assert float(speed[0]) == pytest.approx(12.0 * math.cos(theta))   # speed along x
    else:
        assert float(gap[0]) == math.inf and float(speed[0]) == 10.0


def test_ego_nearer_than_sv_leader():
    svs = svs_of([0.0, -6.0, 10.0, 0.0], [40.0, -6.0, 8.0, 0.0])
    ego = jnp.array([20.0, -6.0, 0.0, 14.0, 0.0])
    gap, speed = find_leaders(svs, ego, P)
    assert float(gap[0]) == pytest.approx(20.0 - 5.6) and float(speed[0]) == 14.0
    assert float(gap[1]) == math.inf                  # the EV is behind SV 1


def test_no_svs():
    gap, speed = find_leaders(jnp.zeros((0, 4)), FAR_EGO, P)
    assert gap.shape == speed.shape == (0,)
    assert traffic_step(jnp.zeros((0, 4)), jnp.zeros((0,)), FAR_EGO, 0.1, P).shape == (0, 4)


# --------------------------------------------------------------------------- stepping
def test_euler_step_of_a_free_vehicle():
    svs = svs_of([10.0, -10.0, 5.0, 0.0])
    out = np.asarray(traffic_step(svs, jnp.array([10.0]), FAR_EGO, 0.1, P))
    # position moves with the old speed; speed gains 0.1 * 3.75 (half the desired speed)
    np.testing.assert_allclose(out, [[10.5, -10.0, 5.375, 0.0]])


def test_speed_never_negative_and_vy_kept():
    svs = svs_of([0.0, -6.0, 0.2, 0.0], [6.0, -6.0, 0.0, 0.0], [50.0, -2.0, 3.0, 0.5])
    out = np.asarray(traffic_step(svs, jnp.array([10.0, 0.0, 0.0]), FAR_EGO, 0.1, P))
    assert out[0, 2] == 0.0            # brakes hard (gap 0.4 m) but does not reverse
    assert out[1, 2] == 0.0            # stays stopped
    assert out[2, 3] == 0.5 and out[2, 1] == pytest.approx(-1.95)   # vy unchanged, y moves


def test_paper_scenario_one_step():
    scn = sim.paper_scenario()
    out = traffic_step(scn.svs, scn.sv_v_des, scn.ego, scn.dt, P)
    assert out.shape == (9, 4)
    np.testing.assert_allclose(np.asarray(out[:, 0]), np.asarray(scn.svs[:, 0] + 0.1 * scn.svs[:, 2]))
    np.testing.assert_array_equal(np.asarray(out[:, 1]), np.asarray(scn.svs[:, 1]))


def test_follows_stopped_leader_to_a_standstill():
    # a vehicle approaching a stopped car stops behind it, at a gap close to s0
    svs = svs_of([0.0, -6.0, 10.0, 0.0], [60.0, -6.0, 0.0, 0.0])
    v_des = jnp.array([10.0, 0.0])
    run = jax.jit(lambda s: jax.lax.scan(
        lambda c, _: (traffic.traffic_step(c, v_des, FAR_EGO, 0.1, P), None), s, None, length=400)[0])
    out = np.asarray(run(svs))
    gap = out[1, 0] - out[0, 0] - 5.6
    assert out[0, 2] < 0.05 and 0.5 < gap < 2.0
    assert out[1, 0] == 60.0


# --------------------------------------------------------------------------- platoon
N_PLATOON = 4


@jax.jit
def simulate_platoon(svs, v_des):
    """200 steps of one lane; returns every state (201, n, 4)."""
    def step(state, _):
        nxt = traffic.traffic_step(state, v_des, FAR_EGO, 0.1, P)
        return nxt, nxt
    _, states = jax.lax.scan(step, svs, None, length=200)
    return jnp.concatenate([svs[None], states])


@settings(max_examples=examples(60), deadline=None)
@given(speeds=st.lists(st.floats(0.0, 15.0), min_size=N_PLATOON, max_size=N_PLATOON),
       desired=st.lists(st.floats(2.0, 20.0), min_size=N_PLATOON, max_size=N_PLATOON),
       extra=st.lists(st.floats(0.0, 40.0), min_size=N_PLATOON - 1, max_size=N_PLATOON - 1))
def test_platoon_never_collides(speeds, desired, extra):
    # Every vehicle may start above its desired speed (and brake at the 4 m/s^2 limit). Each
    # follower starts with room to stop even if its leader brakes at that limit: gap >= s0 +
    # one step at its speed + the difference of the stopping distances at 3 m/s^2 (< 4).
    # A collision from there would be the model's fault, not the initial condition's.
    x = [0.0]
    for i in range(1, N_PLATOON):
        stopping = max(speeds[i] ** 2 - speeds[i - 1] ** 2, 0.0) / (2 * 3.0)
        gap = 1.0 + speeds[i] * 0.1 + stopping + extra[i - 1]
        x.append(x[-1] - 5.6 - gap)
    svs = jnp.array([[xi, -10.0, vi, 0.0] for xi, vi in zip(x, speeds)])
    states = np.asarray(simulate_platoon(svs, jnp.array(desired)))
    bumper_gap = states[:, :-1, 0] - states[:, 1:, 0] - 5.6       # leader x - follower x - L
    assert np.all(bumper_gap > 0.0), f"min gap {bumper_gap.min()}"
    assert np.all(np.diff(states[:, :, 0], axis=1) < 0)            # order kept
    assert np.all(states[:, :, 2] >= 0.0)
    assert not np.any(np.asarray(any_overlap(jnp.asarray(states))))


any_overlap = jax.jit(jax.vmap(sv_overlaps))
