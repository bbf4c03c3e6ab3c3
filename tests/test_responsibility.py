"""Who is responsible for a contact (sim/responsibility.py), on constructed encounters: a
rear-end is the rear car's, a lateral contact the mover's, and a cut-in closer than the
follower could brake for is the one that cut in."""

import jax
import numpy as np
import pytest

from sim.responsibility import ResponsibilityParams, contacts, rss_distance

DT = 0.1
K = 40
run = jax.jit(lambda ego, svs: contacts(ego, svs, DT))


def straight(x0, y0, v, lane_change=None, K=K):
    """States (K+1, 5) of a car at speed v from (x0, y0); lane_change: (start step, dy, steps)
    moves it across by dy with a constant lateral speed (heading along its path)."""
    t = np.arange(K + 1)
    px, py = x0 + v * DT * t, np.full(K + 1, float(y0))
    if lane_change is not None:
        start, dy, n = lane_change
        py = py + dy * np.clip((t - start) / n, 0.0, 1.0)
    theta = np.arctan2(np.gradient(py, DT), max(v, 1e-6))
    return np.stack([px, py, theta, np.full(K + 1, v), np.zeros(K + 1)], -1)


def as_sv(states):
    """EV-like states (K+1, 5) as SV states (K+1, 4) [ox, oy, vx, vy]."""
    return np.stack([states[:, 0], states[:, 1], states[:, 3], np.gradient(states[:, 1], DT)], -1)


def who(ego, sv):
    c = run(ego, as_sv(sv)[:, None, :])
    begins, ev = np.asarray(c.begins)[:, 0], np.asarray(c.ev_at_fault)[:, 0]
    assert begins.sum() == 1, f"expected one contact, got {begins.sum()}"
    return "ev" if ev[begins].all() else "sv"


def test_rear_ending_a_slower_car_is_the_rear_cars():
    assert who(straight(0.0, -6.0, 15.0), straight(20.0, -6.0, 9.0)) == "ev"
    assert who(straight(20.0, -6.0, 9.0), straight(0.0, -6.0, 15.0)) == "sv"     # roles swapped


def test_a_lane_change_into_a_car_beside_is_the_movers():
    beside = straight(1.0, -2.0, 12.0)
    assert who(straight(0.0, -6.0, 12.0, lane_change=(5, 4.0, 20)), beside) == "ev"
    assert who(straight(0.0, -6.0, 12.0), straight(1.0, -2.0, 12.0, lane_change=(5, -4.0, 20))) == "sv"


def test_changing_lanes_into_a_car_slightly_behind_is_the_evs():
    """The rule of the previous release ("the SV's centre ahead at contact") let this one off."""
    assert who(straight(3.0, -6.0, 12.0, lane_change=(5, 4.0, 20)), straight(0.0, -2.0, 12.0)) == "ev"


def test_a_close_cut_in_is_the_cutters():
    """An SV cuts in 4 m ahead of the EV at 15 m/s while doing 10: the EV's RSS distance is
    1.5 + (225 - 100) / 12 = 11.9 m, so the rear-end that follows is the SV's."""
    ego = straight(0.0, -6.0, 15.0)
    sv = straight(9.6, -2.0, 10.0, lane_change=(2, -4.0, 8))
    gap_at_entry = 9.6 + 10.0 * DT * 7 - 15.0 * DT * 7 - 5.6
    assert gap_at_entry < float(rss_distance(15.0, 10.0, ResponsibilityParams()))
    assert who(ego, sv) == "sv"


def contact_step(ego, sv):
    """The step at which the one contact of `who`'s encounter begins."""
    return int(np.flatnonzero(np.asarray(run(ego, as_sv(sv)[:, None, :]).begins)[:, 0])[0]) + 1


