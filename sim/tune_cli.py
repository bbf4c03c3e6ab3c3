"""`python -m sim tune`: tune the planner's parameters with optax on random scenarios, then judge
the result on held-out ones.

    python -m sim tune --planner pto3 --start paper --train 16 --test 200 --out results/tune
    python -m sim tune --set n_perceived=6      # the start and the --compare presets changed

Tuning (`sim.tune`) descends the closed-loop surrogate's loss on a training batch (short
episodes, the softmin decision); the held-out report runs the tuned config, the starting one
and the --compare presets in the true closed loop (the planner's own decision, 20 s episodes,
`sim.run_batch`) on other scenarios of the same setting, and prints collision rates with 95 %
Wilson intervals and the metric distributions.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

import jax

from .batch_cli import usable_cores
from .cli_options import CONFIGS, add_config_overrides, check_config_overrides, describe_overrides, planner_config

HELD_OUT_SEED_OFFSET = 1000   # the held-out scenarios' seed: --seed + this (disjoint from training)


def parse_args(argv=None) -> argparse.Namespace:
    from jaxpto.candidates import PRESETS
    from jaxpto.config import TUNABLE

    from .random_scenarios import SETTINGS
    from .surrogate import SOFTNESS, TEMPERATURE, LossWeights
    from .tune import DEFAULT_NAMES, check_names

    parser = argparse.ArgumentParser(
        prog="python -m sim tune",
        description="Tune the planner's parameters by Adam on log-parameters, with gradients of a "
                    "differentiable closed-loop surrogate (softmin decision, smooth overlap penalty) "
                    "on random training scenarios; report on held-out scenarios in the true closed loop.")
    parser.add_argument("--planner", choices=PRESETS, default="pto3", help="candidate set (default pto3)")
    parser.add_argument("--start", choices=tuple(CONFIGS), default="paper",
                        help="the preset to start from (default 'paper': every value as printed, lambda = 5)")
    parser.add_argument("--compare", choices=tuple(CONFIGS), nargs="*", default=["reproduction"],
                        help="presets to report beside the tuned and the starting config (default: reproduction, lambda = 5e5)")
    parser.add_argument("--params", nargs="+", default=list(DEFAULT_NAMES), metavar="NAME",
                        help=f"PlannerConfig fields to tune (default: {' '.join(DEFAULT_NAMES)}; any of {', '.join(TUNABLE)})")
    parser.add_argument("--behaviour", choices=tuple(SETTINGS), default="idm", help="traffic setting (default idm)")
    parser.add_argument("--seed", type=int, default=0,
                        help=f"training scenarios' seed; the held-out ones use seed + {HELD_OUT_SEED_OFFSET} (default 0)")
    parser.add_argument("--train", type=int, default=16, help="training scenarios (default 16)")
    parser.add_argument("--train-duration", type=float, default=10.0, help="training episodes' length, s (default 10)")
    parser.add_argument("--test", type=int, default=200, help="held-out scenarios, 20 s episodes (default 200)")
    parser.add_argument("--iterations", type=int, default=70, help="Adam iterations (default 70)")
    parser.add_argument("--learning-rate", type=float, default=0.5, help="Adam's step on the log-parameters (default 0.5)")
    parser.add_argument("--temperature", type=float, default=TEMPERATURE,
                        help=f"the softmin decision's temperature, score units (default {TEMPERATURE:g})")
    parser.add_argument("--softness", type=float, default=SOFTNESS,
                        help=f"the overlap penalty's smoothing length, m (default {SOFTNESS:g})")
    default = LossWeights()
    parser.add_argument("--weights", type=float, nargs=3, default=list(default), metavar=("SPEED", "OVERLAP", "COMFORT"),
                        help=f"the loss's weights (default {' '.join(f'{w:g}' for w in default)})")
    add_config_overrides(parser)
    parser.add_argument("--out", metavar="DIR", help="write tuning.json (history, held-out results) and tuning.png into DIR")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    for name in ("train", "test", "iterations"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1")
    for name in ("train_duration", "learning_rate", "softness"):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be > 0")
    if not args.temperature >= 0 or min(args.weights) < 0:
        parser.error("--temperature and --weights must be >= 0")
    check_config_overrides(parser, args, [args.start, *args.compare])   # before any scenario is drawn or program compiled
    try:
        check_names(args.params, planner_config(args.start, args.overrides))
    except ValueError as err:
        parser.error(str(err))
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    jax.config.update("jax_num_cpu_devices", usable_cores())   # the held-out episodes: one per core
    jax.config.update("jax_enable_x64", True)     # this process computes in float64 throughout
    import jaxpto

    from .batch import run_batch
    from .random_scenarios import SETTINGS, random_scenarios
    from .stats import format_rate, summarise, table
    from .surrogate import LossWeights
    from .tune import tune

    begin = time.perf_counter()
    start_cfg = planner_config(args.start, args.overrides)
    policy = jaxpto.Planner(start_cfg, args.planner).policy()
    settings = SETTINGS[args.behaviour]
    train = random_scenarios(jax.random.key(args.seed), args.train,
                             dataclasses.replace(settings, duration=args.train_duration))
    print(f"jaxpto tune on {jax.devices()[0].platform.upper()} ({platform.processor() or platform.machine()}): "
          f"{args.planner.upper()} from preset '{args.start}'{describe_overrides(args.overrides)}, "
          f"{args.train} training scenarios of "
          f"{args.train_duration:g} s ('{args.behaviour}', seed {args.seed}), {args.iterations} Adam iterations "
          f"on log {', '.join(args.params)}", flush=True)

    def progress(i, loss, values):
        shown = ", ".join(f"{n} {v:.4g}" for n, v in values.items())
        print(f"  iteration {i:3d}  loss {loss:.4f}  at {shown}  ({time.perf_counter() - begin:.0f} s)", flush=True)

    result = tune(policy, train, args.params, iterations=args.iterations, learning_rate=args.learning_rate,
                  temperature=args.temperature, weights=LossWeights(*args.weights), softness=args.softness,
                  callback=progress)
    print(f"compiled the value-and-gradient program in {result.compile_s:.1f} s; {args.iterations} iterations "
          f"in {result.wall_s:.1f} s ({result.wall_s / args.iterations:.1f} s each). Best: iteration {result.best}, "
          f"loss {result.loss[result.best]:.4f} (start {result.loss[0]:.4f}): "
          + ", ".join(f"{n} = {v:.4g}" for n, v in result.best_values.items())
          + (" (no iteration improved on the start)" if result.best == 0 else ""), flush=True)

    held_out = random_scenarios(jax.random.key(args.seed + HELD_OUT_SEED_OFFSET), args.test, settings)
    configs = {"tuned": result.cfg, args.start: start_cfg}
    for preset in args.compare:
        configs.setdefault(preset, planner_config(preset, args.overrides))
    summaries, episodes, done = {}, {}, {}
    for name, cfg in configs.items():
        label = f"{args.planner} ({name})"
        if cfg in done:     # the same config as an earlier row (tuning kept the start): its results
            same, summaries[(label, args.behaviour)], episodes[label] = done[cfg]
            print(f"[{label.upper()}] held out: the same config as {same}")
            continue
        tuned_values = {n: getattr(cfg, n) for n in args.params}
        if cfg == start_cfg.replace(**tuned_values):    # the start's program, with other values
            batch = run_batch(held_out, policy, values=tuned_values, progress=not args.no_progress)
        else:
            batch = run_batch(held_out, jaxpto.Planner(cfg, args.planner), progress=not args.no_progress)
        summaries[(label, args.behaviour)] = summarise(batch.metrics)
        episodes[label] = {k: v.tolist() for k, v in batch.metrics.items()}
        done[cfg] = name, summaries[(label, args.behaviour)], episodes[label]
        print(f"[{label.upper()}] held out: {args.test} episodes in {batch.wall_s:.1f} s "
              f"(compiled in {batch.compile_s:.1f} s)", flush=True)
    print(f"\nHeld-out scenarios ('{args.behaviour}', seed {args.seed + HELD_OUT_SEED_OFFSET}), the true closed loop"
          + (f", every preset with{describe_overrides(args.overrides)}:" if args.overrides else ":"))
    print(table(summaries))
    tuned = summaries[(f"{args.planner} (tuned)", args.behaviour)]
    for preset in args.compare:
        other = summaries[(f"{args.planner} ({preset})", args.behaviour)]
        print(f"tuned vs '{preset}': collisions {format_rate(tuned['collision'])} % against "
              f"{format_rate(other['collision'])} %; median L_long {tuned['L_long']['median']:.1f} against "
              f"{other['L_long']['median']:.1f} m")
    total = time.perf_counter() - begin
    print(f"total {total:.0f} s ({total / 60:.1f} min)")
    if args.out:
        from .plots import tuning_figure
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "tuning.json", "w") as f:
            json.dump(dict(args=vars(args), jax=jax.__version__, device=str(jax.devices()[0]), total_s=total,
                           tuning=dict(names=result.names, best=result.best, best_values=result.best_values,
                                       loss=result.loss.tolist(), compile_s=result.compile_s, wall_s=result.wall_s,
                                       values={k: v.tolist() for k, v in result.values.items()},
                                       terms={k: v.tolist() for k, v in result.terms.items()},
                                       gradient={k: v.tolist() for k, v in result.gradient.items()}),
                           held_out={f"{k[0]}/{k[1]}": v for k, v in summaries.items()}, episodes=episodes),
                      f, indent=1)
        print(f"wrote {out / 'tuning.json'}\nwrote {tuning_figure(result, out / 'tuning.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
