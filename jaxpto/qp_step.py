"""The SQP's descent: the step of one QP subproblem, by the method and fallback the options
name, with a status that says which method solved it.

`SolverOptions.qp_solver` names the method: "active_set" (`active_set.solve`, warm-started
from the previous QP's bound multipliers) or "interior_point" (`interior_point.solve`, cold).
`SolverOptions.qp_fallback` names what solves a QP the active-set method has not solved
within `qp_active_set_iter` iterations (its sets can cycle or wander): "interior_point" or None. Under
`vmap` the fallback runs only when some lane needs it (`batching.when_any`), for the whole batch
or, when at most `qp_fallback_serial` lanes need it, for them one after another. The
fallback's multipliers, the next QP's warm start, name its active set
(`qp_fallback_marks_violated`: its violated soft sides too).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import active_set, interior_point
from .batching import when_any
from .config import SolverOptions
from .qp import StageQP, QPSolution, StageVectors

QP_SOLVED, QP_SOLVED_BY_FALLBACK, QP_NOT_SOLVED = 0, 1, 2


class QPStep(NamedTuple):
    """solution: the QP's solution (the last iterate where not solved); status: QP_SOLVED,
    QP_SOLVED_BY_FALLBACK or QP_NOT_SOLVED."""

    solution: QPSolution
    status: jax.Array

    @property
    def solved(self):
        return self.status != QP_NOT_SOLVED


def qp_step(qp: StageQP, warm_start: StageVectors | None, opts: SolverOptions) -> QPStep:
    """Solve the QP by `opts.qp_solver`, then by `opts.qp_fallback` where that failed.
    warm_start: bound multipliers of a similar QP (used by the active-set method)."""
    if opts.qp_solver == "interior_point":
        sol = interior_point.solve(qp, opts.qp_max_iter, opts.qp_tol)
        return QPStep(sol, jnp.where(sol.converged, QP_SOLVED, QP_NOT_SOLVED))
    sol = active_set.solve(qp, warm_start, opts.qp_active_set_iter, opts.qp_tol)
    if opts.qp_fallback is None:
        return QPStep(sol, jnp.where(sol.converged, QP_SOLVED, QP_NOT_SOLVED))
    needed = ~sol.converged
    fallback = when_any(needed, lambda qp, active: interior_point.solve(
        qp, opts.qp_max_iter, opts.qp_tol, active=active, active_set_multipliers=True,
        violated_at_penalty=opts.qp_fallback_marks_violated), qp, needed,
        serial_up_to=opts.qp_fallback_serial)
    solution = jax.tree.map(lambda a, b: jnp.where(needed, b, a), sol, fallback)
    solution = solution._replace(iterations=sol.iterations + fallback.iterations,
                                 converged=sol.converged | fallback.converged)
    status = jnp.where(sol.converged, QP_SOLVED, jnp.where(fallback.converged, QP_SOLVED_BY_FALLBACK, QP_NOT_SOLVED))
    return QPStep(solution, status)