def test_a_cut_in_with_room_to_brake_leaves_the_rear_end_to_the_follower():
    """The same cut-in with a 12.4 m gap at the entry (step 7), just beyond the EV's RSS
    distance of 11.9 m: the EV had room, and it rear-ends the SV 2.5 s later, within the
    cut-in window, so only the gap decides."""
    ego, sv = straight(0.0, -6.0, 15.0), straight(21.5, -2.0, 10.0, lane_change=(2, -4.0, 8))
    gap_at_entry = 21.5 + 10.0 * DT * 7 - 15.0 * DT * 7 - 5.6
    assert float(rss_distance(15.0, 10.0, ResponsibilityParams())) < gap_at_entry
    assert (contact_step(ego, sv) - 7) * DT <= ResponsibilityParams().cut_in_window
    assert who(ego, sv) == "ev"


def test_a_close_cut_in_long_before_the_contact_is_the_followers():
    """An SV cuts in 2.0 m ahead at 11 m/s, below the RSS distance of the EV at 11.5 m/s
    (1.15 + (11.5^2 - 11^2) / 12 = 2.09 m), but closing at 0.5 m/s the EV takes 4 s to touch
    it: beyond the 3 s window, the rear-end is the EV's."""
    ego, sv = straight(0.0, -6.0, 11.5, K=70), straight(7.95, -2.0, 11.0, lane_change=(2, -4.0, 8), K=70)
    gap_at_entry = 7.95 + 11.0 * DT * 7 - 11.5 * DT * 7 - 5.6
    assert gap_at_entry < float(rss_distance(11.5, 11.0, ResponsibilityParams()))
    assert (contact_step(ego, sv) - 7) * DT > ResponsibilityParams().cut_in_window
    assert who(ego, sv) == "ev"


def test_a_car_that_backs_into_another_is_responsible():
    """In one lane, the car that moved decides: an SV rolling back at 1 m/s into the stopped
    EV behind it is at fault, as is the EV rolling back into a stopped SV; an EV at 10 m/s
    that runs into an SV creeping back at 0.5 m/s closed the gap more, and is."""
    assert who(straight(0.0, -6.0, 0.0), straight(7.0, -6.0, -1.0)) == "sv"
    assert who(straight(0.0, -6.0, -1.0), straight(-7.0, -6.0, 0.0)) == "ev"
    assert who(straight(0.0, -6.0, 10.0), straight(20.0, -6.0, -0.5)) == "ev"


def test_cutting_in_close_in_front_of_a_faster_car_is_the_evs():
    """The EV cuts into the left lane 2 m ahead of an SV doing 16 while it does 12: the SV
    rear-ends it, and the EV is responsible."""
    assert who(straight(8.0, -6.0, 12.0, lane_change=(2, 4.0, 6)), straight(0.0, -2.0, 16.0)) == "ev"


def test_no_contact_no_fault():
    c = run(straight(0.0, -6.0, 15.0), as_sv(straight(0.0, -2.0, 15.0))[:, None, :])
    assert not np.any(c.begins) and not np.any(c.ev_at_fault)


@pytest.mark.parametrize("bad", [dict(braking=0.0), dict(reaction_time=-1.0)])
def test_bad_parameters(bad):
    with pytest.raises(ValueError, match="ResponsibilityParams"):
        ResponsibilityParams(**bad)


def test_contacts_use_the_given_footprint_for_every_vehicle():
    """A rear-end closing to a 5.3 m centre gap: a contact with 5.6 m cars, none with highway-env's
    5 m ones (the SVs' footprint too, not only the EV's)."""
    ego, sv = straight(0.0, -6.0, 10.0), straight(8.0, -6.0, 10.0)
    sv[:, 0] -= np.clip(np.arange(K + 1) - 10, 0, 3) * 0.9          # closes to 5.3 m, then holds
    short = ResponsibilityParams(length=5.0, width=2.0)
    for params, expected in ((ResponsibilityParams(), 1), (short, 0)):
        c = contacts(ego, as_sv(sv)[:, None, :], DT, params)
        assert int(np.sum(c.begins)) == expected, params
