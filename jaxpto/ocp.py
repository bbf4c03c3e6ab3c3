"""`solve_ocp`: one candidate's OCP solved to convergence from a cold start (SPEC §4-§5).

Without an initial guess the problem is solved from the multi-start family of
`guesses.initial_guesses`, all starts as batch lanes of one compiled call, and the best
converged optimum is returned (these problems have several local optima).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import candidates as candidate_sets
from . import implicit, sqp
from .compile import jit
from .config import PlannerConfig, SolverOptions
from .costs import OCPParams
from .guesses import initial_guesses
from .model import NU, NX, predict_svs
from .perception import perceive
from .precision import in_float64
from .separation import separation_svs
from .validation import as_array, as_mask, as_scalar


class OCPSolution(NamedTuple):
    """x (N+1, 5), u (N, 2); cost: J of §4; status: "converged" | "max_iter" | "failed" |
    "infeasible"; iterations: SQP iterations of the returned start; stationarity,
    feasibility: final residuals (separation: the largest violation max(0, -g) of the safe
    formulation's separation constraints, 0 in the paper's); start: index of the start it came from; start_costs (G,)
    and start_status (G,): the cost and status name of every start."""

    x: np.ndarray
    u: np.ndarray
    cost: float
    status: str
    iterations: int
    stationarity: float
    feasibility: float
    separation: float
    start: int
    start_costs: np.ndarray
    start_status: tuple


def ocp_params(x0, svs, y_goal, v_ref, cfg: PlannerConfig, valid=None) -> OCPParams:
    """Perceive the nearest SVs of svs (n, 4) from x0 and predict them over the horizon; in
    the safe formulation also each lane's leader and follower, kept apart by constraints."""
    perceived, mask, _ = perceive(x0, svs, cfg.n_perceived, valid)
    separation = separation_svs(x0, svs, cfg, valid) if cfg.safe else None
    return OCPParams(x0, predict_svs(perceived, cfg.horizon, cfg.dt), mask,
                     jnp.asarray(y_goal, jnp.float64), jnp.asarray(v_ref, jnp.float64), separation)


def best_start(result: sqp.SQPResult):
    """Index of the start `solve_ocp` returns: the lowest-cost converged one; else, of the
    stationary ones that violate a constraint (infeasible: a local minimum of the exact
    penalty, whose violation no step reduces), the one of least violation; else the
    lowest-cost non-failed one; else 0. (The costs J of points that violate the constraints
    by different amounts do not compare.)"""
    converged = jnp.where(result.status == sqp.CONVERGED, result.cost, jnp.inf)
    infeasible = jnp.where(result.status == sqp.INFEASIBLE, result.feasibility, jnp.inf)
    usable = jnp.where(result.status != sqp.FAILED, result.cost, jnp.inf)
    return jnp.select([jnp.isfinite(jnp.min(converged)), jnp.isfinite(jnp.min(infeasible))],
                      [jnp.argmin(converged), jnp.argmin(infeasible)], jnp.argmin(usable))


@partial(jit, static_argnames=("cfg", "opts"))
def _solve_starts(x0, svs, y_goal, v_ref, xs, us, cfg, opts, valid=None, values=None):
    params = ocp_params(x0, svs, y_goal, v_ref, cfg, valid)
    if xs is None:
        xs, us = initial_guesses(x0, params.y_goal, params.v_ref, cfg)
    solve = lambda x, u: implicit.solve(params, x, u, cfg, opts, values=values)
    result = jax.vmap(solve)(xs, us)
    return result, best_start(result)


def solve_ocp_fn(x0, svs, y_goal, v_ref, init, cfg: PlannerConfig, options: SolverOptions | None = None,
                 values=None, valid=None) -> sqp.SQPResult:
    """One start of `solve_ocp` as a pure, traceable function of arrays, for jit, vmap and
    `jax.grad` (gradients by `jaxpto.implicit`); needs JAX's 64-bit mode, and does no validation.

    x0 (5,), svs (n, 4), y_goal (), v_ref (); init: the initial guess (xs (N+1, 5), us (N, 2)),
    e.g. a `solve_ocp` solution; options: default SolverOptions() (full convergence); values:
    optional {name: scalar} of `PlannerConfig.tunable` fields to differentiate with respect to;
    valid: optional (n,) bool of real SV rows. Returns the `sqp.SQPResult`."""
    params = ocp_params(x0, svs, y_goal, v_ref, cfg, valid)
    return implicit.solve(params, init[0], init[1], cfg, SolverOptions() if options is None else options,
                          values=values)


@in_float64
def solve_ocp(x0, svs, y_goal, cfg: PlannerConfig | None = None, v_ref=None, init=None,
              options: SolverOptions | None = None, valid=None, values=None) -> OCPSolution:
    """Solve one candidate's OCP to convergence.

    x0 (5,) initial EV state; svs (n, 4) SVs [ox, oy, vx, vy] (the nearest
    cfg.n_perceived are used); y_goal lateral goal (m); v_ref speed reference (m/s,
    default cfg.v_goal); init: optional (xs (N+1, 5), us (N, 2)) initial guess, else the
    multi-start family; options: SolverOptions (default: full convergence); valid: optional
    (n,) bool marking the real rows of svs (pad svs to a fixed n to avoid recompiling);
    values: optional {name: number} of `PlannerConfig` fields in `jaxpto.config.TUNABLE`
    that replace cfg's, as inputs of the compiled program (not part of its static config):
    a sweep over them, e.g. values={"safety_lambda": lam} for several lam, compiles once,
    where cfg.replace(safety_lambda=lam) compiles once per value. The solution is that of
    cfg.replace(**values) up to round-off.
    """
    cfg = PlannerConfig() if cfg is None else cfg
    options = SolverOptions() if options is None else options
    if not isinstance(cfg, PlannerConfig):
        raise ValueError(f"cfg must be a PlannerConfig, got {type(cfg).__name__}")
    if not isinstance(options, SolverOptions):
        raise ValueError(f"options must be a SolverOptions, got {type(options).__name__}")
    values = cfg.checked_values(values)
    changed = cfg.replace(**values)
    N = cfg.horizon
    x0 = as_array(x0, (NX,), "x0")
    svs = as_array(svs, (None, 4), "svs")
    y_goal = as_scalar(y_goal, "y_goal")
    v_ref = changed.v_goal if v_ref is None else as_scalar(v_ref, "v_ref")
    candidate_sets.resolve([(y_goal, v_ref)], changed)   # the goal on the road, v_ref within bounds
    valid = as_mask(valid, svs.shape[0], "valid")          # None: every row real
    xs = us = None
    if init is not None:
        if len(init) != 2:
            raise ValueError("init must be a pair (xs (N+1, 5), us (N, 2))")
        xs = as_array(init[0], (N + 1, NX), "init[0] (xs)")[None]
        us = as_array(init[1], (N, NU), "init[1] (us)")[None]
    result, best = _solve_starts(x0, svs, y_goal, v_ref, xs, us, cfg, options, valid, values or None)
    result, b = jax.device_get((result, best))
    return OCPSolution(
        x=result.x[b], u=result.u[b], cost=float(result.cost[b]),
        status=sqp.STATUS_NAMES[int(result.status[b])], iterations=int(result.iterations[b]),
        stationarity=float(result.stationarity[b]), feasibility=float(result.feasibility[b]),
        separation=float(result.separation[b]), start=int(b), start_costs=np.asarray(result.cost),
        start_status=tuple(sqp.STATUS_NAMES[int(s)] for s in result.status))
