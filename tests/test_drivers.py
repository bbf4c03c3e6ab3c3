"""The baseline drivers of the EV (sim/drivers.py): the IDM's free-road acceleration and its
equilibrium gap behind a slower leader (closed forms), MOBIL lane changes and their safety
rule, the lateral controller through the EV's kinematic model, bounds on random states."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxpto
import sim
from sim.drivers import IDMDriver, driver
from property_examples import examples

CFG = jaxpto.PlannerConfig()
MOBIL, KEEP = IDMDriver(CFG, lane_changes=True), IDMDriver(CFG, lane_changes=False)
step = jax.jit(lambda policy, state, ego, svs: policy.step(state, ego, svs), static_argnums=0)


@pytest.mark.parametrize("v, expected", [(10.0, 3.0), (14.0, 4.0 * (1 - (14 / 15) ** 4)), (15.0, 0.0)])
def test_free_road_acceleration_is_the_idm_within_the_ev_bounds(v, expected):
    """No leader: a = a_max (1 - (v / v_goal)^4) with the IDM's a_max = 4, clipped to the EV's
    a_max = 3 (at v = 10: 3.21 -> 3)."""
    ego = jnp.array([0.0, -6.0, 0.0, v, 0.0])
    u0, _, info = step(KEEP, KEEP.init(ego), ego, jnp.zeros((0, 4)))
    assert float(u0[0]) == pytest.approx(expected, abs=1e-12)
    assert float(u0[1]) == 0.0 and np.isinf(float(info.gap))


@pytest.fixture(scope="module")
def following():
    """Lane keeping 40 s behind an SV that drives at 8 m/s (its desired speed) in the EV's
    lane, with a car in each other lane far away."""
    scenario = sim.Scenario(ego=[0.0, -6.0, 0.0, 12.0, 0.0],
                            svs=[[60.0, -6.0, 8.0, 0.0], [-200.0, -2.0, 8.0, 0.0], [-200.0, -10.0, 8.0, 0.0]],
                            sv_v_des=[8.0, 8.0, 8.0], duration=40.0)
    return sim.run_episode(scenario, KEEP, time_steps=False)


def test_lane_keeping_settles_at_the_idm_equilibrium_gap(following):
    """Behind a leader at constant speed v the IDM settles where a = 0: the bumper gap
    s_e = (s0 + v T) / sqrt(1 - (v / v_goal)^4) = 9 / sqrt(1 - (8/15)^4) = 9.388 m."""
    log = following
    gap = log.svs[-1, 0, 0] - log.ego[-1, 0] - 5.6
    s_e = (1.0 + 8.0 * 1.0) / np.sqrt(1.0 - (8.0 / 15.0) ** 4)
    assert log.ego[-1, 3] == pytest.approx(8.0, abs=1e-3)
    assert gap == pytest.approx(s_e, abs=1e-2)
    assert float(log.info.gap[-1]) == pytest.approx(gap, abs=0.1)
    assert np.all(log.ego[:, 1] == -6.0) and not np.any(log.info.lane_change)
    assert sim.episode_metrics(log)["collisions"] == 0


@pytest.fixture(scope="module")
def overtaking():
    """The EV at 15 m/s closes on an SV at 8 m/s; the left lane is free."""
    scenario = sim.Scenario(ego=[0.0, -6.0, 0.0, 15.0, 0.0], svs=[[40.0, -6.0, 8.0, 0.0], [30.0, -10.0, 8.0, 0.0]],
                            sv_v_des=[8.0, 8.0], duration=10.0)
    return sim.run_episode(scenario, MOBIL, time_steps=False)


def test_mobil_changes_to_the_free_lane_and_the_controller_settles_there(overtaking):
    """MOBIL: the new leader (none) beats the slow one; the right lane holds an equally slow
    car, the left one is chosen. The cascade steers the kinematic model into the new lane in
    a few seconds within the heading bound and without overshoot."""
    log = overtaking
    starts = np.flatnonzero(log.info.lane_change)
    assert len(starts) == 1 and float(log.info.y_goal[starts[0]]) == -2.0
    py, theta = log.ego[:, 1], log.ego[:, 2]
    t_settle = np.argmax(np.abs(py + 2.0) < 0.05) * 0.1
    assert 0.0 < t_settle - starts[0] * 0.1 < 6.0
    assert np.all(py <= -2.0 + 0.05) and np.all(np.abs(theta) <= CFG.theta_max + 1e-9)
    assert np.abs(py[-1] + 2.0) < 1e-3 and np.abs(theta[-1]) < 1e-3
    # it brakes while it is still in the slow car's lane (the IDM follows the nearer leader of
    # both lanes during a change), then passes at its cruise speed
    assert sim.episode_metrics(log)["collisions"] == 0 and log.ego[-1, 3] == pytest.approx(15.0, abs=0.05)
    assert log.ego[-1, 0] > log.svs[-1, 0, 0] + 5.6


def test_mobil_does_not_cut_off_a_fast_follower():
    """The same, but a car at 20 m/s comes up the left lane 12 m behind: after the change it
    would have to brake harder than b_safe = 2 m/s^2, so the EV stays (the IDM brakes)."""
    ego = jnp.array([0.0, -6.0, 0.0, 15.0, 0.0])
    svs = jnp.array([[40.0, -6.0, 8.0, 0.0], [-12.0, -2.0, 20.0, 0.0], [30.0, -10.0, 8.0, 0.0]])
    _, state, info = step(MOBIL, MOBIL.init(ego), ego, svs)
    assert not bool(info.lane_change) and float(state.y_target) == -6.0
    free = svs.at[1, 0].set(-200.0)                              # the follower far behind: it goes
    _, state, info = step(MOBIL, MOBIL.init(ego), ego, free)
    assert bool(info.lane_change) and float(state.y_target) == -2.0


def test_no_second_change_before_the_cooldown(overtaking):
    assert np.sum(overtaking.info.lane_change) == 1
    assert float(overtaking.info.y_goal[-1]) == -2.0


@settings(max_examples=examples(40), deadline=None)
@given(st.floats(-10.5, -1.5), st.floats(-0.227, 0.227), st.floats(0.0, 24.0), st.floats(-1.0, 1.0),
       st.floats(-30.0, 30.0), st.floats(0.0, 15.0))
def test_inputs_stay_within_the_ev_bounds(py, theta, v, omega, dx, v_sv):
    ego = jnp.array([0.0, py, theta, v, omega])
    svs = jnp.array([[dx, -6.0, v_sv, 0.0], [dx + 15.0, -2.0, v_sv, 0.5]])
    for policy in (MOBIL, KEEP):
        u0, state, _ = step(policy, policy.init(ego), ego, svs)
        assert CFG.a_min - 1e-12 <= float(u0[0]) <= CFG.a_max + 1e-12
        assert abs(float(u0[1])) <= CFG.omega_dot_max + 1e-12
        assert float(state.y_target) in CFG.lanes


def test_names_and_bad_input():
    assert driver("idm-mobil", CFG) == MOBIL and driver("idm-lane", CFG).name == "idm-lane"
    assert isinstance(MOBIL, jaxpto.Policy)
    with pytest.raises(ValueError, match="unknown driver"):
        driver("idm-fast", CFG)
    with pytest.raises(ValueError, match="PlannerConfig"):
        driver("idm-mobil", {})
