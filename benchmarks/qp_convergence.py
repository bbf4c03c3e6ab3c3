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
For the safe formulation a line then says which separation rows the infeasible QPs violate
at the interior point's solution: a lane's leader or follower (`perception.perceive_lanes`
lists them leader first, lane by lane), from which stage on, and how many of those QPs
already violate a row at their linearisation point; whose lane's leader it is (the EV's own
lane, the candidate's target lane, another); how many of their linearisation points violate a
row by more than the decision's tolerance (a candidate the decision rejected at the step
before); and how many stay infeasible with the rows' penalty 100 times larger (the others are
infeasible only because the penalty is not exact for them).

The states are those of the paper's EV (`--states paper`, the default: PTO6 in the paper's
formulation, which drives inside the RSS distance for 61 of its 201 steps) or the safe EV's
own (`--states safe`: PTO6 in the safe formulation, which keeps it).
A QP is "infeasible" when the interior point's converged solution violates a soft inequality
(by more than 1e-6 in total): its linearised separation rows (or state bounds) cannot all be
met within the input bounds, so the exact penalty's solution violates some. A QP the interior
point does not solve is counted in neither column (the QPs column counts it).

Run:  python benchmarks/qp_convergence.py [--steps 100] [--planner pto6] [--states paper|safe]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import jaxpto
from jaxpto import active_set, interior_point, sqp
from jaxpto.ocp import ocp_params
from jaxpto.planner import PLANNER_OPTIONS, SEPARATION_TOL
from jaxpto.road import lane_index
from plan_step import record_problems

jax.config.update("jax_enable_x64", True)   # this script calls jaxpto's traceable internals (jaxpto.precision)

INFEASIBLE_VIOLATION = 1e-6


def at_first_point(planner: jaxpto.Planner, piece):
    """A compiled function of (memory, x, svs): piece(xs, us, params) for every candidate at
    the point `sqp.solve` starts from (its warm start, through `sqp.initial_point`), vmapped
    as the planner's candidates are (params as `ocp_params` builds them: in the safe
    formulation with the separation constraints' SVs)."""
    cfg, targets = planner.cfg, jnp.asarray(planner.targets)
    bd = sqp.Bounds.of(cfg)

    @jaxpto.jit
    def run(memory, x, svs):
        params = ocp_params(x, svs, targets[:, 0], targets[:, 1], cfg)

        def one(y_goal, v_ref, xs, us):
            own = params._replace(y_goal=y_goal, v_ref=v_ref)
            return piece(*sqp.initial_point(own, xs, us, bd), own)

        return jax.vmap(one)(targets[:, 0], targets[:, 1], memory.x, memory.u)

    return run


def record_first_qps(planner: jaxpto.Planner, ego, svs):
    """The first QP of every candidate at every step (StageQP with leading axes (K, B)) and
    the multipliers each is warm-started from (StageVectors, (K, B, ...))."""
    cfg, opts = planner.cfg, planner.options
    bd = sqp.Bounds.of(cfg)
    first_qps = at_first_point(planner, lambda xs, us, p: sqp.linearise(xs, us, p, cfg, opts, bd)[1])

    memory = planner.init(ego[0])
    qps, warm = [], []
    for x, s in zip(ego, svs):
        qps.append(first_qps(memory, jnp.asarray(x), jnp.asarray(s)))
        warm.append(memory.multipliers)
        _, memory = planner.step(memory, x, s)
    stack = lambda trees: jax.tree.map(lambda *a: jnp.stack(a), *trees)
    return stack(qps), stack(warm)


def flat(tree):
    """The (K, B, ...) leaves of a pytree as (K * B, ...)."""
    return jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:]), tree)


def infeasible_qps(reference):
    """(K * B,) bool: the QPs whose interior-point solution converged and violates a soft
    inequality (reference: the interior point's QPSolution over the flattened QPs)."""
    return np.asarray(reference.converged) & (np.asarray(reference.violation) > INFEASIBLE_VIOLATION)


def solve_all(qps, warm, tol: float):
    """{method: QPSolution} over the flattened (K * B) QPs."""
    qps, warm = flat(qps), flat(warm)
    active = lambda cap: jaxpto.jit(jax.vmap(lambda q, y: active_set.solve(q, y, cap, tol)))(qps, warm)
    return {"active set x12": active(PLANNER_OPTIONS.qp_active_set_iter), "active set x60": active(60),
            "interior point": jaxpto.jit(jax.vmap(lambda q: interior_point.solve(q, 40, tol)))(qps)}


def report(formulation: str, solutions) -> list[str]:
    reference = solutions["interior point"]
    known = np.asarray(reference.converged)            # where the interior point says which it is
    infeasible = infeasible_qps(reference)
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


