"""The safe formulation's constraint: the EV's footprint kept apart from each perceived SV's,
with a responsibility gap, over the whole horizon.

For an SV at o = [ox, oy, vx, vy] and the EV at x = [px, py, theta, v, omega], the two
footprints (5.6 m x 2.0 m, the EV's rotated by theta) touch only if the EV's centre lies in
their Minkowski sum, a box of half-sizes

    A = ex(theta) + L/2 + margin,   B = ey(theta) + W/2 + margin   around the SV's centre,

ex = L/2 |cos theta| + W/2 |sin theta| and ey = L/2 |sin theta| + W/2 |cos theta| being the
EV's half-extents along the road and across it. The box is lengthened on the side that faces
the EV by a responsibility gap (RSS, Shalev-Shwartz et al. 2017):

    ahead (side +1):  the EV follows: the gap d = rss_gap(v_EV, v_SV) behind the SV;
    behind, another lane (side -1): an SV the EV may merge in front of: d = rss_gap(v_SV, v_EV)
                      ahead of the SV (the follower must be able to brake for the EV);
    behind, the EV's lane (side 0): its own responsibility, the footprints alone;

    rss_gap(v_rear, v_front) = max(0, v_rear rss_reaction + (v_rear^2 - v_front^2) / (2 rss_braking)),

the distance the rear vehicle needs to stop behind the front one when both brake at
rss_braking after its reaction time (RSS's minimal safe distance without the acceleration
during the reaction). The constraint is the box's super-ellipse (p = P_NORM = 8, scaled by
s = 2^(1/p) to enclose the box's corners) as a normalised distance:

    g = ((|dx - c| / (s a))^p + (|dy| / (s B))^p)^(1/p) - 1 >= 0,

with a = A + d/2 and c = -+ d/2 the lengthened box's half-length and centre offset. g is
smooth and homogeneous of degree one in (dx, dy) away from the box (a distance in units of
its half-sizes); a plan that meets it keeps the footprints apart with the gap.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .config import PlannerConfig
from .geometry import LENGTH, WIDTH, half_extents
from .model import PX, PY, THETA, V, predict_svs
from .perception import perceive_lanes

P_NORM = 8
ENCLOSE = 2.0 ** (1.0 / P_NORM)   # the super-ellipse through the box's corners
_SMOOTH = 1e-6                     # |.| and max(0, .) as smooth functions: sqrt(t^2 + eps^2)


class Separation(NamedTuple):
    """The SVs an OCP keeps apart from: svs (N+1, M, 4) predicted per step, mask (M,) which
    are real, side (M,) +1 / -1 / 0 as above (`perception.perceive_lanes` gives them)."""

    svs: jax.Array
    mask: jax.Array
    side: jax.Array


def _abs(t):
    return jnp.sqrt(t * t + _SMOOTH ** 2)


def rss_gap(v_rear, v_front, cfg: PlannerConfig):
    """The rear vehicle's responsibility gap behind the front one (m), (smooth) in its speeds."""
    gap = v_rear * cfg.rss_reaction + (v_rear * v_rear - v_front * v_front) / (2.0 * cfg.rss_braking)
    return 0.5 * (gap + _abs(gap))


def separation(x, sv, side, cfg: PlannerConfig):
    """g >= 0 (dimensionless, above) of the EV state x (..., 5) against the SV sv (..., 4) on
    `side` (...) (+1 ahead, -1 behind in another lane, 0 behind in the EV's lane); broadcast."""
    theta = x[..., THETA]
    ex, ey = half_extents(theta, abs=_abs)
    A = ex + 0.5 * LENGTH + cfg.separation_margin
    B = ey + 0.5 * WIDTH + cfg.separation_margin
    v_ev, v_sv = x[..., V] * jnp.cos(theta), sv[..., 2]
    gap = jnp.where(side > 0, rss_gap(v_ev, v_sv, cfg), jnp.where(side < 0, rss_gap(v_sv, v_ev, cfg), 0.0))
    centre = jnp.where(side > 0, -0.5 * gap, 0.5 * gap)
    dx = x[..., PX] - sv[..., 0] - centre
    dy = x[..., PY] - sv[..., 1]
    u, w = dx / (ENCLOSE * (A + 0.5 * gap)), dy / (ENCLOSE * B)
    return (u ** P_NORM + w ** P_NORM + _SMOOTH) ** (1.0 / P_NORM) - 1.0


def horizon_separation(xs, sep: Separation, cfg: PlannerConfig):
    """g of every stage against every SV: xs (K, 5) with sep.svs (K, M, 4) -> (K, M), +inf
    where the SV is masked."""
    g = separation(xs[:, None, :], sep.svs, sep.side[None, :], cfg)
    return jnp.where(sep.mask[None, :], g, jnp.inf)


def linearised(xs, sep: Separation, cfg: PlannerConfig):
    """g and its Jacobian in x at every stage: (g (N+1, M) with 0 where masked, C (N+1, M, 5))."""
    jac = jax.vmap(jax.vmap(jax.value_and_grad(lambda x, o, s: separation(x, o, s, cfg)), (None, 0, 0)), (0, 0, None))
    g, C = jac(xs, sep.svs, sep.side)
    return jnp.where(sep.mask[None, :], g, 0.0), jnp.where(sep.mask[None, :, None], C, 0.0)


def n_separated(cfg: PlannerConfig) -> int:
    """How many SVs the OCP keeps apart from by constraints: in the safe formulation a leader
    and a follower per lane, in the paper's none."""
    return 2 * len(cfg.lanes) if cfg.safe else 0


def separation_svs(x, svs, cfg: PlannerConfig, valid=None) -> Separation:
    """The SVs of the separation constraints seen from the EV state x (5,) among svs (n, 4)
    (valid: optional (n,) bool): each lane's leader and follower, predicted over the horizon."""
    perceived, mask, _, side = perceive_lanes(x, svs, cfg.lanes, valid)
    return Separation(predict_svs(perceived, cfg.horizon, cfg.dt), mask, side)
