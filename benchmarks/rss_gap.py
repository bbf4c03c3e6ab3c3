"""How far each EV drives inside its leader's responsibility gap in the paper's scenario.

The safe formulation keeps, behind the SV ahead in the EV's lane, the RSS distance
`separation.rss_gap(v_EV, v_SV) + separation_margin`: what the EV needs to stop behind it if
both brake at `rss_braking` after `rss_reaction` (the default config's values). This script
runs PTO3 and PTO6 through the paper's scenario in closed loop in both formulations, and in
the safe one with the footprints alone (no responsibility gap: `rss_reaction` 0, `rss_braking`
1e9, `separation_margin` 0), and, at every state x_0..x_K, compares the bumper gap to each
leader that shares the EV's lane (its footprint overlaps the EV's across the road:
|oy - py| < WIDTH) with that distance. It prints how many steps each EV spends closer than
the RSS distance, the median and the largest shortfall (m) and where it happened, the
smallest time to contact with such a leader (bumper gap / closing speed, at constant
speeds, while the gap is positive), beside e_mean and L_long: how much of the paper's
cruise speed is bought inside the gap the safe formulation keeps.

Run:  python benchmarks/rss_gap.py
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import jaxpto
import sim
from jaxpto.geometry import LENGTH, WIDTH
from jaxpto.perception import perceive_lanes
from jaxpto.separation import rss_gap

jax.config.update("jax_enable_x64", True)   # this script calls jaxpto's traceable internals (jaxpto.precision)


def shortfalls(ego, svs, cfg: jaxpto.PlannerConfig):
    """(K+1,) how far (m) the bumper gap to the nearest leader in the EV's lane falls short of
    the RSS distance at each state (0 where it does not, or there is no such leader),
    (K+1,) the EV's and (K+1,) that leader's speed (m/s), and (K+1,) the smallest time to
    contact (s) with a leader in the EV's lane whose rear bumper is ahead of the EV's front one
    (inf where none closes in)."""

    def one(x, s):
        leaders, mask, _, side = perceive_lanes(x, s, cfg.lanes)
        same_lane = mask & (side > 0) & (jnp.abs(leaders[:, 1] - x[1]) < WIDTH)
        v_ev = x[3] * jnp.cos(x[2])
        gap = leaders[:, 0] - x[0] - LENGTH
        short = jnp.where(same_lane, rss_gap(v_ev, leaders[:, 2], cfg) + cfg.separation_margin - gap, 0.0)
        closing = v_ev - leaders[:, 2]
        ahead = same_lane & (closing > 0) & (gap > 0)      # bumpers apart along the road, closing in
        ttc = jnp.where(ahead, gap / jnp.where(ahead, closing, 1.0), jnp.inf)
        j = jnp.argmax(short)
        return jnp.maximum(short[j], 0.0), v_ev, leaders[j, 2], jnp.min(ttc)

    return jax.vmap(one)(jnp.asarray(ego), jnp.asarray(svs))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    gap_cfg = jaxpto.PlannerConfig()
    print(f"the paper's scenario, 20 s closed loop; RSS distance with rss_braking {gap_cfg.rss_braking} m/s^2, "
          f"rss_reaction {gap_cfg.rss_reaction} s, margin {gap_cfg.separation_margin} m\n")
    print("| planner | formulation | steps inside the RSS distance | median shortfall m | largest shortfall m "
          "| at t s | EV / leader m/s there | smallest time to contact s | e_mean | L_long | contact steps |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    formulations = (("paper's", jaxpto.PlannerConfig.reproduction()), ("safe", gap_cfg),
                    ("safe, footprints only", gap_cfg.replace(rss_reaction=0.0, rss_braking=1e9, separation_margin=0.0)))
    for name in ("pto3", "pto6"):
        for formulation, cfg in formulations:
            log = sim.run_episode(sim.paper_scenario(), jaxpto.Planner(cfg, name), time_steps=False)
            short, v_ev, v_sv, ttc = map(np.asarray, shortfalls(log.ego, log.svs, gap_cfg))
            inside = short > 0.0
            k = int(np.argmax(short))
            m = sim.episode_metrics(log)
            where = (f"{np.median(short[inside]):.2f} | {short[k]:.2f} | {k * cfg.dt:.1f} | {v_ev[k]:.2f} / {v_sv[k]:.2f}"
                     if inside.any() else "- | 0 | - | -")
            print(f"| {name.upper()} | {formulation} | {inside.sum()} of {short.size} | {where} | {ttc.min():.2f} | "
                  f"{m['e_mean']:.3f} | {m['L_long']:.1f} | {m['collisions']} |", flush=True)


if __name__ == "__main__":
    main()