def violated_rows(qps, reference, ego, planner: jaxpto.Planner) -> list[str]:
    """Which separation rows the infeasible QPs violate at the interior point's solution,
    whose lane's leader that is, and how violated their linearisation points already are."""
    infeasible = infeasible_qps(reference)
    if not infeasible.any():
        return ["no infeasible QP"]
    C, lower, x = np.asarray(flat(qps.C)), np.asarray(flat(qps.c_lower)), np.asarray(reference.x)
    violation = np.maximum(lower - np.einsum("bkmi,bki->bkm", C, x), 0.0)[infeasible] > INFEASIBLE_VIOLATION
    leaders = violation[:, :, 0::2].any(1)                          # (n, L): per lane, right to left
    leader, follower = leaders.any(1), violation[:, :, 1::2].any((1, 2))
    first = np.argmax(violation.any(2), axis=1)                   # stage index, 1..N
    start = np.maximum(lower[infeasible][:, 1:].max((1, 2)), 0.0)   # -g at the linearisation point
    # the EV's lane and each candidate's target lane, as indices into those slots
    lanes = planner.cfg.lanes
    B = len(planner.targets)
    own = np.repeat(np.asarray(lane_index(np.asarray(ego)[:, 1], lanes)), B)[infeasible]
    target = np.tile(np.asarray(lane_index(np.asarray(planner.targets)[:, 0], lanes)), len(ego))[infeasible]
    rows = np.arange(leaders.shape[0])
    own_leader = leaders[rows, own]
    target_leader = leaders[rows, target] & ~own_leader
    return [f"the {infeasible.sum()} infeasible QPs violate a leader's row in {leader.sum()} and a "
            f"follower's in {follower.sum()}, from stage {np.median(first):.0f} on (median; p10 "
            f"{np.percentile(first, 10):.0f}, p90 {np.percentile(first, 90):.0f}, of "
            f"{lower.shape[1] - 1}); {(start > 0).sum()} of them violate a row at their linearisation point",
            f"the violated leaders: the EV's own lane's in {own_leader.sum()}, else the candidate's target "
            f"lane's in {target_leader.sum()}, else another's in {(leader & ~own_leader & ~target_leader).sum()}",
            f"at their linearisation point (the candidate's warm start) {(start > SEPARATION_TOL).sum()} violate a "
            f"row by more than the decision's SEPARATION_TOL = {SEPARATION_TOL:g} (-g; median {np.median(start):.3g})"]


def stay_infeasible(qps, reference, scale: float) -> str:
    """How many of the infeasible QPs stay infeasible with their rows' penalty times `scale`
    (the rest were infeasible only because the penalty is not exact for them)."""
    qps, infeasible = flat(qps), infeasible_qps(reference)
    scaled = qps._replace(c_penalty=qps.c_penalty * scale)
    sol = jaxpto.jit(jax.vmap(lambda q: interior_point.solve(q, 60, PLANNER_OPTIONS.qp_tol)))(scaled)
    still = np.asarray(sol.violation)[infeasible] > INFEASIBLE_VIOLATION
    return (f"with the separation penalty x{scale:g}, {still.sum()} of the {infeasible.sum()} stay infeasible "
            f"(the interior point, 60 iterations: {100 * np.asarray(sol.converged)[infeasible].mean():.1f} % converged)")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="planning problems in the sequence")
    parser.add_argument("--planner", default="pto6")
    parser.add_argument("--states", choices=("paper", "safe"), default="paper",
                        help="whose closed loop the states come from: PTO6 in the paper's formulation or the safe one")
    args = parser.parse_args(argv)
    driver = {"paper": jaxpto.PlannerConfig.reproduction(), "safe": jaxpto.PlannerConfig()}[args.states]
    ego, svs = record_problems(args.steps, driver)
    print(f"the first QP of every {args.planner.upper()} candidate at {len(ego)} steps of the paper's "
          f"scenario, as the {args.states} formulation's PTO6 drives it; tol {PLANNER_OPTIONS.qp_tol:g}; "
          f"JAX {jax.__version__} on {jax.devices()[0]}\n")
    print("| formulation | method | QPs | converged % | of the feasible QPs % (n) | of the infeasible QPs % (n) "
          "| iterations median / p90 (converged) |")
    print("|---|---|---|---|---|---|---|")
    for formulation, cfg in (("paper's", jaxpto.PlannerConfig.reproduction()), ("safe", jaxpto.PlannerConfig())):
        planner = jaxpto.Planner(cfg, args.planner)
        qps, warm = record_first_qps(planner, ego, svs)
        solutions = solve_all(qps, warm, PLANNER_OPTIONS.qp_tol)
        print("\n".join(report(formulation, solutions)), flush=True)
    print("\nsafe: " + "\nsafe: ".join(violated_rows(qps, solutions["interior point"], ego, planner)))
    print(f"safe: {stay_infeasible(qps, solutions['interior point'], 100.0)}")


if __name__ == "__main__":
    main()
