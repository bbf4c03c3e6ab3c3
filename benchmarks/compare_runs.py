"""Two `python -m sim batch --out` runs on the same scenarios, side by side, with paired differences.

Each FILE:RUN names a run of a file (RUN as the file's keys, planner/setting, e.g.
`pto3/mixed`; without it, the file's only run). Both must have the same seed, traffic setting
(the key's second part), SV count and duration;
a larger batch begins with a smaller one (`sim.random_scenarios`), so their first --n
episodes (default: the smaller run's) are the same scenarios. Prints the statistics table of
each (`sim.stats.table`: rates with 95 % Wilson intervals) and, per metric, both means and
the median of the paired per-episode difference, and how many episodes have the EV at fault
in one run and not in the other.

Run:  python benchmarks/compare_runs.py results/batch_pto3_mixed_1000.json:pto3/mixed variant.json
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from sim.stats import summarise, table

METRICS = ("contacts", "ev_at_fault", "no_safe", "e_mean", "L_long", "A_mean", "P_LC", "P_safe")
SAME = ("seed", "n_svs", "duration")


def load(spec: str, parser: argparse.ArgumentParser):
    """(label, args, setting, episodes {metric: (n,) array}) of FILE[:RUN]."""
    path, _, key = spec.partition(":")
    with open(path) as f:
        data = json.load(f)
    runs = data["episodes"]
    if not key and len(runs) == 1:
        key = next(iter(runs))
    if key not in runs:
        parser.error(f"{path} has runs {sorted(runs)}: name one as {path}:RUN")
    planner, _, setting = key.partition("/")
    return f"{planner} [{pathlib.Path(path).stem}]", data["args"], setting, {m: np.asarray(v, float) for m, v in runs[key].items()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", metavar="FILE[:RUN]")
    parser.add_argument("second", metavar="FILE[:RUN]")
    parser.add_argument("--n", type=int, default=None, help="the first n episodes of both (default: all of the smaller)")
    args = parser.parse_args(argv)
    (label_a, args_a, setting, a), (label_b, args_b, setting_b, b) = load(args.first, parser), load(args.second, parser)
    differ = [k for k in SAME if args_a.get(k) != args_b.get(k)] + (["setting"] if setting != setting_b else [])
    if differ:
        parser.error(f"the runs are not on the same scenarios: they differ in {differ}")
    common = min(len(a["contacts"]), len(b["contacts"]))      # episodes both runs have
    n = common if args.n is None else args.n
    if not 1 <= n <= common:
        parser.error(f"--n must be in 1..{common}")
    a, b = ({m: v[:n] for m, v in e.items()} for e in (a, b))
    print(f"the first {n} scenarios of seed {args_a['seed']}, setting {setting!r}\n")
    print(table({(label_a, setting): summarise(a), (label_b, setting): summarise(b)}))
    print("\n| metric | first mean | second mean | paired median second - first |\n|---|---|---|---|")
    for m in METRICS:
        print(f"| {m} | {a[m].mean():.4g} | {b[m].mean():.4g} | {np.median(b[m] - a[m]):+.4g} |")
    only_a = np.flatnonzero((a["ev_at_fault"] > 0) & (b["ev_at_fault"] == 0))
    only_b = np.flatnonzero((b["ev_at_fault"] > 0) & (a["ev_at_fault"] == 0))
    listed = lambda index: f"{index.size} episodes" + (f" {index.tolist()}" if index.size <= 20 else "")  # noqa: E731
    print(f"\nEV at fault in the first only: {listed(only_a)}; in the second only: {listed(only_b)}")


if __name__ == "__main__":
    main()
