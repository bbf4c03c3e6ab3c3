"""The augmented Lagrangian in the Monte-Carlo runner, beside a committed run of the rows.

Runs a candidate set (--planner, default pto6) in the safe formulation with the separation
constraints imposed by the augmented Lagrangian (`SolverOptions(separation_method=
"augmented_lagrangian")`, weight --al-weight, margin --al-margin, active-set cap
--al-active-set-iter, SQP iterations --max-iter, on top of `PLANNER_OPTIONS`, the fallback batched) on
the first --n random scenarios of a committed `python -m sim batch` run of the default
(--reference, its seed and traffic setting), and prints both statistics tables and the paired
differences per episode. The default reproduced those committed runs' episodes bitwise
(docs/safe_step_cost.md) until `jaxpto.jit` turned to XLA's classic emitters; since then it
reproduces their contacts and fault, and their other metrics at round-off amplified by the
closed loop (README, "Evaluation at scale"), so they stand for the rows on the same
scenarios. Their episodes per second were measured on another day.
Run:  python benchmarks/separation_mc.py --reference results/batch_pto6_mixed_1000.json [--n 200]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

import jax
import numpy as np

METRICS = ("collisions", "ev_at_fault", "no_safe", "e_mean", "L_long", "A_mean", "P_LC", "P_safe")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", required=True, metavar="FILE.json", help="a `python -m sim batch --out` file")
    parser.add_argument("--planner", default="pto6")
    parser.add_argument("--n", type=int, default=200, help="how many of its first scenarios (default 200)")
    parser.add_argument("--al-weight", type=float, default=1e9)
    parser.add_argument("--al-active-set-iter", type=int, default=24)
    parser.add_argument("--al-margin", type=float, default=0.0)
    parser.add_argument("--al-pieces", type=int, default=None,
                        help="separation_al_pieces (default: the option's default)")
    parser.add_argument("--max-iter", type=int, default=None, help="SQP iterations per step (default: the planner's)")
    args = parser.parse_args(argv)
    with open(args.reference) as f:
        reference = json.load(f)
    setting, seed = reference["args"]["behaviour"], reference["args"]["seed"]
    key = f"{args.planner}/{setting}"
    if key not in reference["episodes"]:
        parser.error(f"{args.reference} has no run {key!r}; it has {sorted(reference['episodes'])}")
    if not 1 <= args.n <= reference["args"]["n"]:
        parser.error(f"--n must be in 1..{reference['args']['n']}, got {args.n}")

    jax.config.update("jax_num_cpu_devices", len(os.sched_getaffinity(0)))
    jax.config.update("jax_enable_x64", True)
    import jaxpto
    from jaxpto.planner import PLANNER_OPTIONS
    from sim.batch import run_batch
    from sim.random_scenarios import SETTINGS, random_scenarios
    from sim.stats import summarise, table

    options = dataclasses.replace(PLANNER_OPTIONS, separation_method="augmented_lagrangian",
                                  separation_al_weight=args.al_weight, qp_active_set_iter=args.al_active_set_iter,
                                  separation_al_margin=args.al_margin, max_iter=args.max_iter or PLANNER_OPTIONS.max_iter)
    if args.al_pieces is not None:
        options = dataclasses.replace(options, separation_al_pieces=args.al_pieces)
    scenarios = random_scenarios(jax.random.key(seed), reference["args"]["n"], SETTINGS[setting])
    scenarios = jax.tree.map(lambda a: np.asarray(a)[:args.n], scenarios)
    result = run_batch(scenarios, jaxpto.Planner(jaxpto.PlannerConfig(), args.planner, options=options).policy(),
                       progress=False)
    rows = {m: np.asarray(v)[:args.n] for m, v in reference["episodes"][key].items()}
    timing = reference["runs"][key]
    print(f"JAX {jax.__version__}, {result.n_devices} CPU devices; {args.planner.upper()} / {setting}, the first "
          f"{args.n} scenarios of seed {seed}; AL: {options}")
    print(f"AL: compiled in {result.compile_s:.1f} s, {args.n} episodes in {result.wall_s:.1f} s "
          f"({result.episodes_per_s:.3f} episodes/s); rows ({args.reference}, another day, "
          f"{timing['n_devices']} devices): {timing['episodes_per_s']:.3f} episodes/s\n")
    print(table({(f"{args.planner} rows", setting): summarise(rows),
                 (f"{args.planner} AL", setting): summarise(result.metrics)}))
    print("\n| metric | rows mean | AL mean | paired median AL - rows |\n|---|---|---|---|")
    for m in METRICS:
        a, b = rows[m].astype(float), np.asarray(result.metrics[m], float)
        print(f"| {m} | {a.mean():.4g} | {b.mean():.4g} | {np.median(b - a):+.4g} |")


if __name__ == "__main__":
    main()
