"""Episode metrics (sim/metrics.py) on hand-made trajectories with known answers."""

import math
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpto
import sim
from sim.closed_loop import EpisodeLog
from sim.metrics import collision_steps, episode_metrics, switch_backs, trajectory_metrics

DT = 0.1


class Case(NamedTuple):
    """A hand-made episode: the arrays the metrics take and the policy's config."""

    ego: np.ndarray            # (K+1, 5)
    inputs: np.ndarray         # (K, 2)
    svs: np.ndarray            # (K+1, n, 4)
    admissible: Optional[np.ndarray]   # (K, B), None: a policy without candidates
    y_goal: np.ndarray         # (K,)
    cfg: jaxpto.PlannerConfig = jaxpto.PlannerConfig.reproduction()


def make_log(K=10, speed=15.0, svs=None, **fields):
    """EV driving straight at `speed` along y = -6 from x = 0; no SVs unless given
    (svs: (K+1, n, 4) or (n, 4) held still)."""
    t = np.arange(K + 1) * DT
    ego = np.stack([speed * t, np.full(K + 1, -6.0), np.zeros(K + 1), np.full(K + 1, speed),
                    np.zeros(K + 1)], axis=1)
    if svs is None:
        svs = np.zeros((K + 1, 0, 4))
    svs = np.asarray(svs, float)
    if svs.ndim == 2:
        svs = np.broadcast_to(svs, (K + 1,) + svs.shape)
    base = dict(ego=ego, inputs=np.zeros((K, 2)), svs=svs, admissible=np.ones((K, 3), bool),
                y_goal=np.full(K, -6.0))
    base.update(fields)
    return Case(**base)


_metrics = jax.jit(trajectory_metrics, static_argnames=("cfg",))


def metrics(case: Case) -> dict:
    """trajectory_metrics of the case as Python floats."""
    admissible = None if case.admissible is None else jnp.asarray(case.admissible)
    out = _metrics(jnp.asarray(case.ego), jnp.asarray(case.inputs), jnp.asarray(case.svs), case.cfg,
                   jnp.asarray(case.y_goal), admissible)
    return {k: float(v) for k, v in out.items()}


def as_episode_log(case: Case, solve_times=None) -> EpisodeLog:
    """The case as the EpisodeLog of a baseline driver (no candidates)."""
    K = case.inputs.shape[0]
    info = sim.DriverInfo(y_goal=case.y_goal, v_ref=np.full(K, case.cfg.v_goal), gap=np.full(K, np.inf),
                          lane_change=np.zeros(K, bool))
    return EpisodeLog(ego=case.ego, svs=case.svs, inputs=case.inputs, info=info,
                      policy=sim.driver("idm-lane", case.cfg), solve_times=solve_times,
                      episode_wall_s=0.0, compile_s=0.0)


KEYS = {"e_mean", "e_max", "S_min", "d_min", "collisions", "P_safe", "A_mean", "T_solve_ms",
        "L_long", "P_LC", "contacts", "ev_at_fault", "no_safe"}
COUNTS = {"collisions", "contacts", "ev_at_fault"}


# --------------------------------------------------------------------------- speed, inputs
def test_constant_speed_log():
    m = metrics(make_log(K=30, speed=12.0))
    assert set(m) == KEYS - {"T_solve_ms"}
    assert m["e_mean"] == pytest.approx(3.0) and m["e_max"] == pytest.approx(3.0)
    assert m["A_mean"] == 0.0
    assert m["L_long"] == pytest.approx(12.0 * 3.0)          # 30 steps of 0.1 s at 12 m/s
    assert m["P_safe"] == 100.0 and m["P_LC"] == 100.0 and m["collisions"] == 0
    assert m["S_min"] == math.inf and m["d_min"] == math.inf   # no SVs
    assert m["contacts"] == m["ev_at_fault"] == 0 and m["no_safe"] == 0.0


def test_episode_metrics_of_a_log_without_candidates():
    """episode_metrics of an EpisodeLog: the same metrics as plain Python numbers, the mean
    step time, and P_safe / no_safe NaN for a policy without candidates."""
    case = make_log(K=4, speed=12.0, admissible=None)
    m = episode_metrics(as_episode_log(case, solve_times=np.array([0.01, 0.03, 0.02, 0.02])))
    assert set(m) == KEYS
    assert all(type(v) is (int if k in COUNTS else float) for k, v in m.items())
    assert m["T_solve_ms"] == pytest.approx(20.0)
    assert math.isnan(m["P_safe"]) and math.isnan(m["no_safe"]) and m["P_LC"] == 100.0
    assert m["e_mean"] == pytest.approx(metrics(case)["e_mean"])
    assert math.isnan(episode_metrics(as_episode_log(case))["T_solve_ms"])      # not measured


