"""How well the closed-loop surrogate's gradient predicts the true change of the metrics.

At a starting config (default: the paper's printed values, lambda = 5) and a batch of random
scenarios, this computes the surrogate's loss and its gradient in the log-parameters
(`sim.surrogate`, softmin decision), then steps each parameter by +-delta in log space and
measures, for each step:

- predicted: the first-order change of the surrogate loss, gradient . step;
- surrogate: the surrogate loss's actual change (the softmin closed loop);
- hard: the actual change of the same loss in the true closed loop (the planner's own
  decision, temperature 0);
- collisions: the change in the number of episodes with a footprint contact, and L_long: the
  change of the mean distance travelled (m), in the true closed loop.

It prints one row per step and, over all steps, how often the predicted sign matches each
actual change, and their correlation. Compile and run times are printed separately.

    python benchmarks/surrogate_gradient.py --n 16 --duration 10 --delta 0.5
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxpto  # noqa: E402
import sim  # noqa: E402
from sim.cli_options import CONFIGS  # noqa: E402
from sim.surrogate import episode_terms  # noqa: E402
from sim.tune import DEFAULT_NAMES  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--planner", default="pto3")
    parser.add_argument("--start", choices=tuple(CONFIGS), default="paper")
    parser.add_argument("--params", nargs="+", default=list(DEFAULT_NAMES))
    parser.add_argument("--n", type=int, default=16, help="scenarios")
    parser.add_argument("--duration", type=float, default=10.0, help="episode length, s")
    parser.add_argument("--behaviour", default="idm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--delta", type=float, default=0.5, help="log-parameter step")
    args = parser.parse_args()

    policy = jaxpto.Planner(CONFIGS[args.start](), args.planner).policy()
    scenarios = sim.random_scenarios(jax.random.key(args.seed), args.n,
                                     dataclasses.replace(sim.SETTINGS[args.behaviour], duration=args.duration))

    def run(log_values, scenarios, temperature):
        """Per-episode (loss, collided, L_long) of the closed loop at these log-parameters."""
        terms = episode_terms(log_values, scenarios, policy, temperature)
        return terms["total"], terms["collided"], terms["distance"]

    point = {n: jnp.log(jnp.asarray(getattr(policy.cfg, n), jnp.float64)) for n in args.params}
    timings = {}
    start = time.perf_counter()
    grad_fn = jaxpto.jit(jax.value_and_grad(lambda lv, s: jnp.mean(run(lv, s, sim.surrogate.TEMPERATURE)[0])))
    grad_fn = grad_fn.lower(point, scenarios).compile()
    soft_fn = jaxpto.jit(lambda lv, s: run(lv, s, sim.surrogate.TEMPERATURE)).lower(point, scenarios).compile()
    hard_fn = jaxpto.jit(lambda lv, s: run(lv, s, 0.0)).lower(point, scenarios).compile()
    timings["compile (3 programs)"] = time.perf_counter() - start
    start = time.perf_counter()
    loss0, grad = jax.block_until_ready(grad_fn(point, scenarios))
    timings["value and gradient"] = time.perf_counter() - start
    start = time.perf_counter()
    soft0 = jax.block_until_ready(soft_fn(point, scenarios))
    timings["soft forward"] = time.perf_counter() - start
    start = time.perf_counter()
    hard0 = jax.block_until_ready(hard_fn(point, scenarios))
    timings["hard forward"] = time.perf_counter() - start

    def summary(out):
        loss, collided, distance = (np.asarray(a) for a in out)
        return float(np.mean(loss)), int(np.sum(collided)), float(np.mean(distance))

    s0, h0 = summary(soft0), summary(hard0)
    print(f"{args.planner.upper()} from '{args.start}', {args.n} '{args.behaviour}' scenarios of {args.duration:g} s; "
          f"at the start: surrogate loss {s0[0]:.4f}, true-loop loss {h0[0]:.4f}, "
          f"{h0[1]} episodes with a collision, mean L_long {h0[2]:.1f} m")
    print("gradient d loss / d log(p): " + ", ".join(f"{n} {float(g):+.4g}" for n, g in grad.items()))
    print()
    print("| step | predicted d loss | surrogate d loss | true-loop d loss | d collisions (episodes) | d L_long mean (m) |")
    print("|---|---|---|---|---|---|")
    rows = []
    for n in args.params:
        for sign in (1.0, -1.0):
            shifted = dict(point, **{n: point[n] + sign * args.delta})
            s, h = summary(soft_fn(shifted, scenarios)), summary(hard_fn(shifted, scenarios))
            row = (float(grad[n]) * sign * args.delta, s[0] - s0[0], h[0] - h0[0], h[1] - h0[1], h[2] - h0[2])
            rows.append(row)
            print(f"| log {n} {'+' if sign > 0 else '-'}{args.delta:g} | {row[0]:+.4f} | {row[1]:+.4f} | "
                  f"{row[2]:+.4f} | {row[3]:+d} | {row[4]:+.2f} |")
    rows = np.asarray(rows)
    print()
    for j, what in ((1, "surrogate loss"), (2, "true-loop loss"), (3, "collisions")):
        moved = rows[:, j] != 0
        agree = np.mean(np.sign(rows[moved, 0]) == np.sign(rows[moved, j])) if moved.any() else float("nan")
        corr = np.corrcoef(rows[:, 0], rows[:, j])[0, 1] if np.ptp(rows[:, j]) > 0 else float("nan")
        print(f"predicted vs {what}: sign agrees in {100 * agree:.0f} % of {int(moved.sum())} steps that changed it, "
              f"correlation {corr:+.2f}")
    print()
    for name, seconds in timings.items():
        print(f"{name}: {seconds:.1f} s")


if __name__ == "__main__":
    main()
