"""Closed-loop episodes per second against the batch size and the number of devices.

For each number of (host) devices D and chunk size C (scenarios per compiled call, a
multiple of D), `sim.run_batch` runs `--chunks-per-run` chunks of random scenarios (20 s)
(traffic setting `--behaviour`) with the planner in the paper's formulation
(`PlannerConfig.reproduction()`, default options) and reports the compile time and
the episodes per second of the compiled runs. Host devices are XLA's CPU device split
(`--xla_force_host_platform_device_count`): each D runs in a fresh subprocess. On a GPU
machine run it with `--host-devices 1` (JAX then uses the GPU) and larger `--chunks`.

Run:  python benchmarks/batch_episodes.py [--planner pto6] [--host-devices 1,2] [--chunks 1,2,4,8]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys


def measure(args) -> None:
    """In this process: one JSON line per chunk size."""
    import jax

    import jaxpto
    from sim.batch import run_batch
    from sim.random_scenarios import SETTINGS, random_scenarios

    planner = jaxpto.Planner(jaxpto.PlannerConfig.reproduction(), args.planner)
    D = jax.device_count()
    for per_device in (int(c) for c in args.chunks.split(",")):
        C = per_device * D
        settings = dataclasses.replace(SETTINGS[args.behaviour], duration=args.duration)
        scenarios = random_scenarios(jax.random.key(args.seed), C * args.chunks_per_run, settings)
        r = run_batch(scenarios, planner, chunk_size=C, progress=False)
        print(json.dumps(dict(devices=D, platform=jax.devices()[0].platform, chunk=C, n=r.n,
                              compile_s=r.compile_s, wall_s=r.wall_s, eps=r.episodes_per_s)), flush=True)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--planner", default="pto6")
    parser.add_argument("--behaviour", default="mixed")
    parser.add_argument("--host-devices", default="1,2", help="comma-separated device counts")
    parser.add_argument("--chunks", default="1,2,4,8", help="chunk sizes per device")
    parser.add_argument("--chunks-per-run", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=20.0, help="episode length (s)")
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.measure:
        return measure(args)
    rows = []
    for D in (int(d) for d in args.host_devices.split(",")):
        env = dict(os.environ)
        if D > 1:
            env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={D}".strip()
        cmd = [sys.executable, __file__, "--measure", "--planner", args.planner, "--behaviour", args.behaviour,
               "--chunks", args.chunks, "--chunks-per-run", str(args.chunks_per_run), "--seed", str(args.seed),
               "--duration", str(args.duration)]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        rows += [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    base = next((r["eps"] for r in rows if r["devices"] == 1 and r["chunk"] == 1), None)
    print(f"{args.planner.upper()}, {args.duration:g} s episodes ({round(args.duration * 10)} steps), traffic '{args.behaviour}', {os.cpu_count()} CPU cores\n")
    print("| devices | chunk (scenarios) | episodes | compile s | run s | episodes/s | s/episode | vs 1 device, chunk 1 |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        ratio = f"{r['eps'] / base:.2f}x" if base else "-"
        print(f"| {r['devices']} {r['platform']} | {r['chunk']} | {r['n']} | {r['compile_s']:.1f} | {r['wall_s']:.1f} | "
              f"{r['eps']:.3f} | {1 / r['eps']:.2f} | {ratio} |")


if __name__ == "__main__":
    main()
