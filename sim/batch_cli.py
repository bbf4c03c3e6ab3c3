"""`python -m sim batch`: many random episodes per planner and traffic setting, with statistics.

    python -m sim batch --n 1000 --planner pto6 --seed 0 --out results.json

Every planner runs on the same scenarios (one seed, one generator setting at a time). For a
multi-process run start one process per host (or several on one machine) with the same
arguments plus --coordinator HOST:PORT --num-processes P --process-id I; process 0 prints
and writes the results.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys

import jax

from .cli_options import add_planner_options, check_config_overrides, describe_overrides, runs


def parse_args(argv=None) -> argparse.Namespace:
    from .random_scenarios import SETTINGS

    parser = argparse.ArgumentParser(
        prog="python -m sim batch",
        description="Run many random congested scenarios in closed loop (batched over scenarios, "
                    "sharded over devices) and print collision rates with 95 %% Wilson intervals, "
                    "the rate of steps without an admissible candidate and metric distributions.")
    parser.add_argument("--n", type=int, default=1000, help="number of random scenarios (default 1000)")
    add_planner_options(parser)
    parser.add_argument("--behaviour", choices=tuple(SETTINGS) + ("all",), default="all",
                        help="SV behaviour setting: 'idm' (the paper's: IDM only), 'mixed' (braking, "
                             "speed changes, lane changes, cut-ins) or all (default)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the scenarios (default 0)")
    parser.add_argument("--n-svs", type=int, default=None, help="SVs per scenario (default 12)")
    parser.add_argument("--duration", type=float, default=None, help="episode length in s (default 20)")
    parser.add_argument("--chunk", type=int, default=None,
                        help="scenarios per compiled call (default: 1 per CPU device, 64 per GPU); bounds the memory")
    parser.add_argument("--cpu-devices", type=int, default=None, metavar="D",
                        help="split the CPU into D devices to shard over, one episode at a time on each "
                             "(default: the number of usable cores; 1 per process in a multi-process run)")
    parser.add_argument("--out", metavar="FILE", help="write per-episode metrics, summaries and run info as JSON")
    parser.add_argument("--plot", metavar="DIR", help="write histograms of the metrics into DIR")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--coordinator", metavar="HOST:PORT",
                        help="multi-process run: address of process 0 (jax.distributed.initialize)")
    parser.add_argument("--num-processes", type=int, default=1, help="multi-process run: number of processes")
    parser.add_argument("--process-id", type=int, default=0, help="multi-process run: this process's index")
    args = parser.parse_args(argv)
    check_config_overrides(parser, args)
    if args.n < 1:
        parser.error("--n must be >= 1")
    if args.n_svs is not None and args.n_svs < 1:
        parser.error("--n-svs must be >= 1")
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be > 0")
    if args.cpu_devices is not None and args.cpu_devices < 1:
        parser.error("--cpu-devices must be >= 1")
    if args.coordinator is None and args.num_processes != 1:
        parser.error("--num-processes > 1 needs --coordinator HOST:PORT")
    return args


def initialize_distributed(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join a multi-process JAX run; on CPU the collectives go through gloo."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id)


def usable_cores() -> int:
    """The number of CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def main(argv=None) -> int:
    args = parse_args(argv)
    cpu_devices = args.cpu_devices or (usable_cores() if args.num_processes == 1 else 1)
    jax.config.update("jax_num_cpu_devices", cpu_devices)
    jax.config.update("jax_enable_x64", True)     # this process computes in float64 throughout
    if args.coordinator:
        initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    from .batch import run_batch
    from .random_scenarios import SETTINGS, random_scenarios
    from .stats import summarise, table

    lead = jax.process_index() == 0
    settings = tuple(SETTINGS) if args.behaviour == "all" else (args.behaviour,)
    overrides = {k: v for k, v in (("n_svs", args.n_svs), ("duration", args.duration)) if v is not None}
    if lead:
        print(f"jaxpto batch on {jax.device_count()} {jax.devices()[0].platform.upper()} device(s) in "
              f"{jax.process_count()} process(es) ({platform.processor() or platform.machine()}): "
              f"{args.n} scenarios per setting, seed {args.seed}, presets {', '.join(dict.fromkeys(args.preset))}"
              f"{'; --set' + describe_overrides(args.overrides) if args.overrides else ''}",
              flush=True)
    selected, summaries, timings, episodes = runs(args), {}, {}, {}
    for setting in settings:
        traffic = dataclasses.replace(SETTINGS[setting], **overrides)
        scenarios = random_scenarios(jax.random.key(args.seed), args.n, traffic)
        for run in selected:
            result = run_batch(scenarios, run.policy, chunk_size=args.chunk, progress=not args.no_progress)
            key = (run.label, setting)
            summaries[key] = summarise(result.metrics)
            episodes[key] = result.metrics
            timings[key] = dict(compile_s=result.compile_s, wall_s=result.wall_s,
                             episodes_per_s=result.episodes_per_s, chunk_size=result.chunk_size,
                             n_devices=result.n_devices, n_processes=result.n_processes)
            if lead:
                print(f"[{run.label.upper()} / {setting}] compiled in {result.compile_s:.1f} s, {args.n} episodes "
                      f"in {result.wall_s:.1f} s ({result.episodes_per_s:.2f} episodes/s)", flush=True)
    if not lead:
        return 0
    print()
    print(table(summaries))
    if args.out:
        label = lambda key: f"{key[0]}/{key[1]}"   # noqa: E731
        with open(args.out, "w") as f:
            json.dump(dict(args=vars(args), jax=jax.__version__, device=str(jax.devices()[0]),
                           summaries={label(k): v for k, v in summaries.items()},
                           runs={label(k): v for k, v in timings.items()},
                           episodes={label(k): {m: v.tolist() for m, v in e.items()}
                                     for k, e in episodes.items()}), f, indent=1)
        print(f"\nwrote {args.out}")
    if args.plot:
        from .plots import write_batch_figures
        for path in write_batch_figures(episodes, args.plot):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
