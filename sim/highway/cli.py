"""`python -m sim highway`: jaxpto's drivers as the ego of highway-env, beside highway-env's own
IDM + MOBIL ego on the same seeds.

    python -m sim highway --planner pto3 pto6 --preset default reproduction --episodes 50 --density 1 2

For each driver and `vehicles_density`: the crash rate and the ego-at-fault rate with 95 %
Wilson intervals, mean speed, distance, lane changes and the step times (the policy's, the
adapter's own work, highway-env's). Every driver runs the same seeds seed .. seed + episodes - 1.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys

import numpy as np

from ..stats import format_rate, rate

BASELINE = "highway-idm"


def parse_args(argv=None) -> argparse.Namespace:
    from jaxpto.candidates import PRESETS

    from ..cli_options import CONFIGS, add_config_overrides, check_config_overrides
    from ..drivers import DRIVERS

    parser = argparse.ArgumentParser(
        prog="python -m sim highway",
        description="Drive the ego of highway-env's highway-v0 with jaxpto's planners (or baseline "
                    "drivers) and print crash rates with 95 %% Wilson intervals, ego-at-fault rates, "
                    f"speeds and step times beside highway-env's own IDM + MOBIL ego ('{BASELINE}').")
    parser.add_argument("--planner", nargs="+", choices=PRESETS + DRIVERS + (BASELINE,), default=["pto6"],
                        help=f"the drivers of the ego (default: pto6); '{BASELINE}', highway-env's own "
                             "IDM + MOBIL vehicle, always runs too")
    parser.add_argument("--preset", nargs="+", choices=tuple(CONFIGS), default=["default"],
                        help="the planners' parameters: 'default' (the safe formulation), 'reproduction' "
                             "(the paper's formulation, lambda = 5e5), 'paper' (lambda = 5); default: default")
    add_config_overrides(parser)
    parser.add_argument("--episodes", type=int, default=20, help="episodes per driver and density (default 20)")
    parser.add_argument("--density", type=float, nargs="+", default=[1.0, 2.0],
                        help="highway-env's vehicles_density, one or more (default: 1 2)")
    parser.add_argument("--seed", type=int, default=0, help="the first episode's seed (default 0)")
    parser.add_argument("--v-goal", type=float, default=22.5,
                        help="the ego's desired speed, m/s (default 22.5: the mean of highway-env's U(21, 24))")
    parser.add_argument("--lanes", type=int, default=3, help="lanes (default 3, jaxpto's road)")
    parser.add_argument("--vehicles", type=int, default=50, help="other vehicles (default 50)")
    parser.add_argument("--duration", type=float, default=40.0, help="episode length, s (default 40)")
    parser.add_argument("--stock-road", action="store_true",
                        help="run highway-env's own road code instead of the vectorised one (same traffic, slower)")
    parser.add_argument("--out", metavar="FILE.json", help="write per-episode metrics and summaries as JSON")
    parser.add_argument("--rerun", metavar="FILE.rrd",
                        help="write a Rerun recording of each jaxpto driver's first episode at the first density")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    check_config_overrides(parser, args)
    decided = {"v_goal": "--v-goal", "lanes": "the road (--lanes)"}     # by `drivers`
    for name in set(dict(args.overrides)) & set(decided):
        parser.error(f"--set {name}: the ego's {name} comes from {decided[name]}")
    for name in ("episodes", "lanes", "vehicles"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1")
    if not args.duration > 0 or not args.v_goal > 0 or min(args.density) <= 0:
        parser.error("--duration, --v-goal and --density must be > 0")
    return args


def drivers(args, road) -> dict:
    """label -> driver: each planner under each preset and each jaxpto baseline driver once
    (labels as `python -m sim`'s, `cli_options.select_runs`), on the road's lanes at --v-goal,
    then highway-env's IDM + MOBIL ego."""
    from ..cli_options import select_runs
    from .episode import HighwayEnvDriver
    from .frames import planner_config_for

    names = [name for name in args.planner if name != BASELINE]
    configure = lambda cfg: planner_config_for(road, cfg.replace(v_goal=args.v_goal))
    out = {run.label: run.policy for run in select_runs(names, args.preset, configure, args.overrides)}
    out[BASELINE] = HighwayEnvDriver(args.v_goal)
    return out


def summarise(episodes: list[dict]) -> dict:
    """Rates with 95 % Wilson intervals and means over the episodes' metrics (`episode_metrics`)."""
    column = lambda key: [e[key] for e in episodes]
    mean = lambda key: float(np.mean(column(key)))
    return dict(n=len(episodes), crashed=rate(column("crashed")), ev_at_fault=rate(column("ev_at_fault")),
                **{key: mean(key) for key in ("mean_speed", "distance", "lane_changes", "duration")},
                **{key: float(np.median(column(key))) for key in ("policy_ms", "adapter_ms", "env_ms")})


def table(summaries: dict) -> str:
    """Markdown table of summaries keyed by (driver label, density)."""
    lines = ["| ego driver | density | n | crash % [95% CI] | ego at fault % [95% CI] | mean speed m/s | "
             "distance m | lane changes | policy step ms | adapter ms | highway-env step ms |",
             "|" + "---|" * 11]
    for (label, density), s in summaries.items():
        lines.append(f"| {label} | {density:g} | {s['n']} | {format_rate(s['crashed'])} | {format_rate(s['ev_at_fault'])} | "
                     f"{s['mean_speed']:.1f} | {s['distance']:.0f} | {s['lane_changes']:.1f} | "
                     f"{'-' if np.isnan(s['policy_ms']) else format(s['policy_ms'], '.2f')} | "
                     f"{s['adapter_ms']:.2f} | {s['env_ms']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        from tqdm.auto import tqdm

        from .episode import HighwayEnvDriver, episode_log, episode_metrics, highway_config, make_env, run_episode
    except ImportError as err:
        print(f"error: {err}; `python -m sim highway` needs the highway extra: pip install -e '.[highway]'",
              file=sys.stderr)
        return 2
    import highway_env
    import jax

    jax.config.update("jax_enable_x64", True)
    results, summaries, recorded = [], {}, {}
    for density in args.density:
        env = make_env(highway_config(density, lanes=args.lanes, vehicles=args.vehicles, duration=args.duration))
        env.reset(seed=args.seed)
        selected = drivers(args, env.unwrapped.road)
        for label, driver in selected.items():
            episodes = []
            bar = tqdm(range(args.seed, args.seed + args.episodes), desc=f"{label} density {density:g}",
                       unit="episode", disable=args.no_progress)
            for seed in bar:
                record = bool(args.rerun) and label not in recorded and not isinstance(driver, HighwayEnvDriver)
                log = run_episode(env, driver, seed, vectorised=not args.stock_road, record=record)
                if record:
                    recorded[label] = episode_log(log, driver)
                episodes.append(dict(seed=seed, **episode_metrics(log)))
                bar.set_postfix(crashes=sum(e["crashed"] for e in episodes),
                                at_fault=sum(e["ev_at_fault"] for e in episodes))
            summaries[label, density] = summarise(episodes)
            results.append(dict(driver=label, density=density, summary=summaries[label, density], episodes=episodes))
        env.close()
    print(f"\nhighway-env {highway_env.__version__ if hasattr(highway_env, '__version__') else ''} highway-v0, "
          f"{args.lanes} lanes, {args.vehicles} vehicles, {args.duration:g} s, v_goal {args.v_goal:g} m/s, "
          f"seeds {args.seed}..{args.seed + args.episodes - 1}, {platform.processor() or platform.machine()}")
    print(table(summaries))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(args=vars(args), results=results, jax=jax.__version__), f, indent=2)
        print(f"\nwrote {args.out}")
    if recorded:
        from ..rerun_log import write_recording
        write_recording(recorded, args.rerun)
        print(f"wrote {args.rerun} (open it with: rerun {args.rerun})")
    return 0
