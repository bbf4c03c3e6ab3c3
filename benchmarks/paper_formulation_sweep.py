"""How far the paper's formulation can be tuned: its collision rate as its continuous
parameters move, in the true closed loop on random scenarios.

`python -m sim tune` (issue 15) tunes the paper's formulation from lambda = 5 and ends level
with lambda = 5e5. This sweep asks whether any point nearby does better: from the
reproduction preset (the paper's formulation, lambda = 5e5) it changes one or two of the
fields that tuning may move (the safety term's weight, ellipse, reach and discount; the
speed, lateral and acceleration weights; the acceleration bounds) by a large step each, and
then the one structural choice it cannot move, the number of perceived SVs (`n_perceived`, an
integer: 3 in the paper), with and without those steps. It runs each config on the same scenarios (default: 100 `idm` ones of seed 7, which neither
`tune`'s training batch, seed 0, nor its held-out batch, seed 1000, contains). It prints the
collision rates with 95 % Wilson intervals, the metric distributions, and the time of each
row (compile separately).

    python benchmarks/paper_formulation_sweep.py --n 100 [--rows LABEL ...]
"""

from __future__ import annotations

import argparse

import jax

from sim.batch_cli import usable_cores

jax.config.update("jax_num_cpu_devices", usable_cores())
jax.config.update("jax_enable_x64", True)

import jaxpto  # noqa: E402
import sim  # noqa: E402
from sim.stats import summarise, table  # noqa: E402
from sim.tune import BOUNDS  # noqa: E402

CONTACT_ZONE = {n: BOUNDS[n][1] for n in ("ell_a", "ell_b")}   # the ellipse enclosing the contact zone
SWEEP = {   # label -> overrides of PlannerConfig.reproduction()
    "lambda 5e5 (reproduction)": {},
    "lambda 5 (paper)": dict(safety_lambda=5.0),
    "lambda 5e7": dict(safety_lambda=5e7),
    "ellipse 7.92 x 2.83 (contact zone)": CONTACT_ZONE,
    "c 20 (reach)": dict(safety_c=20.0),
    "contact zone, c 20": dict(CONTACT_ZONE, safety_c=20.0),
    "gamma 500 (discount)": dict(safety_gamma=500.0),
    "q_v 1e4": dict(q_v=1e4),
    "q_py 1e2": dict(q_py=1e2),
    "r_a 2e3": dict(r_a=2e3),
    "a_max 1": dict(a_max=1.0),
    "a_min -4": dict(a_min=-4.0),
    # not a parameter that gradients reach: the perception's count (an integer), from 3 to 6,
    # alone and with the weights and ellipse moved as above
    "n_perceived 6": dict(n_perceived=6),
    "n_perceived 6, a 5.6": dict(n_perceived=6, ell_a=5.6),
    "n_perceived 6, a 7.92": dict(n_perceived=6, ell_a=CONTACT_ZONE["ell_a"]),
    "n_perceived 6, contact zone": dict(CONTACT_ZONE, n_perceived=6),
    "n_perceived 6, a 7.92, b 2.38, lambda 9.6e5 (tune's best)": dict(n_perceived=6, ell_a=CONTACT_ZONE["ell_a"],
                                                                       ell_b=2.38, safety_lambda=9.6e5),
    "n_perceived 9": dict(n_perceived=9),
    # long, narrow ellipses with 6 SVs: the barrier (h < c) stops reaching a car centred in
    # the next lane (4 m across) once 3 b < 4 m, so does the speed the 6 SVs cost come back?
    "n_perceived 6, a 7.92, b 1.0": dict(n_perceived=6, ell_a=CONTACT_ZONE["ell_a"], ell_b=1.0),
    "n_perceived 6, a 7.92, b 1.5": dict(n_perceived=6, ell_a=CONTACT_ZONE["ell_a"], ell_b=1.5),
    "n_perceived 6, a 5.6, b 1.2": dict(n_perceived=6, ell_a=5.6, ell_b=1.2),
    "n_perceived 6, a 12, b 1.2": dict(n_perceived=6, ell_a=12.0, ell_b=1.2),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--planner", default="pto3")
    parser.add_argument("--n", type=int, default=100, help="scenarios")
    parser.add_argument("--behaviour", default="idm")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--rows", nargs="+", metavar="LABEL", help="run only these rows (default: all)")
    args = parser.parse_args()
    unknown = sorted(set(args.rows or ()) - set(SWEEP))
    if unknown:
        parser.error(f"unknown --rows {unknown}; choose from {list(SWEEP)}")

    scenarios = sim.random_scenarios(jax.random.key(args.seed), args.n, sim.SETTINGS[args.behaviour])
    summaries = {}
    for label, overrides in SWEEP.items():
        if args.rows and label not in args.rows:
            continue
        cfg = jaxpto.PlannerConfig.reproduction().replace(**overrides)
        batch = sim.run_batch(scenarios, jaxpto.Planner(cfg, args.planner), progress=False)
        summaries[(f"{args.planner} {label}", args.behaviour)] = summarise(batch.metrics)
        print(f"{label}: {args.n} episodes in {batch.wall_s:.1f} s (compiled in {batch.compile_s:.1f} s)", flush=True)
    print(f"\nThe paper's formulation, {args.planner.upper()}, {args.n} '{args.behaviour}' scenarios of seed {args.seed}:")
    print(table(summaries))


if __name__ == "__main__":
    main()