def test_speed_error_and_inputs():
    K = 10
    log = make_log(K=K)
    ego = log.ego.copy()
    ego[:, 3] = 15.0 + 0.1 * np.arange(K + 1)       # errors 0, 0.1, ..., 1.0 over x_0..x_K
    inputs = np.zeros((K, 2))
    inputs[:, 0] = [1.0, -2.0] * 5                  # |a| = 1, 2, ...: mean 1.5
    inputs[:, 1] = 7.0                              # omega_dot does not enter A_mean
    m = metrics(log._replace(ego=ego, inputs=inputs))
    assert m["e_mean"] == pytest.approx(0.5) and m["e_max"] == pytest.approx(1.0)
    assert m["A_mean"] == pytest.approx(1.5)


def test_p_safe():
    K = 4
    admissible = np.ones((K, 3), bool)
    admissible[2, 1] = False                        # one step with a rejected candidate
    assert metrics(make_log(K=K, admissible=admissible))["P_safe"] == pytest.approx(75.0)


# --------------------------------------------------------------------------- safety
def test_collision_counts_steps_after_the_first_state():
    # EV parked at (0, -6); one SV 20 m ahead, except 4.0 m ahead at t = 0 (not counted:
    # x_0 is not a step's outcome) and 5.0 m ahead at k = 3 (5.0 < 5.6: overlap)
    K = 5
    log = make_log(K=K, speed=0.0)
    svs = np.tile([20.0, -6.0, 0.0, 0.0], (K + 1, 1, 1))
    svs[0, 0, 0] = 4.0
    svs[3, 0, 0] = 5.0
    log = log._replace(svs=svs)
    np.testing.assert_array_equal(collision_steps(log), [False, False, True, False, False])
    m = metrics(log)
    assert m["collisions"] == 1
    assert m["d_min"] == pytest.approx(5.0)         # 4.0 at x_0 does not count
    assert m["S_min"] == pytest.approx((5.0 / 3.0) ** 2 - 1.0)


def test_contacts_and_fault():
    # EV parked at (0, -6). SV 0 comes from behind and touches it at k = 2..3 (its fault);
    # SV 1, 20 m ahead, backs into it at k = 2 (its fault: it moved), and the EV jumps
    # forward into SV 1 at k = 5 (the EV's)
    K = 6
    log = make_log(K=K, speed=0.0)
    svs = np.tile([[-20.0, -6.0, 0.0, 0.0], [20.0, -6.0, 0.0, 0.0]], (K + 1, 1, 1))
    svs[2:4, 0, 0] = -5.0
    svs[2, 1, 0] = 5.5
    ego = log.ego.copy()
    ego[5, 0] = 14.5
    m = metrics(log._replace(ego=ego, svs=svs))
    assert m["collisions"] == 3                     # steps 2, 3, 5
    assert m["contacts"] == 3 and m["ev_at_fault"] == 1


def test_no_safe_candidate_rate():
    admissible = np.ones((4, 3), bool)
    admissible[1] = False                           # no candidate admissible at step 1
    admissible[2, 0] = False
    m = metrics(make_log(K=4, admissible=admissible))
    assert m["no_safe"] == pytest.approx(25.0) and m["P_safe"] == pytest.approx(50.0)


def test_collision_of_a_rotated_ev():
    # heading 0.2 rad: the EV's front corner reaches 2.943 m ahead, into an SV 5.7 m ahead
    K = 2
    log = make_log(K=K, speed=0.0)
    ego = log.ego.copy()
    ego[:, 2] = 0.2
    log = log._replace(ego=ego, svs=np.tile([5.7, -6.0, 0.0, 0.0], (K + 1, 1, 1)))
    assert metrics(log)["collisions"] == 2
    assert metrics(log._replace(ego=log.ego * [1, 1, 0, 1, 1]))["collisions"] == 0


@pytest.mark.parametrize("offset, ell, h", [
    ((6.0, 0.0), (3.0, 2.0), 3.0),              # (6/3)^2 - 1
    ((3.0, 2.0), (3.0, 2.0), 1.0),              # 1 + 1 - 1
    ((0.0, 4.0), (3.0, 2.0), 3.0),              # the next lane: (4/2)^2 - 1
    ((-4.5, 1.0), (3.0, 2.0), 1.5),             # behind: 2.25 + 0.25 - 1
    ((6.0, 0.0), (4.0, 2.0), 1.25),             # the log's ellipse is used: (6/4)^2 - 1
])
def test_s_min_of_one_sv(offset, ell, h):
    # EV at 10 m/s from (0, -6); the SV moves with it at a fixed offset
    K = 5
    log = make_log(K=K, speed=10.0, cfg=jaxpto.PlannerConfig.reproduction(ell_a=ell[0], ell_b=ell[1]))
    svs = np.zeros((K + 1, 1, 4))
    svs[:, 0, 0] = log.ego[:, 0] + offset[0]
    svs[:, 0, 1] = -6.0 + offset[1]
    svs[:, 0, 2] = 10.0
    m = metrics(log._replace(svs=svs))
    assert m["S_min"] == pytest.approx(h)
    assert m["d_min"] == pytest.approx(math.hypot(*offset))


