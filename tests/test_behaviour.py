"""SV behaviour modes (sim/behaviour.py): IDM-only is the paper's traffic, lane changes are
smooth and MOBIL-safe, braking, speed changes and cut-ins do what they say."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
import sim
from sim import behaviour, traffic
from sim.behaviour import Behaviour, BehaviourParams, TrafficState
from jaxpto.geometry import sv_overlap_matrix
from sim.random_scenarios import SETTINGS, random_scenarios

DT = 0.1
P = BehaviourParams()
FAR_EGO = jnp.array([-1000.0, -6.0, 0.0, 0.0, 0.0])   # out of everybody's way


def modes(n, **fields):
    """Behaviour.idm_only(n) with some fields replaced (lists per SV)."""
    base = Behaviour.idm_only(n)
    return base._replace(**{k: jnp.asarray(v, bool if k in ("lane_changes", "cut_in") else float)
                            for k, v in fields.items()})


def rollout(svs, v_des, beh, ego=FAR_EGO, steps=60, ego_speed=None):
    """States (steps+1, n, 4) from svs; the EV (if it moves) drives straight at its speed."""
    def step(carry, k):
        ego, state = carry
        nxt = behaviour.step(state, v_des, beh, ego, k * DT, DT, P)
        return (ego.at[0].add(DT * ego[3]), nxt), nxt.svs

    start = (jnp.asarray(ego, float), TrafficState.initial(jnp.asarray(svs, float)))
    _, out = jax.lax.scan(step, start, jnp.arange(steps))
    return np.concatenate([np.asarray(svs, float)[None], np.asarray(out)])


# --------------------------------------------------------------------------- IDM only
@pytest.mark.parametrize("seed", range(4))
def test_modes_off_is_the_paper_traffic(seed):
    rng = np.random.default_rng(seed)
    n = 8
    svs = np.stack([rng.uniform(-50, 80, n), rng.choice([-10.0, -6.0, -2.0], n),
                    rng.uniform(0, 14, n), np.zeros(n)], axis=1)
    v_des = rng.uniform(0, 14, n)
    ego = jnp.array([0.0, -6.0, 0.05, 12.0, 0.0])
    ours = behaviour.step(TrafficState.initial(svs), jnp.asarray(v_des), Behaviour.idm_only(n), ego,
                          3.0, DT, P).svs
    np.testing.assert_array_equal(np.asarray(ours),
                                  np.asarray(traffic.traffic_step(jnp.asarray(svs), jnp.asarray(v_des), ego, DT)))


# --------------------------------------------------------------------------- lane changes
def test_lane_change_is_a_smooth_lateral_motion():
    # SV 0 at 12 m/s behind a slow SV in the centre lane, a car alongside on the right, the
    # left lane free: it changes left
    svs = [[0.0, -6.0, 12.0, 0.0], [15.0, -6.0, 4.0, 0.0], [1.0, -10.0, 12.0, 0.0]]
    out = rollout(svs, jnp.array([14.0, 4.0, 12.0]), modes(3, lane_changes=[True, False, False]), steps=50)
    y, vy = out[:, 0, 1], out[:, 0, 3]
    moving = np.flatnonzero(np.abs(np.diff(y)) > 1e-12)
    assert y[-1] == pytest.approx(-2.0, abs=1e-12) and vy[-1] == 0.0      # arrived, straight on
    assert len(moving) == round(P.change_duration / DT)                     # 3 s, not a teleport
    assert np.all(np.diff(y) >= -1e-12)                                    # monotone, to the left
    # peak lateral speed of the quintic: 15/8 * 4 m / 3 s; vy is the derivative of y
    assert np.max(vy) == pytest.approx(1.875 * 4.0 / 3.0, rel=1e-2)
    mid = moving[1:-1]
    central = (y[mid + 1] - y[mid - 1]) / (2 * DT)
    np.testing.assert_allclose(vy[mid], central, atol=0.05)
    np.testing.assert_array_equal(out[:, 1, 1], -6.0)                      # the slow SV stays


def test_no_lane_change_without_incentive_or_room():
    # free road: nothing to gain
    free = rollout([[0.0, -6.0, 10.0, 0.0]], jnp.array([10.0]), modes(1, lane_changes=[True]))
    np.testing.assert_array_equal(free[:, 0, 1], -6.0)
    # slow leader, but a car alongside in either adjacent lane: MOBIL's gap check says no
    svs = [[0.0, -6.0, 12.0, 0.0], [15.0, -6.0, 4.0, 0.0], [1.0, -2.0, 12.0, 0.0], [-1.0, -10.0, 12.0, 0.0]]
    boxed = rollout(svs, jnp.array([14.0, 4.0, 12.0, 12.0]), modes(4, lane_changes=[True, False, False, False]),
                    steps=10)
    np.testing.assert_array_equal(boxed[:, 0, 1], -6.0)
    # the same without the flag: never
    out = rollout(svs[:2], jnp.array([14.0, 4.0]), modes(2))
    np.testing.assert_array_equal(out[:, 0, 1], -6.0)


def test_random_lane_changing_traffic_never_overlaps():
    # braking, speed changes and many lane changes; the EV is far away (cut-ins, which make
    # the EV brake, are tested below)
    scenarios = random_scenarios(jax.random.key(7), 60, dataclasses.replace(SETTINGS["mixed"], lane_change=0.6))
    svs = jax.jit(jax.vmap(lambda s: jnp.asarray(rollout_traced(s))))(scenarios)
    overlaps = jax.vmap(jax.vmap(sv_overlap_matrix))(svs)
    assert not bool(jnp.any(overlaps))
    assert int(jnp.sum(jnp.abs(svs[:, -1, :, 1] - svs[:, 0, :, 1]) > 1.0)) > 20   # they do change


def rollout_traced(scn, steps=200):
    """Traceable rollout of a scenario's traffic with the EV far away."""
    def step(state, k):
        nxt = behaviour.step(state, scn.sv_v_des, scn.behaviour, FAR_EGO, k * DT, DT, P)
        return nxt, nxt.svs

    return jax.lax.scan(step, TrafficState.initial(scn.svs), jnp.arange(steps))[1]


