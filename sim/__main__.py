"""`python -m sim`: the paper's experiment in closed loop, Table II, plots and Rerun logs.
`python -m sim batch ...`: many random scenarios with statistics (`sim/batch_cli.py`).
`python -m sim highway ...`: the drivers as the ego of highway-env (`sim/highway/cli.py`, the `highway` extra).
`python -m sim tune ...`: tune the planner's parameters with optax on random scenarios (`sim/tune_cli.py`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time

import jax

from jaxpto.compile import use_persistent_cache
from jaxpto.planner import PlannerPolicy

from .cli_options import add_planner_options, check_config_overrides, describe_overrides, planner_config, runs
from .closed_loop import check_dt, run_episode
from .metrics import episode_metrics
from .report import table
from .scenario import Scenario, paper_scenario


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sim",
        description="Run the paper's congested three-lane scenario (or a scenario file) in closed "
                    "loop with the PTO1/PTO3/PTO6 planners and print Table II beside the paper's. "
                    "`python -m sim batch --help`: many random scenarios with statistics; "
                    "`python -m sim highway --help`: the drivers in highway-env; "
                    "`python -m sim tune --help`: tuning the planner's parameters with gradients.")
    add_planner_options(parser)
    parser.add_argument("--scenario", metavar="FILE.json",
                        help="scenario file (fields ego, svs, sv_v_des, duration); default: the paper's")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="episode length in seconds (default: the scenario's, 20 s for the paper's)")
    parser.add_argument("--json", metavar="FILE", help="write the metrics and run information as JSON")
    parser.add_argument("--rerun", metavar="FILE.rrd", help="write a Rerun recording of every episode")
    parser.add_argument("--plot", metavar="DIR", help="write PNG figures like the paper's into DIR")
    parser.add_argument("--no-timing", action="store_true",
                        help="skip the per-step latency measurement (T_solve)")
    args = parser.parse_args(argv)
    check_config_overrides(parser, args)
    return args


def load_scenario(args) -> Scenario:
    scenario = Scenario.from_json(args.scenario) if args.scenario else paper_scenario()
    if args.duration is not None:
        scenario = dataclasses.replace(scenario, duration=args.duration)
    return scenario


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    use_persistent_cache()      # a later run loads the compiled programs (JAXPTO_CACHE_DIR=off: none)
    if argv[:1] == ["batch"]:
        from .batch_cli import main as batch_main
        return batch_main(argv[1:])
    if argv[:1] == ["tune"]:
        from .tune_cli import main as tune_main
        return tune_main(argv[1:])
    if argv[:1] == ["highway"]:
        from .highway.cli import main as highway_main
        return highway_main(argv[1:])
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", True)     # this process computes in float64 throughout
    try:
        scenario = load_scenario(args)
        for preset in args.preset:
            check_dt(scenario.dt, planner_config(preset, args.overrides))
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    selected = runs(args)
    print(f"jaxpto on {jax.devices()[0].platform.upper()} ({platform.processor() or platform.machine()}), "
          f"{scenario.n_svs} SVs, {scenario.duration:g} s, presets {', '.join(dict.fromkeys(args.preset))}"
          f"{'; --set' + describe_overrides(args.overrides) if args.overrides else ''}",
          flush=True)
    results, logs, info = {}, {}, {}
    for run in selected:
        policy = run.policy
        planner = isinstance(policy, PlannerPolicy)
        what = f"{len(policy.targets)} candidates, preset '{run.preset}'" if planner else "baseline driver"
        print(f"[{run.label.upper()}] {what}: compiling the episode and running {scenario.n_steps} steps ...",
              flush=True)
        start = time.perf_counter()
        log = run_episode(scenario, policy, time_steps=not args.no_timing)
        metrics = episode_metrics(log)
        results[run.label], logs[run.label] = metrics, log
        info[run.label] = dict(preset=run.preset if planner else None, compile_s=log.compile_s,
                               episode_wall_s=log.episode_wall_s, total_s=time.perf_counter() - start,
                               candidates=[list(t) for t in policy.targets] if planner else None)
        print(f"[{run.label.upper()}] compiled in {log.compile_s:.1f} s, episode ran in "
              f"{log.episode_wall_s:.2f} s, T_solve {metrics['T_solve_ms']:.2f} ms/step, "
              f"{metrics['collisions']} footprint collisions", flush=True)
    for preset in dict.fromkeys(run.preset for run in selected):
        rows = {run.name: results[run.label] for run in selected if run.preset == preset}
        print(f"\nTable II, preset '{preset}'" + (" (the safe formulation)" if preset == "default" else "")
              + (f", changed by --set{describe_overrides(args.overrides)}" if args.overrides else ""))
        print(table(rows, preset))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(presets=args.preset, overrides=dict(args.overrides), scenario=scenario.to_dict(), metrics=results, runs=info,
                           jax=jax.__version__, device=str(jax.devices()[0])), f, indent=2)
        print(f"\nwrote {args.json}")
    if args.plot:
        from .plots import write_figures
        for path in write_figures(logs, args.plot):
            print(f"wrote {path}")
    if args.rerun:
        from .rerun_log import write_recording
        write_recording(logs, args.rerun)
        print(f"wrote {args.rerun} (open it with: rerun {args.rerun})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
