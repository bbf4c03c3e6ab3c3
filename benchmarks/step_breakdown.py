"""Where a PTO6 planning step's time goes, in the paper's formulation and the safe one.

On `plan_step.py`'s recorded problems (the paper's scenario as the paper formulation's EV
drives it), each formulation's planner runs step by step in its default mode, and the pieces
of its first SQP iteration are timed on their own, each batched over the six candidates as
the planner batches them (per-step medians, ms, compile excluded):

    step           the whole planning step (`Planner.step`)
    linearise      `sqp.linearise` where the SQP starts (the warm start through
                   `sqp.initial_point`): the GGN model and the QP
    merit          `sqp.merit_terms` there (one trial point of the line search)
    active set     `active_set.solve` on the first QP, warm-started, capped at
                   `qp_active_set_iter`; with the largest iteration count over the six
                   candidates (the batch runs that many) and how often all six converge
    interior pt.   `interior_point.solve` on the six first QPs (the fallback when the active
                   set fails), and on one of them unbatched (the serial fallback's cost),
                   capped at `qp_max_iter`; with the largest iteration count of the six

Run:  python benchmarks/step_breakdown.py [--steps 100]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxpto
from jaxpto import active_set, interior_point, sqp
from plan_step import record_problems, time_planner
from qp_convergence import at_first_point, record_first_qps

jax.config.update("jax_enable_x64", True)   # this script calls jaxpto's traceable internals (jaxpto.precision)


def median_ms(fn, calls) -> tuple[float, list]:
    """Median wall time (ms) of fn(*args) over the argument tuples, after one compiling call,
    and the outputs of those calls."""
    jax.block_until_ready(fn(*calls[0]))
    times, outputs = [], []
    for args in calls:
        start = time.perf_counter()
        outputs.append(jax.block_until_ready(fn(*args)))
        times.append(time.perf_counter() - start)
    return float(np.median(times)) * 1e3, outputs


def breakdown(planner: jaxpto.Planner, ego, svs) -> str:
    cfg, opts = planner.cfg, planner.options
    bd = sqp.Bounds.of(cfg)
    step_times, _ = time_planner(planner, ego, svs)
    memories, memory = [], planner.init(ego[0])
    for x, s in zip(ego, svs):
        memories.append(memory)
        _, memory = planner.step(memory, x, s)
    calls = [(m, jnp.asarray(x), jnp.asarray(s)) for m, x, s in zip(memories, ego, svs)]
    linearise, _ = median_ms(at_first_point(planner, lambda xs, us, p: sqp.linearise(xs, us, p, cfg, opts, bd)), calls)
    merit, _ = median_ms(at_first_point(planner, lambda xs, us, p: sqp.merit_terms(xs, us, p, cfg, bd, opts)), calls)

    qps, warm = record_first_qps(planner, ego, svs)
    step_k = lambda tree, k: jax.tree.map(lambda a: a[k], tree)
    steps = range(qps.Q.shape[0])
    active = jaxpto.jit(jax.vmap(lambda q, y: active_set.solve(q, y, opts.qp_active_set_iter, opts.qp_tol)))
    interior = jaxpto.jit(jax.vmap(lambda q: interior_point.solve(q, opts.qp_max_iter, opts.qp_tol)))
    interior_one = jaxpto.jit(lambda q: interior_point.solve(q, opts.qp_max_iter, opts.qp_tol))
    t_active, solutions = median_ms(active, [(step_k(qps, k), step_k(warm, k)) for k in steps])
    slowest = np.median([np.max(s.iterations) for s in solutions])
    all_converged = 100.0 * np.mean([bool(np.all(s.converged)) for s in solutions])
    t_interior, interior_solutions = median_ms(interior, [(step_k(qps, k),) for k in steps])
    t_interior_one, _ = median_ms(interior_one, [(step_k(step_k(qps, k), 0),) for k in steps])
    interior_iterations = np.median([np.max(s.iterations) for s in interior_solutions])
    return (f"| {'safe' if cfg.safe else 'paper'} | {np.median(step_times) * 1e3:.2f} | {linearise:.2f} | {merit:.2f} "
            f"| {t_active:.2f} | {slowest:.0f} | {all_converged:.0f} | {t_interior:.2f} | {t_interior_one:.2f} "
            f"| {interior_iterations:.0f} |")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="planning problems in the sequence")
    args = parser.parse_args(argv)
    ego, svs = record_problems(args.steps)
    print(f"PTO6, {len(ego)} planning problems of the paper's scenario; JAX {jax.__version__} on {jax.devices()[0]}; "
          f"per-step medians in ms, six candidates batched\n")
    print("| formulation | step | linearise | merit | active set | its iterations (slowest of 6) "
          "| steps all 6 converge % | interior pt. x6 | interior pt. x1 | its iterations (slowest of 6) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for cfg in (jaxpto.PlannerConfig.reproduction(), jaxpto.PlannerConfig()):
        print(breakdown(jaxpto.Planner(cfg, "pto6"), ego, svs), flush=True)


if __name__ == "__main__":
    main()
