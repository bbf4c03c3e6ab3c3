"""Wall time of whole closed-loop episodes (one compiled program each) and T_solve.

For PTO1, PTO3 and PTO6 on the paper's 20 s scenario: compile time, the median wall time of
the compiled episode (200 steps: plan all candidates, decide, plant, traffic), and the
planning step's latency called from Python (T_solve, median and p90).
Run:  python benchmarks/episode.py [--repeats 3]
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

import jaxpto
import sim

jax.config.update("jax_enable_x64", True)   # this script calls jaxpto's traceable internals (jaxpto.precision)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--planners", default="pto1,pto3,pto6")
    args = parser.parse_args(argv)
    scenario = sim.paper_scenario()
    print(f"JAX {jax.__version__} on {jax.devices()[0]}; {scenario.n_steps} steps of {scenario.dt} s\n")
    print("| planner | compile s | episode wall s (median) | per step ms | T_solve median ms | T_solve p90 ms |")
    print("|---|---|---|---|---|---|")
    for name in args.planners.split(","):
        planner = jaxpto.Planner(jaxpto.PlannerConfig.reproduction(), name)
        log = sim.run_episode(scenario, planner)
        walls = [log.episode_wall_s]
        for _ in range(args.repeats - 1):
            walls.append(sim.run_episode(scenario, planner, time_steps=False).episode_wall_s)
        wall = float(np.median(walls))
        t = log.solve_times * 1e3
        print(f"| {name.upper()} | {log.compile_s:.1f} | {wall:.3f} | {wall / scenario.n_steps * 1e3:.2f} | "
              f"{np.median(t):.2f} | {np.percentile(t, 90):.2f} |", flush=True)


if __name__ == "__main__":
    main()