def test_s_min_uses_only_the_perceived_svs():
    # three SVs 3.0-3.2 m to the side (nearest: perceived) with h = 1.25, 1.25, 1.361, and
    # one 4.0 m ahead (4th nearest: not perceived) with h = (4/3)^2 - 1 = 0.778
    offsets = [(0.0, 3.0), (0.0, -3.0), (1.0, -3.0), (4.0, 0.0)]
    svs = np.array([[x, -6.0 + y, 0.0, 0.0] for x, y in offsets])
    log = make_log(K=3, speed=0.0, svs=svs)
    assert metrics(log)["S_min"] == pytest.approx(1.25)
    assert metrics(log._replace(cfg=jaxpto.PlannerConfig.reproduction(n_perceived=4)))["S_min"] == pytest.approx(7.0 / 9.0)
    assert metrics(log)["d_min"] == pytest.approx(3.0)


def test_s_min_over_time():
    # the SV closes in from 10 m to 4 m ahead over x_1..x_4, then falls back
    dx = [3.0, 10.0, 8.0, 6.0, 4.0, 7.0]           # x_0's 3.0 does not count
    svs = np.array([[[d, -6.0, 0.0, 0.0]] for d in dx])
    m = metrics(make_log(K=5, speed=0.0, svs=svs))
    assert m["S_min"] == pytest.approx((4.0 / 3.0) ** 2 - 1.0)
    assert m["d_min"] == pytest.approx(4.0)


# --------------------------------------------------------------------------- lane changes
def lanes(*blocks):
    """Lateral goals from (lane, number of steps) blocks."""
    return np.concatenate([np.full(n, y) for y, n in blocks])


@pytest.mark.parametrize("y_goal, n_back", [
    (lanes((-6, 50)), 0),                                  # no switch at all
    (lanes((-6, 10), (-2, 40)), 0),                        # one lane change
    (lanes((-6, 10), (-2, 5), (-6, 35)), 1),               # back after 0.5 s
    (lanes((-6, 10), (-2, 19), (-6, 21)), 1),              # back after 1.9 s
    (lanes((-6, 10), (-2, 20), (-6, 20)), 0),              # back after 2.0 s: not "< 2 s"
    (lanes((-6, 10), (-2, 5), (-10, 35)), 0),              # on to a third lane
    (lanes((-6, 10), (-2, 5), (-10, 3), (-6, 32)), 1),     # -6 was left 0.8 s ago
    (lanes(*[(-6, 3), (-2, 3)] * 5)[:50], 8),              # 9 switches 0.3 s apart: 8 back
])
def test_switch_backs(y_goal, n_back):
    assert int(np.sum(switch_backs(y_goal, DT))) == n_back
    K = len(y_goal)
    m = metrics(make_log(K=K, y_goal=y_goal))
    assert m["P_LC"] == pytest.approx(100.0 * (K - n_back) / K)


def brute_force_switch_backs(y, dt, window=2.0):
    """The definition, decision by decision (the independent reference)."""
    back = []
    for k in range(len(y)):
        is_switch = k > 0 and y[k] != y[k - 1]
        back.append(is_switch and any(
            y[j] != y[j - 1] and y[k] == y[j - 1] and (k - j) * dt < window - 1e-9
            for j in range(1, k)))
    return np.array(back, bool)


@pytest.mark.parametrize("seed", range(5))
def test_switch_backs_against_the_definition(seed):
    rng = np.random.default_rng(seed)
    # lanes held for random spells of 1..25 steps
    y = np.repeat(rng.choice([-10.0, -6.0, -2.0], 40), rng.integers(1, 25, 40))[:300]
    np.testing.assert_array_equal(switch_backs(y, DT), brute_force_switch_backs(y, DT))


def test_switch_back_positions():
    y_goal = lanes((-6, 3), (-2, 3), (-6, 3), (-2, 30))
    back = switch_backs(y_goal, DT)
    assert list(np.flatnonzero(back)) == [6, 9]
    assert not switch_backs(np.array([-2.0]), DT).any()    # decision 0 is never a switch


def test_paper_scenario_sized_log():
    # the paper's nine SVs held still; the EV drives 15 m/s along y = -6 for 2 s and passes
    # the right-lane SV at (25, -10) closest at k = 17 (px = 25.5): dx = 0.5, dy = 4
    scn = sim.paper_scenario()
    K = 20
    svs = np.broadcast_to(np.asarray(scn.svs), (K + 1, 9, 4))
    m = metrics(make_log(K=K, svs=svs))
    assert m["collisions"] == 0
    assert m["d_min"] == pytest.approx(math.hypot(0.5, 4.0))
    assert m["S_min"] == pytest.approx((0.5 / 3.0) ** 2 + (4.0 / 2.0) ** 2 - 1.0)
    assert m["L_long"] == pytest.approx(30.0)
