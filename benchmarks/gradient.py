"""The cost of a gradient by implicit differentiation (`jaxpto.implicit`) against the forward
solve it differentiates, measured in the same process on the same problems.

Problems: the EV state and SVs at every step of the paper's scenario in closed loop (a PTO6
episode). Rows:

    ocp      one candidate's OCP (the centre lane), converged from the previous step's
             solution shifted (`jaxpto.solve_ocp_fn`, SolverOptions());
    planner  a whole PTO6 planning step (6 candidates as batch lanes, the default warm-started
             real-time options), `jaxpto.planner.plan_step`.

"forward" is the compiled solve alone; "value+grad" is the compiled `jax.value_and_grad` of a
scalar of the plans (a random linear functional of every candidate's x and u, plus the cost)
with respect to the EV state, the SVs and every `PlannerConfig.tunable` field. Medians per
step; compile times separately (first call). Both formulations (`PlannerConfig.reproduction()`,
the paper's; `PlannerConfig()`, the safe one).

Run:  python benchmarks/gradient.py [--steps 100]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxpto
import sim
from jaxpto.planner import plan_step
from jaxpto.sqp import shift

jax.config.update("jax_enable_x64", True)   # this script calls jaxpto's traceable internals (jaxpto.precision)


def record_problems(n_steps: int):
    """(ego (K, 5), svs (K, n, 4)) at every step of a PTO6 closed-loop episode of the paper's scenario."""
    log = sim.run_episode(sim.paper_scenario(), jaxpto.Planner(jaxpto.PlannerConfig.reproduction(), "pto6"),
                          time_steps=False)
    return jnp.asarray(log.ego[:-1][:n_steps]), jnp.asarray(log.svs[:-1][:n_steps])


def _timed(fn, *args):
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - start


def _functional(key, shapes):
    keys = jax.random.split(key, len(shapes))
    return [jax.random.normal(k, s) for k, s in zip(keys, shapes)]


def bench_ocp(cfg, ego, svs):
    """Per-step times (forward, value+grad) and compile times of the centre lane's OCP."""
    N = cfg.horizon
    w_x, w_u = _functional(jax.random.PRNGKey(0), [(N + 1, 5), (N, 2)])
    y_goal = cfg.lanes[len(cfg.lanes) // 2]

    def solve(x0, svs, values, init):
        return jaxpto.solve_ocp_fn(x0, svs, y_goal, cfg.v_goal, init, cfg, values=values)

    def loss(x0, svs, values, init):
        r = solve(x0, svs, values, init)
        return jnp.sum(w_x * r.x) + jnp.sum(w_u * r.u) + 1e-6 * r.cost, r

    forward = jaxpto.jit(solve)
    value_and_grad = jaxpto.jit(jax.value_and_grad(loss, argnums=(0, 1, 2), has_aux=True))
    values = {k: jnp.asarray(v) for k, v in cfg.tunable().items()}
    init = jaxpto.guesses.initial_guesses(ego[0], y_goal, cfg.v_goal, cfg)
    init = (init[0][0], init[1][0])
    _, compile_forward = _timed(forward, ego[0], svs[0], values, init)
    _, compile_grad = _timed(value_and_grad, ego[0], svs[0], values, init)
    times_f, times_g, statuses = [], [], []
    for k in range(ego.shape[0]):
        r, t_f = _timed(forward, ego[k], svs[k], values, init)
        _, t_g = _timed(value_and_grad, ego[k], svs[k], values, init)
        times_f.append(t_f)
        times_g.append(t_g)
        statuses.append(int(r.status))
        init = shift(r.x, r.u, cfg.dt)
    return np.array(times_f), np.array(times_g), compile_forward, compile_grad, statuses


def bench_planner(cfg, ego, svs):
    """Per-step times (forward, value+grad) and compile times of a PTO6 planning step."""
    planner = jaxpto.Planner(cfg, "pto6")
    targets = jnp.asarray(planner.targets)
    B, N = planner.n_candidates, cfg.horizon
    w_x, w_u = _functional(jax.random.PRNGKey(1), [(B, N + 1, 5), (B, N, 2)])

    def step(memory, x, svs, values):
        return plan_step(memory, x, svs, targets, cfg, planner.options, values=values)

    def loss(x, svs, values, memory):
        plan, memory = step(memory, x, svs, values)
        return jnp.sum(w_x * plan.x) + jnp.sum(w_u * plan.u) + 1e-6 * jnp.sum(plan.cost), (plan, memory)

    forward = jaxpto.jit(step)
    value_and_grad = jaxpto.jit(jax.value_and_grad(loss, argnums=(0, 1, 2), has_aux=True))
    values = {k: jnp.asarray(v) for k, v in cfg.tunable().items()}
    memory = planner.init(ego[0])
    _, compile_forward = _timed(forward, memory, ego[0], svs[0], values)
    _, compile_grad = _timed(value_and_grad, ego[0], svs[0], values, memory)
    times_f, times_g, statuses = [], [], []
    for k in range(ego.shape[0]):
        (plan, next_memory), t_f = _timed(forward, memory, ego[k], svs[k], values)
        _, t_g = _timed(value_and_grad, ego[k], svs[k], values, memory)
        times_f.append(t_f)
        times_g.append(t_g)
        statuses.extend(np.asarray(plan.status).tolist())
        memory = next_memory
    return np.array(times_f), np.array(times_g), compile_forward, compile_grad, statuses


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="planning problems (steps of the episode)")
    args = parser.parse_args(argv)
    ego, svs = record_problems(args.steps)
    print(f"{ego.shape[0]} problems from the paper's scenario; gradients with respect to x0, the SVs and "
          f"{len(jaxpto.PlannerConfig().tunable())} config fields\n")
    print("| problem | formulation | compile forward s | compile value+grad s | forward ms | value+grad ms "
          "| ratio | forward statuses |")
    print("|---|---|---|---|---|---|---|---|")
    for name, bench in (("ocp", bench_ocp), ("planner pto6", bench_planner)):
        for label, cfg in (("paper", jaxpto.PlannerConfig.reproduction()), ("safe", jaxpto.PlannerConfig())):
            t_f, t_g, c_f, c_g, statuses = bench(cfg, ego, svs)
            counts = np.bincount(statuses, minlength=len(jaxpto.STATUS_NAMES))
            status = ", ".join(f"{n} {c}" for n, c in zip(jaxpto.STATUS_NAMES, counts) if c)
            f, g = 1e3 * np.median(t_f), 1e3 * np.median(t_g)
            print(f"| {name} | {label} | {c_f:.1f} | {c_g:.1f} | {f:.2f} | {g:.2f} | {g / f:.2f} | {status} |",
                  flush=True)


if __name__ == "__main__":
    main()
