"""Contacts between the EV and the SVs, and who is responsible for each (after RSS,
Shalev-Shwartz, Shammah and Shashua 2017: "On a formal model of safe and scalable
self-driving cars").

A contact with SV j begins at step k when the footprints overlap at x_k but not at x_{k-1}.
Who caused it follows from how the two were placed one step before, at k - 1:

- **Longitudinal** (they already overlapped across the road at k - 1, i.e. shared a lane):
  the rear vehicle is responsible (a rear-end), unless the front one
  - backed into it: its backward motion over the step closed the gap more than the rear
    one's forward motion did (a car that rolls back in a queue, as highway-env's IDM lets
    them; the project's own vehicles never drive backwards), or
  - entered the rear one's lane less than `cut_in_window` seconds before and closer than
    the rear one could brake for: the bumper gap at that moment was below the rear one's
    RSS distance v_r rho + (v_r^2 - v_f^2) / (2 b) (reaction time rho, both braking at b).
  Then the front one is responsible.
- **Lateral** (they overlapped along the road but not across it at k - 1): the one that moved
  into the other is responsible: of the two changes that closed the lateral gap over the
  step (the EV's py and heading, the SV's oy), the larger one.

"Entered the lane" is read the same way: at the step at which the two began to overlap across
the road, the one whose lateral motion closed the gap more entered the other's lane. So a cut-in
SV that the EV then rear-ends is the SV's doing when it cut in too close, and an EV that changes
lanes into an SV, beside or slightly behind it, is the EV's. Everything is traceable (the batch
runner evaluates it inside the compiled episode).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxpto.geometry import LENGTH, WIDTH, footprints_overlap, half_extents
from jaxpto.validation import check_nonnegative, check_positive


@dataclasses.dataclass(frozen=True)
class ResponsibilityParams:
    """reaction_time (s) and braking (m/s^2) of the RSS distance; cut_in_window (s): how long
    after a lane entry a rear-end can still be the entering vehicle's; length, width (m): every
    vehicle's footprint (jaxpto's 5.6 x 2 by default; another simulator's cars may differ)."""

    reaction_time: float = 0.1
    braking: float = 6.0
    cut_in_window: float = 3.0
    length: float = LENGTH
    width: float = WIDTH

    def __post_init__(self) -> None:
        for name in ("braking", "length", "width"):
            check_positive(f"ResponsibilityParams.{name}", getattr(self, name))
        for name in ("reaction_time", "cut_in_window"):
            check_nonnegative(f"ResponsibilityParams.{name}", getattr(self, name))


class Contacts(NamedTuple):
    """Per step k = 1..K and SV, (K, n) bool: begins, a contact begins at x_k; ev_at_fault, it
    is the EV's (by the rules above); sv_at_fault = begins & ~ev_at_fault."""

    begins: jax.Array
    ev_at_fault: jax.Array

    @property
    def sv_at_fault(self):
        return self.begins & ~self.ev_at_fault


def _lateral_gap(ego, sv, p: ResponsibilityParams):
    """|py - oy| minus the two half-widths across the road (< 0: they overlap across it)."""
    return jnp.abs(ego[..., 1] - sv[..., 1]) - half_extents(ego[..., 2], p.length, p.width)[1] - 0.5 * p.width


def _ev_moved_more(ego_before, ego_now, sv_before, sv_now, p: ResponsibilityParams):
    """Whether the EV's lateral motion closed the lateral gap more than the SV's did over the
    step: the gap's change with the SV held, against its change with the EV held."""
    gap = lambda e, o: _lateral_gap(e, o, p)
    by_ev = gap(ego_now, sv_before) - gap(ego_before, sv_before)
    by_sv = gap(ego_before, sv_now) - gap(ego_before, sv_before)
    return by_ev <= by_sv             # the more negative change closed the gap more


def rss_distance(v_rear, v_front, p: ResponsibilityParams):
    """The rear vehicle's RSS distance behind the front one (m)."""
    return jnp.maximum(v_rear * p.reaction_time + (v_rear ** 2 - v_front ** 2) / (2.0 * p.braking), 0.0)


def contacts(ego, svs, dt: float, p: ResponsibilityParams = ResponsibilityParams()) -> Contacts:
    """The contacts of an episode and who is responsible: ego (K+1, 5), svs (K+1, n, 4)."""
    overlap = jax.vmap(lambda e, o: footprints_overlap(e, o, p.length, p.width, p.length, p.width))(ego, svs)
    begins = overlap[1:] & ~overlap[:-1]
    return Contacts(begins, begins & ev_responsible(ego, svs, dt, p))


def ev_responsible(ego, svs, dt: float, p: ResponsibilityParams = ResponsibilityParams()):
    """(K, n) bool: were a contact between the EV and SV j to begin at x_k (k = 1..K), it would
    be the EV's, by the rules of the module docstring. ego (K+1, 5), svs (K+1, n, 4). For a
    simulator that flags contacts itself (highway-env: `sim.highway`)."""
    e, o = ego[:, None, :], svs                                                   # broadcast (K+1, n)
    across = _lateral_gap(e, o, p) < 0.0                                          # share a lane
    entry = across[1:] & ~across[:-1]                                             # (K, n), at step k
    ev_entered = _ev_moved_more(e[:-1], e[1:], o[:-1], o[1:], p)                  # (K, n)
    # the last lane entry up to each step: its step index and who entered
    steps = jnp.arange(1, ego.shape[0])[:, None] * jnp.ones_like(entry, int)
    last = jax.lax.cummax(jnp.where(entry, steps, 0), axis=0)                     # 0: none
    take = lambda a: jnp.take_along_axis(a, jnp.maximum(last - 1, 0), axis=0)
    entry_by_ev, at = take(ev_entered), jnp.maximum(last, 1)
    rows = jnp.arange(svs.shape[1])[None, :]
    ego_at, sv_at = ego[at], svs[at, rows]                                        # states at the entry
    ev_ahead_at = ego_at[..., 0] > sv_at[..., 0]
    v_ev, v_sv = ego_at[..., 3] * jnp.cos(ego_at[..., 2]), sv_at[..., 2]
    gap_at = jnp.abs(ego_at[..., 0] - sv_at[..., 0]) - half_extents(ego_at[..., 2], p.length, p.width)[0] - 0.5 * p.length
    rear_v, front_v = jnp.where(ev_ahead_at, v_sv, v_ev), jnp.where(ev_ahead_at, v_ev, v_sv)
    too_close = gap_at < rss_distance(rear_v, front_v, p)
    recent = (last > 0) & ((steps - last) * dt <= p.cut_in_window)
    # longitudinal: the rear one, unless the front one backed into it, or cut in recently
    # and too close
    ev_behind = ego[1:, None, 0] < svs[1:, :, 0]
    forward_ev, forward_sv = ego[1:, None, 0] - ego[:-1, None, 0], svs[1:, :, 0] - svs[:-1, :, 0]
    front_backed = jnp.where(ev_behind, -forward_sv > forward_ev, -forward_ev > forward_sv)
    front_cut_in = recent & too_close & jnp.where(ev_behind, ~entry_by_ev, entry_by_ev) & (ev_ahead_at != ev_behind)
    longitudinal_ev = ev_behind ^ (front_backed | front_cut_in)
    return jnp.where(across[:-1], longitudinal_ev, ev_entered)
