"""Random scenarios (sim/random_scenarios.py): valid, seeded, with the requested mode rates."""

import dataclasses

import jax
import numpy as np
import pytest

from jaxpto.compile import jit
from sim.behaviour import LANES, Behaviour
from jaxpto.geometry import LENGTH
from sim.random_scenarios import (_CANDIDATES, SETTINGS, TrafficSettings, _candidates, _indexed_keys, _scaled, _uniforms,
                                  avoidable, random_scenarios, sample, scenario_at)
from sim.scenario import Scenario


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


def test_grouped_draws_are_jax_randoms_own():
    """In a compiled program (as the sampler's), one vmapped draw per shape gives, bitwise,
    jax.random.uniform of each key, and the mapping to a range is uniform's own (random
    ranges, including negative ones; a range is an input, as the settings are)."""
    rng = np.random.default_rng(0)
    keys = jax.random.split(jax.random.key(9), 12)
    for shape in ((), (12,), (0,)):
        grouped = jit(_uniforms, static_argnums=1)(keys, shape)
        for i, key in enumerate(keys):
            np.testing.assert_array_equal(grouped[i], jit(jax.random.uniform, static_argnums=1)(key, shape))
    ours = jit(lambda keys, bounds: _scaled(_uniforms(keys, (12,)), bounds))
    theirs = jit(lambda keys, bounds: jax.vmap(lambda k: jax.random.uniform(k, (12,), minval=bounds[0],
                                                                             maxval=bounds[1]))(keys))
    for low, width in rng.uniform(-50.0, 50.0, (20, 2)):
        bounds = (float(low), float(low + abs(width)))
        np.testing.assert_array_equal(ours(keys, bounds), theirs(keys, bounds))


def test_rates_and_ranges_do_not_compile_a_new_sampler():
    # the settings are the program's inputs: only n_svs, duration and ev_brake fix it
    settings = dataclasses.replace(SETTINGS["mixed"], duration=1.0, n_svs=2)
    first = sample(jax.random.key(0), 2, settings)
    compiled = _candidates._cache_size()
    other = sample(jax.random.key(0), 2, dataclasses.replace(settings, cut_in=0.9, sv_speed=(3.0, 4.0)))
    assert _candidates._cache_size() == compiled
    assert float(np.max(np.asarray(other.scenarios.svs[..., 2]))) < 4.0 < float(np.max(np.asarray(first.scenarios.svs[..., 2])))


def test_idm_setting_has_every_mode_off():
    scenarios = random_scenarios(jax.random.key(0), 5, SETTINGS["idm"])
    off = Behaviour.idm_only(12)
    for name in ("brake_time", "speed_change_time", "lane_changes", "cut_in"):
        np.testing.assert_array_equal(np.asarray(getattr(scenarios.behaviour, name)),
                                      np.broadcast_to(np.asarray(getattr(off, name)), (5, 12)))


def test_the_ev_starts_beyond_its_braking_distance(mixed):
    # the first SV ahead in the EV's lane: bumper gap >= the EV's RSS distance behind it
    # (reaction 0.1 s, both braking at ev_brake) + the smallest extra gap
    s = SETTINGS["mixed"]
    for ego, svs in zip(np.asarray(mixed.ego), np.asarray(mixed.svs)):
        mine = svs[svs[:, 1] == ego[1]]
        if len(mine):
            first = mine[np.argmin(mine[:, 0])]
            gap = first[0] - ego[0] - LENGTH
            rss = max(0.0, 0.1 * ego[3] + (ego[3] ** 2 - first[2] ** 2) / (2 * s.ev_brake))
            assert gap >= s.ev_gap[0] + rss - 1e-9


def test_queues_start_at_rest_with_the_idm():
    """No SV brakes at t = 0: each queued SV's IDM acceleration behind its leader is >= 0, or,
    for one so near its desired speed that its equilibrium gap is capped at 3 s*, at most
    a_max / 9 of easing off."""
    from sim.traffic import IDMParams
    scenarios = random_scenarios(jax.random.key(5), 50, SETTINGS["idm"])
    p = IDMParams()
    for svs, v_des in zip(np.asarray(scenarios.svs), np.asarray(scenarios.sv_v_des)):
        for i, (ox, oy, v, _) in enumerate(svs):
            ahead = [j for j in range(len(svs)) if svs[j, 1] == oy and svs[j, 0] > ox]
            if not ahead:
                continue
            lead = min(ahead, key=lambda j: svs[j, 0])
            gap = svs[lead, 0] - ox - LENGTH
            s_star = p.s0 + max(0.0, v * p.T + v * (v - svs[lead, 2]) / (2 * np.sqrt(p.a_max * p.b)))
            accel = p.a_max * (1 - (v / v_des[i]) ** p.delta - (s_star / gap) ** 2)
            assert accel >= -p.a_max / 9 - 1e-9, (i, accel)


def scenario(gap):
    """The EV at 15 m/s, a stopped car `gap` m (bumper to bumper) ahead in its lane."""
    return Scenario(ego=[0.0, -6.0, 0.0, 15.0, 0.0], svs=[[gap + LENGTH, -6.0, 0.0, 0.0]], sv_v_des=[0.0],
                    duration=5.0)


def test_avoidability_check_rejects_what_braking_cannot_avoid():
    """Braking at 6 m/s^2 from 15 m/s takes 18.75 m (+ 1.5 m of reaction is not needed: the
    check brakes from t = 0): a stopped car 10 m ahead is hit, one 25 m ahead is not."""
    assert not bool(avoidable(scenario(10.0)))
    assert bool(avoidable(scenario(25.0)))


def test_sample_reports_its_rejections():
    """Against the raw draws (candidate i from (key, i), with the avoidability check of each):
    the scenarios are the avoidable candidates in order, `candidates` ends at the last one used
    and `rejected` counts the others before it."""
    tight = dataclasses.replace(SETTINGS["mixed"], ev_gap=(-20.0, -10.0))    # the EV starts too close
    for settings, some_rejected in ((tight, True), (SETTINGS["idm"], False)):
        drawn = sample(jax.random.key(0), 20, settings)
        rounds = [jax.device_get(_candidates(_indexed_keys(jax.random.key(0), first), settings))
                  for first in range(0, drawn.candidates, _CANDIDATES)]
        ok = np.concatenate([np.asarray(o) for _, o in rounds])[:drawn.candidates]
        assert ok[-1] and np.sum(ok) == 20 and np.sum(~ok) == drawn.rejected
        assert (drawn.rejected > 0) == some_rejected
        raw = jax.tree.map(lambda *a: np.concatenate(a)[:drawn.candidates][ok], *[b for b, _ in rounds])
        np.testing.assert_array_equal(drawn.scenarios.svs, raw.svs)
        np.testing.assert_array_equal(drawn.scenarios.ego, raw.ego)


def test_bad_settings():
    with pytest.raises(ValueError, match="TrafficSettings"):
        random_scenarios(jax.random.key(0), 3, {"n_svs": 3})
    with pytest.raises(ValueError, match="n_scenarios"):
        random_scenarios(jax.random.key(0), 0)
    few = random_scenarios(jax.random.key(0), 4, dataclasses.replace(TrafficSettings(), n_svs=0))
    assert few.svs.shape == (4, 0, 4)
