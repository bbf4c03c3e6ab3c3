"""What the highway-env adapter adds to the planner's own step, per control step.

For each density: PTO3/PTO6 (in the safe formulation, the default, and the paper's, the
`reproduction` preset; `v_goal` 22.5 m/s) drive the ego
of highway-v0 (3 lanes, 50 vehicles, 10 Hz) through `sim.highway.run_episode` for a few
episodes; every control step is timed in three parts: the compiled policy step (the
planner's own work), the adapter's own work (reading highway-env's vehicles into jaxpto's
frame, sensing the nearest ones, writing the input and target lane into the ego) and
highway-env's `step` (its traffic and collision check, with the vectorised road). The first
step (compilation) is reported apart; medians over the other steps. Target: the adapter
adds at most 20 % to the policy step.
Run:  python benchmarks/highway_adapter.py [--planners pto3,pto6] [--presets default,reproduction]
      [--densities 1,2] [--episodes 2] [--duration 20]
(needs the `highway` extra).
"""

from __future__ import annotations

import argparse
import platform

import jax
import numpy as np

import jaxpto
from sim.cli_options import CONFIGS
from sim.highway import highway_config, make_env, planner_config_for, run_episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--planners", default="pto3,pto6")
    parser.add_argument("--presets", default="default,reproduction")
    parser.add_argument("--densities", default="1,2")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--duration", type=float, default=20.0)
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", True)
    print(f"jaxpto adapter in highway-v0, {args.episodes} episodes of {args.duration:g} s per row, "
          f"{platform.processor() or platform.machine()}, jax {jax.__version__}")
    print("| planner | preset | density | steps | compile s | policy step ms | adapter ms | adapter / policy | "
          "highway-env step ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = [(name, preset, float(density)) for name in args.planners.split(",")
            for preset in args.presets.split(",") for density in args.densities.split(",")]
    for name, preset, density in rows:
        env = make_env(highway_config(density, duration=args.duration))
        cfg = planner_config_for(env.unwrapped.road, CONFIGS[preset](v_goal=22.5))
        policy = jaxpto.Planner(cfg, name).policy()
        logs = [run_episode(env, policy, seed) for seed in range(args.episodes)]
        compile_s = logs[0].policy_ms[0] / 1e3     # the first call compiles (or loads) the step
        parts = [np.concatenate([getattr(log, f)[1:] for log in logs]) for f in ("policy_ms", "adapter_ms", "env_ms")]
        policy_ms, adapter_ms, env_ms = map(np.median, parts)
        print(f"| {name.upper()} | {preset} | {density:g} | {len(parts[0])} | {compile_s:.1f} | {policy_ms:.2f} | "
              f"{adapter_ms:.2f} | {100 * adapter_ms / policy_ms:.1f} % | {env_ms:.2f} |", flush=True)


if __name__ == "__main__":
    main()
