"""Random scenarios (sim/random_scenarios.py): valid, seeded, with the requested mode rates."""

import dataclasses

import jax
import numpy as np
import pytest

from sim.behaviour import LANES, Behaviour
from jaxpto.geometry import LENGTH
from sim.random_scenarios import SETTINGS, TrafficSettings, random_scenarios, scenario_at


@pytest.fixture(scope="module")
def mixed():
    return random_scenarios(jax.random.key(3), 300, SETTINGS["mixed"])


def test_every_scenario_is_valid(mixed):
    for i in range(mixed.ego.shape[0]):
        scenario_at(mixed, i)                   # validates: finite, no overlap at t = 0, ...
    assert mixed.svs.shape == (300, 12, 4) and mixed.duration == 20.0
    assert set(np.unique(np.asarray(mixed.svs[..., 1]))) <= set(LANES)
    assert set(np.unique(np.asarray(mixed.ego[:, 1]))) == set(LANES)


def test_seeded_and_independent_of_the_batch_size(mixed):
    again = random_scenarios(jax.random.key(3), 20, SETTINGS["mixed"])
    for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(mixed)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:20])
    other = random_scenarios(jax.random.key(4), 20, SETTINGS["mixed"])
    assert not np.array_equal(np.asarray(other.svs), np.asarray(again.svs))


def test_mode_rates(mixed):
    # 3600 SVs: each mode's share within 4 standard deviations of its rate
    b, s = mixed.behaviour, SETTINGS["mixed"]
    n = b.cut_in.size
    for flag, rate in ((np.isfinite(b.brake_time), s.brake), (np.isfinite(b.speed_change_time), s.speed_change),
                       (b.lane_changes, s.lane_change), (b.cut_in, s.cut_in)):
        share = float(np.mean(np.asarray(flag)))
        assert abs(share - rate) < 4 * np.sqrt(rate * (1 - rate) / n)
    times = np.asarray(b.brake_time)[np.isfinite(np.asarray(b.brake_time))]
    assert times.min() >= s.event_window[0] and times.max() <= s.event_window[1]


def test_idm_setting_has_every_mode_off():
    scenarios = random_scenarios(jax.random.key(0), 5, SETTINGS["idm"])
    off = Behaviour.idm_only(12)
    for name in ("brake_time", "speed_change_time", "lane_changes", "cut_in"):
        np.testing.assert_array_equal(np.asarray(getattr(scenarios.behaviour, name)),
                                      np.broadcast_to(np.asarray(getattr(off, name)), (5, 12)))


def test_the_ev_can_always_brake_in_time(mixed):
    # the first SV ahead in the EV's lane: bumper gap >= what braking at 1.5 m/s^2 to its speed takes
    s = SETTINGS["mixed"]
    for ego, svs in zip(np.asarray(mixed.ego), np.asarray(mixed.svs)):
        mine = svs[svs[:, 1] == ego[1]]
        if len(mine):
            first = mine[np.argmin(mine[:, 0])]
            gap = first[0] - ego[0] - LENGTH
            assert gap >= s.ev_gap[0] + max(ego[3] - first[2], 0.0) ** 2 / (2 * s.ev_brake) - 1e-9


def test_bad_settings():
    with pytest.raises(ValueError, match="TrafficSettings"):
        random_scenarios(jax.random.key(0), 3, {"n_svs": 3})
    with pytest.raises(ValueError, match="n_scenarios"):
        random_scenarios(jax.random.key(0), 0)
    few = random_scenarios(jax.random.key(0), 4, dataclasses.replace(TrafficSettings(), n_svs=0))
    assert few.svs.shape == (4, 0, 4)
