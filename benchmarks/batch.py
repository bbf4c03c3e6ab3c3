"""Latency of one batched solve versus the number of candidates B, and what the SQP buys
over a first-order method.

Every batch lane is one candidate OCP of a planning step in the paper's scenario (t = 0:
EV at [0, -6, 0, 15, 0], the three nearest SVs), the targets cycling through the PTO6
set. Rows:

    SQP k it     the Gauss-Newton SQP with exactly k iterations from a cold start
                 (tolerance 0: no early exit, so every B does the same work)
    Adam n it    optax projected Adam on the single-shooting cost (inputs clipped to their
                 bounds, state bounds as a quadratic penalty), n iterations, cold start

`gap` is the median relative objective gap to the converged SQP solution of the same lane.
Run:  python benchmarks/batch.py [--sizes 1,3,6,64,256,1024]
"""

from __future__ import annotations

import argparse
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxpto
import sim
from jaxpto import sqp
from jaxpto.candidates import resolve
from jaxpto.costs import OCPParams, objective
from jaxpto.guesses import lateral_move
from jaxpto.model import input_bounds, rk4_step, state_bounds
from jaxpto.ocp import ocp_params

jax.config.update("jax_enable_x64", True)   # this script calls jaxpto's traceable internals (jaxpto.precision)


def problems(B: int, cfg: jaxpto.PlannerConfig):
    """B candidate OCPs (OCPParams with a leading B axis) and their cold guesses."""
    scenario = sim.paper_scenario()
    x0, svs = scenario.ego, scenario.svs
    targets = jnp.asarray(np.resize(resolve("pto6", cfg), (B, 2)))
    base = ocp_params(x0, svs, 0.0, 0.0, cfg)
    params = OCPParams(jnp.broadcast_to(x0, (B, 5)), jnp.broadcast_to(base.svs, (B,) + base.svs.shape),
                       jnp.broadcast_to(base.mask, (B,) + base.mask.shape), targets[:, 0], targets[:, 1])
    xs, us = jax.vmap(lambda y: lateral_move(x0, y, x0[3], 3.0, cfg))(targets[:, 0])
    return params, xs, us


@partial(jaxpto.jit, static_argnames=("cfg", "opts"))
def solve_sqp(params, xs, us, cfg, opts):
    return jax.vmap(sqp.solve, in_axes=(0, 0, 0, None, None))(params, xs, us, cfg, opts)


@partial(jaxpto.jit, static_argnames=("cfg", "steps"))
def solve_adam(params, us, cfg, steps: int):
    """Projected Adam on J(rollout(u)) + penalty * state-bound violation^2."""
    lo, hi = (jnp.asarray(b) for b in state_bounds(cfg))
    u_lo, u_hi = (jnp.asarray(b) for b in input_bounds(cfg))
    optimiser = optax.adam(0.05)

    def rollout(p, u):
        def step(x, u_k):
            x_next = rk4_step(x, u_k, cfg.dt)
            return x_next, x_next
        return jnp.concatenate([p.x0[None], jax.lax.scan(step, p.x0, u)[1]])

    def loss(u, p):
        xs = rollout(p, u)
        violation = jnp.maximum(lo - xs[1:], 0.0) + jnp.maximum(xs[1:] - hi, 0.0)
        return objective(xs, u, p, cfg) + 1e9 * jnp.sum(violation ** 2)

    def one(p, u):
        def body(carry, _):
            u, state = carry
            grad = jax.grad(loss)(u, p)
            update, state = optimiser.update(grad, state)
            return (jnp.clip(optax.apply_updates(u, update), u_lo, u_hi), state), None
        (u, _), _ = jax.lax.scan(body, (u, optimiser.init(u)), None, length=steps)
        xs = rollout(p, u)
        return objective(xs, u, p, cfg), xs

    return jax.vmap(one)(params, us)


def timed(f, *args, repeats=5):
    start = time.perf_counter()
    out = jax.block_until_ready(f(*args))
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - start)
    return out, compile_s, float(np.median(times))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1,3,6,64,256,1024")
    parser.add_argument("--adam-steps", type=int, default=300)
    args = parser.parse_args(argv)
    cfg = jaxpto.PlannerConfig.reproduction()
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"JAX {jax.__version__} on {jax.devices()[0]}, N = {cfg.horizon}\n")
    print("| method | B | median ms | per candidate ms | vs B=1 | compile s | gap to converged |")
    print("|---|---|---|---|---|---|---|")
    rows = [(f"SQP {k} it", jaxpto.SolverOptions(max_iter=k, tol_stat=1e-300, tol_feas=1e-300))
            for k in (1, 3)]
    base = {}
    for B in sizes:
        params, xs, us = problems(B, cfg)
        converged = solve_sqp(params, xs, us, cfg, jaxpto.SolverOptions())
        reference = np.asarray(converged.cost)
        for name, opts in rows:
            out, compile_s, t = timed(solve_sqp, params, xs, us, cfg, opts)
            report(name, B, t, compile_s, np.asarray(out.cost), reference, base)
        (cost, _), compile_s, t = timed(solve_adam, params, us, cfg, args.adam_steps, repeats=3)
        report(f"Adam {args.adam_steps} it", B, t, compile_s, np.asarray(cost), reference, base)


def report(name, B, t, compile_s, cost, reference, base):
    base.setdefault(name, t)
    gap = np.median(np.abs(cost - reference) / np.abs(reference))
    print(f"| {name} | {B} | {t * 1e3:.3f} | {t * 1e3 / B:.4f} | {t / base[name]:.1f}x | "
          f"{compile_s:.1f} | {gap:.1e} |", flush=True)


if __name__ == "__main__":
    main()
