"""How often the QP methods solve the planner's QPs, in the paper's formulation and the safe one.

The planning problems are `plan_step.py`'s (every step of a PTO6 episode of the paper's
scenario). The planner runs on them step by step in its default mode; before each step, the
first QP of every candidate (`sqp.linearise` at the candidate's warm start, the previous plan
shifted) is recorded with the multipliers the active-set method is warm-started from. Each
recorded QP is then solved by

    active set x12   `active_set.solve` warm-started, capped at 12 iterations (the planner's
                     `qp_active_set_iter`: beyond it the interior-point fallback runs)
    active set x60   the same with 60 iterations (does a longer budget help?)
    interior point   `interior_point.solve`, cold, capped at 40 iterations

and the rows say how many converged (to the planner's qp_tol) and in how many iterations.
A QP is "infeasible" when the interior point's converged solution violates a soft inequality
(by more than 1e-6 in total): its linearised separation rows (or state bounds) cannot all be
met within the input bounds, so the exact penalty's solution violates some. A QP the interior
point does not solve is counted in neither column (the QPs column counts it).

Run:  python benchmarks/qp_convergence.py [--steps 100] [--planner pto6]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import jaxpto
from jaxpto import active_set, interior_point, sqp
from jaxpto.ocp import ocp_params
from jaxpto.planner import PLANNER_OPTIONS
from plan_step import record_problems

jax.config.update("jax_enable_x64", True)   # this script calls jaxpto's traceable internals (jaxpto.precision)

INFEASIBLE_VIOLATION = 1e-6


def record_first_qps(planner: jaxpto.Planner, ego, svs):
    """The first QP of every candidate at every step (StageQP with leading axes (K, B)) and
    the multipliers each is warm-started from (StageVectors, (K, B, ...))."""
    cfg, opts = planner.cfg, planner.options
    targets = jnp.asarray(planner.targets)
    bd = sqp.Bounds.of(cfg)

    @jax.jit
    def first_qps(memory, x, s):
        params = ocp_params(x, s, targets[:, 0], targets[:, 1], cfg)

        def one(y_goal, v_ref, xs, us):     # the QP `sqp.solve` starts with
            own = params._replace(y_goal=y_goal, v_ref=v_ref)
            return sqp.linearise(*sqp.initial_point(own, xs, us, bd), own, cfg, opts, bd)[1]

        return jax.vmap(one)(targets[:, 0], targets[:, 1], memory.x, memory.u)

    memory = planner.init(ego[0])
    qps, warm = [], []
    for x, s in zip(ego, svs):
        qps.append(first_qps(memory, jnp.asarray(x), jnp.asarray(s)))
        warm.append(memory.multipliers)
        _, memory = planner.step(memory, x, s)
    stack = lambda trees: jax.tree.map(lambda *a: jnp.stack(a), *trees)
    return stack(qps), stack(warm)


def solve_all(qps, warm, tol: float):
    """{method: QPSolution} over the flattened (K * B) QPs."""
    flat = lambda tree: jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:]), tree)
    qps, warm = flat(qps), flat(warm)
    active = lambda cap: jax.jit(jax.vmap(lambda q, y: active_set.solve(q, y, cap, tol)))(qps, warm)
    return {"active set x12": active(PLANNER_OPTIONS.qp_active_set_iter), "active set x60": active(60),
            "interior point": jax.jit(jax.vmap(lambda q: interior_point.solve(q, 40, tol)))(qps)}


def report(formulation: str, solutions) -> list[str]:
    reference = solutions["interior point"]
    known = np.asarray(reference.converged)            # where the interior point says which it is
    infeasible = known & (np.asarray(reference.violation) > INFEASIBLE_VIOLATION)
    feasible = known & ~infeasible
    rows = []
    for method, sol in solutions.items():
        converged, iterations = np.asarray(sol.converged), np.asarray(sol.iterations)
        pct = lambda mask: f"{100 * converged[mask].mean():.1f} ({mask.sum()})" if mask.any() else "-"
        its = (f"{np.median(iterations[converged]):.0f} / {np.percentile(iterations[converged], 90):.0f}"
               if converged.any() else "-")
        rows.append(f"| {formulation} | {method} | {converged.size} | {100 * converged.mean():.1f} | "
                    f"{pct(feasible)} | {pct(infeasible)} | {its} |")
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="planning problems in the sequence")
    parser.add_argument("--planner", default="pto6")
    args = parser.parse_args(argv)
    ego, svs = record_problems(args.steps)
    print(f"the first QP of every {args.planner.upper()} candidate at {len(ego)} steps of the paper's "
          f"scenario; tol {PLANNER_OPTIONS.qp_tol:g}; JAX {jax.__version__} on {jax.devices()[0]}\n")
    print("| formulation | method | QPs | converged % | of the feasible QPs % (n) | of the infeasible QPs % (n) "
          "| iterations median / p90 (converged) |")
    print("|---|---|---|---|---|---|---|")
    for formulation, cfg in (("paper's", jaxpto.PlannerConfig.reproduction()), ("safe", jaxpto.PlannerConfig())):
        planner = jaxpto.Planner(cfg, args.planner)
        solutions = solve_all(*record_first_qps(planner, ego, svs), PLANNER_OPTIONS.qp_tol)
        print("\n".join(report(formulation, solutions)), flush=True)


if __name__ == "__main__":
    main()
