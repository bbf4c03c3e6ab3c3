"""A/B in one process: this checkout's planner step and closed-loop episode against an
earlier git revision's.

The revision's `jaxpto` and `sim` are exported (`git archive`) into a temporary directory
as the packages `jaxpto_prev` and `sim_prev` and imported beside this checkout's, so both run
in the same process on the same machine state. Timed, alternating between the two in
blocks to spread the machine's drift over both:

    step     the PTO6 planning step (`Planner.step`, compiled, called from Python,
             warm-started step by step) on the planning problems of the paper's scenario
    episode  the whole 20 s PTO6 episode (`sim.run_episode`, compiled program, T_solve off)

in the paper's formulation (`--preset reproduction`, the default) or the safe one
(`--preset default`, `PlannerConfig()`; both revisions must have it).

Both versions must keep the public calls `Planner(cfg, name)`, `.init`, `.step`,
`sim.paper_scenario`, `sim.run_episode(scenario, planner, time_steps=False)`.
Run:  python benchmarks/ab_release.py [--against HEAD~1] [--planner pto6] [--preset reproduction] [--blocks 10]
"""

from __future__ import annotations

import argparse
import importlib
import io
import pathlib
import re
import subprocess
import sys
import tarfile
import tempfile
import time

import jax
import numpy as np

import jaxpto
import sim

jax.config.update("jax_enable_x64", True)   # the previous releases switched it on at import

ROOT = pathlib.Path(__file__).resolve().parents[1]


def import_revision(revision: str):
    """(jaxpto, sim) of `revision` as the modules jaxpto_prev, sim_prev."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision, "jaxpto", "sim"],
                             capture_output=True, check=True).stdout
    target = pathlib.Path(tempfile.mkdtemp(prefix="jaxpto_ab_"))
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(target, filter="data")
    for package in ("jaxpto", "sim"):
        (target / package).rename(target / f"{package}_prev")
    for path in target.rglob("*.py"):
        text = re.sub(r"\b(import|from) (jaxpto|sim)\b", r"\1 \2_prev", path.read_text())
        path.write_text(text.replace("jaxpto.", "jaxpto_prev.") if "import jaxpto_prev" in text else text)
    sys.path.insert(0, str(target))
    return importlib.import_module("jaxpto_prev"), importlib.import_module("sim_prev")


def preset_config(jaxpto_module, preset: str):
    """`preset` "default": `PlannerConfig()`; "reproduction": the paper's formulation with
    lambda = 5e5, `PlannerConfig.reproduction()`, which a release before the safe formulation
    called `PlannerConfig()`."""
    config = jaxpto_module.PlannerConfig
    if preset == "default":
        return config()
    return config.reproduction() if hasattr(config, "reproduction") else config()


def step_times(jaxpto_module, name: str, preset: str, ego, svs) -> np.ndarray:
    """Wall time (s) of each planning step on the recorded problems, after a compiling call."""
    planner = jaxpto_module.Planner(preset_config(jaxpto_module, preset), name)
    memory = planner.init(ego[0])
    jax.block_until_ready(planner.step(memory, ego[0], svs[0]))
    times = np.empty(len(ego))
    for k, (x, s) in enumerate(zip(ego, svs)):
        start = time.perf_counter()
        plan, memory = planner.step(memory, x, s)
        jax.block_until_ready(plan.u0)
        times[k] = time.perf_counter() - start
    return times


def episode_time(jaxpto_module, sim_module, name: str, preset: str) -> float:
    planner = jaxpto_module.Planner(preset_config(jaxpto_module, preset), name)
    return sim_module.run_episode(sim_module.paper_scenario(), planner, time_steps=False).episode_wall_s


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", default="HEAD~1", help="git revision to compare with (default HEAD~1)")
    parser.add_argument("--planner", default="pto6")
    parser.add_argument("--preset", default="reproduction", choices=("reproduction", "default"))
    parser.add_argument("--blocks", type=int, default=10, help="alternating blocks of each measurement")
    args = parser.parse_args(argv)
    jaxpto_prev, sim_prev = import_revision(args.against)
    log = sim.run_episode(sim.paper_scenario(), jaxpto.Planner(preset_config(jaxpto, args.preset), args.planner),
                          time_steps=False)
    ego, svs = log.ego[:-1], log.svs[:-1]
    versions = {"this checkout": (jaxpto, sim), args.against: (jaxpto_prev, sim_prev)}
    steps = {v: [] for v in versions}
    episodes = {v: [] for v in versions}
    for v, (j, s) in versions.items():               # compile both before timing
        step_times(j, args.planner, args.preset, ego[:2], svs[:2])
        episode_time(j, s, args.planner, args.preset)
    for block in range(args.blocks):
        for v, (j, s) in (versions.items() if block % 2 == 0 else reversed(versions.items())):
            steps[v].append(step_times(j, args.planner, args.preset, ego, svs))
            episodes[v].append(episode_time(j, s, args.planner, args.preset))
    print(f"{args.planner.upper()} ({args.preset} preset) on the paper's scenario, JAX {jax.__version__} on {jax.devices()[0]}, "
          f"{args.blocks} alternating blocks ({len(ego)} steps, 1 episode each)\n")
    print("| version | step median ms | step p90 ms | episode median s |")
    print("|---|---|---|---|")
    for v in versions:
        t = np.concatenate(steps[v]) * 1e3
        print(f"| {v} | {np.median(t):.3f} | {np.percentile(t, 90):.3f} | {np.median(episodes[v]):.3f} |")
    (a, b) = versions
    step_ratio = np.median(np.concatenate(steps[a])) / np.median(np.concatenate(steps[b]))
    print(f"\nthis checkout / {b}: step {step_ratio:.3f}x, episode {np.median(episodes[a]) / np.median(episodes[b]):.3f}x")


if __name__ == "__main__":
    main()