# --------------------------------------------------------------------------- braking, speed
def test_sudden_braking_then_recovery():
    beh = modes(1, brake_time=[1.0], brake_duration=[1.5], brake_decel=[5.0])
    out = rollout([[0.0, -6.0, 10.0, 0.0]], jnp.array([10.0]), beh, steps=60)
    v = out[:, 0, 2]
    np.testing.assert_allclose(v[:11], 10.0)                       # cruising until t = 1 s
    np.testing.assert_allclose(np.diff(v[10:25]), -5.0 * DT)       # 1.5 s at -5 m/s^2
    assert v[25] == pytest.approx(2.5) and np.all(np.diff(v[26:]) > 0)   # IDM recovers


def test_speed_change():
    beh = modes(1, speed_change_time=[2.0], v_des_new=[5.0])
    out = rollout([[0.0, -6.0, 10.0, 0.0]], jnp.array([10.0]), beh, steps=200)
    v = out[:, 0, 2]
    np.testing.assert_allclose(v[:21], 10.0)
    assert v[22] < 10.0 and v[-1] == pytest.approx(5.0, abs=0.05)   # free-road IDM: v -> v_des


# --------------------------------------------------------------------------- cut-ins
@pytest.mark.parametrize("gap, cuts_in", [(5.0, True), (20.0, False), (-3.0, False)])
def test_cut_in_in_front_of_the_ev(gap, cuts_in):
    # EV at 10 m/s in the centre lane; an SV in the left lane, bumper gap `gap` ahead of it,
    # at the same speed (no MOBIL incentive at all)
    ego = jnp.array([0.0, -6.0, 0.0, 10.0, 0.0])
    sv = [[5.6 + gap, -2.0, 10.0, 0.0]]
    out = rollout(sv, jnp.array([10.0]), modes(1, cut_in=[True]), ego=ego, steps=60)
    assert (out[-1, 0, 1] == pytest.approx(-6.0)) == cuts_in
    if not cuts_in:
        np.testing.assert_array_equal(out[:, 0, 1], -2.0)


def test_cut_in_happens_once():
    # the SV cuts in, then the EV changes lane under it again: no second cut-in
    ego = jnp.array([0.0, -6.0, 0.0, 10.0, 0.0])
    state = TrafficState.initial(jnp.array([[10.0, -2.0, 10.0, 0.0]]))
    beh = modes(1, cut_in=[True])
    for k in range(40):
        state = behaviour.step(state, jnp.array([10.0]), beh, ego, k * DT, DT, P)
        ego = ego.at[0].add(DT * 10.0)
    assert float(state.svs[0, 1]) == pytest.approx(-6.0) and bool(state.cut_in_done[0])
    ego = ego.at[1].set(-10.0)                    # the EV moves to the right lane
    for k in range(40, 140):
        state = behaviour.step(state, jnp.array([10.0]), beh, ego, k * DT, DT, P)
        ego = ego.at[0].add(DT * 10.0)
    assert float(state.svs[0, 1]) == pytest.approx(-6.0)


@pytest.mark.parametrize("make, match", [
    (lambda: sim.IDMParams(b=0.0), r"IDMParams\.b must be a finite positive"),     # 0/0 in the IDM
    (lambda: sim.IDMParams(T=-1.0), r"IDMParams\.T must be a finite non-negative"),
    (lambda: sim.BehaviourParams(change_duration=0.0), r"BehaviourParams\.change_duration"),
    (lambda: sim.BehaviourParams(cut_in_gap=(5.0, 1.0)), "cut_in_gap must be"),
    (lambda: sim.BehaviourParams(lanes=-6.0), "lanes must be a sequence"),
    (lambda: sim.BehaviourParams(idm=3), "idm must be an IDMParams"),
    (lambda: sim.run_episode(sim.paper_scenario(), jaxpto.Planner(), traffic_params={}),
     "traffic_params must be a sim.BehaviourParams"),
])
def test_bad_traffic_parameters_raise_value_errors_naming_them(make, match):
    with pytest.raises(ValueError, match=match):
        make()
