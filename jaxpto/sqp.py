"""Gauss-Newton SQP for one candidate's multiple-shooting OCP (SPEC §5).

One iteration is three replaceable parts, each a pure function of this package:
- descent (`qp_step.qp_step`): linearise the RK4 dynamics, build the generalised Gauss-Newton
  model of J (`linearise`), solve the box-constrained QP in (dX, dU) by the method and
  fallback `SolverOptions` name, warm-started from the previous QP's bound multipliers;
- search (`line_search.backtrack`): the longest step of 1, 1/2, 1/4, ... that satisfies Armijo
  on the exact-penalty merit J + mu |defects|_1 + rho |state-bound violations|_1, mu growing
  to stay above the dynamics multipliers;
- termination (`termination_status`): converged, infeasible, max_iter or failed.

State bounds are soft with the exact penalty rho (`SolverOptions.bound_penalty`) so that every
QP is feasible, also when x0 lies outside the bounds; input bounds are hard and always met.

`solve` is a pure function of arrays (vmap it over candidates or initial guesses); its
config and options are static. Status codes: CONVERGED, MAX_ITER, FAILED (a non-finite value
appeared: the last finite iterate is returned), INFEASIBLE (stationary, but the state bounds
cannot be met from x0).

With `params.separation` given (the safe formulation), the OCP also has the separation constraints
g(x_k, o_k) >= 0 of `jaxpto.separation` on x_1..x_N. `SolverOptions.separation_method` says how:
- "rows": linearised into the QP's general rows, soft with the exact penalty
  `SolverOptions.separation_penalty`;
- "augmented_lagrangian": the PHR augmented-Lagrangian term (`augmented_term`, weight
  `separation_al_weight`) of g - `separation_al_margin` joins J in the Gauss-Newton model and
  in the merit, so that the QP stays box-constrained (its pieces re-chosen at the QP's step
  up to `separation_al_pieces` times: `augmented_step`), and after each iteration the
  multipliers are updated to clip(lam - weight (g - margin), 0, separation_penalty) (the cap
  makes it the exact penalty's method where the constraints cannot be met). They are carried
  as the rows' multipliers (c = -lam).
INFEASIBLE then also means that the separation cannot be kept from x0 (e.g. an SV cut in
closer than braking allows).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .config import PlannerConfig, SolverOptions
from .costs import OCPParams, QuadraticModel, objective, quadratic_model
from .line_search import MeritTerms, backtrack, merit
from .model import NU, NX, input_bounds, rk4_step, state_bounds
from .precision import require_float64
from .qp import StageQP, StageVectors, gradient_scale, has_rows, zero_multipliers
from .qp_step import qp_step
from .separation import horizon_separation, linearised

CONVERGED, MAX_ITER, FAILED, INFEASIBLE = 0, 1, 2, 3
STATUS_NAMES = ("converged", "max_iter", "failed", "infeasible")


class SQPResult(NamedTuple):
    """x (N+1, 5), u (N, 2): the solution (finite if the guess is); cost: J; status: int code;
    iterations: SQP iterations; qp_iterations: QP iterations (active-set and interior-point),
    all QPs together; stationarity: scaled Lagrangian gradient of the last QP's linearisation
    point; feasibility: max defect, state-bound or separation violation of (x, u) (cost,
    stationarity and feasibility are inf where not finite, e.g. after a failure from
    non-finite data); multipliers: the last QP's inequality multipliers (StageVectors x
    (N+1, 5), u (N, 2), c (N+1, M) with separation constraints), the warm start of the next
    solve (`shift_multipliers`); separation: the largest separation violation max(0, -g) (0
    without separation constraints); costate (N, 5): the last QP's dynamics multipliers
    (with `multipliers`, the KKT point's multipliers at convergence: `jaxpto.implicit`)."""

    x: jax.Array
    u: jax.Array
    cost: jax.Array
    status: jax.Array
    iterations: jax.Array
    qp_iterations: jax.Array
    stationarity: jax.Array
    feasibility: jax.Array
    multipliers: StageVectors
    separation: jax.Array
    costate: jax.Array


class _Iterate(NamedTuple):
    x: jax.Array
    u: jax.Array
    terms: MeritTerms     # of (x, u)
    y: StageVectors       # the last QP's bound multipliers, the next QP's warm start
    costate: jax.Array    # the last QP's dynamics multipliers
    mu: jax.Array
    iteration: jax.Array
    qp_iterations: jax.Array
    status: jax.Array
    stationarity: jax.Array
    done: jax.Array


class Bounds(NamedTuple):
    """x_lo, x_hi (5,) state bounds; u_lo, u_hi (2,) input bounds."""

    x_lo: jax.Array
    x_hi: jax.Array
    u_lo: jax.Array
    u_hi: jax.Array

    @classmethod
    def of(cls, cfg: PlannerConfig) -> "Bounds":
        return cls(*(jnp.asarray(b) for b in state_bounds(cfg) + input_bounds(cfg)))


def defects(xs, us, dt: float):
    """F(x_k, u_k) - x_{k+1}, (N, 5)."""
    return jax.vmap(rk4_step, in_axes=(0, 0, None))(xs[:-1], us, dt) - xs[1:]


def bound_violation(xs, lower, upper):
    """Violation of the state bounds on x_1..x_N, per component (N, 5)."""
    return jnp.maximum(lower - xs[1:], 0.0) + jnp.maximum(xs[1:] - upper, 0.0)


def has_separation(params: OCPParams) -> bool:
    """Whether the OCP has separation constraints (static: params.separation is given)."""
    return params.separation is not None


def cold_multipliers(params: OCPParams, cfg: PlannerConfig) -> StageVectors:
    """Zero multipliers for the bounds (and the separation rows, if any) of this OCP: the
    first QP's warm start when no earlier solution gives one."""
    nc = params.separation.mask.shape[0] if has_separation(params) else 0
    return zero_multipliers(cfg.horizon, NX, NU, nc)


def uses_augmented_lagrangian(params: OCPParams, opts: SolverOptions) -> bool:
    """Whether the SQP imposes separation constraints by the augmented Lagrangian (static)."""
    return has_separation(params) and opts.separation_method == "augmented_lagrangian"


def augmented_term(g, lam, weight):
    """The PHR augmented-Lagrangian term of constraints g >= 0 with multipliers lam >= 0 and
    weight > 0: sum (max(0, lam - weight g)^2 - lam^2) / (2 weight), g and lam of one shape
    (g = +inf where a constraint is absent). Where lam = 0 it is the quadratic penalty of the
    violation; its gradient in g is -max(0, lam - weight g).

    Evaluated as g (weight g / 2 - lam) where lam - weight g > 0, the same polynomial without
    the cancellation of two squares of size lam^2 (at lam = 6e7, weight = 1e8, g = 1e-10 the
    squares' form lost 2.5e-9 of -6.25e-3), and -lam^2 / (2 weight) elsewhere."""
    quadratic = lam - weight * g > 0.0
    g_in = jnp.where(quadratic, g, 0.0)            # finite in both branches (g = +inf: absent)
    return jnp.sum(jnp.where(quadratic, g_in * (0.5 * weight * g_in - lam), -lam ** 2 / (2.0 * weight)))


def separation_multipliers(y: StageVectors):
    """lam >= 0 (N+1, M) of the separation constraints from the multipliers the SQP carries
    (rows bound from below: c = -lam)."""
    return -y.c


def planned_separation(xs, params: OCPParams, cfg: PlannerConfig):
    """g of the separation constraints on x_1..x_N of xs (N+1, 5), (N, M) (+inf where absent)."""
    sep = params.separation
    return horizon_separation(xs[1:], sep._replace(svs=sep.svs[1:]), cfg)


def merit_terms(xs, us, params: OCPParams, cfg: PlannerConfig, bd: Bounds,
                opts: SolverOptions | None = None, lam=None) -> MeritTerms:
    """J and the defect, state-bound-violation (and separation-violation) sums and maxima of
    (xs, us); with the separation multipliers lam (N+1, M) (the augmented Lagrangian's), its
    term of g - `opts.separation_al_margin` in place of the violation's sum."""
    d = jnp.abs(defects(xs, us, cfg.dt))
    violation = bound_violation(xs, bd.x_lo, bd.x_hi)
    terms = MeritTerms(objective(xs, us, params, cfg), jnp.sum(d), jnp.sum(violation), jnp.max(d), jnp.max(violation))
    if not has_separation(params):
        return terms
    g = planned_separation(xs, params, cfg)
    terms = terms._replace(separation_max=jnp.max(jnp.maximum(-g, 0.0), initial=0.0))
    if lam is None:
        return terms._replace(separation_sum=jnp.sum(jnp.maximum(-g, 0.0)))
    return terms._replace(augmented=augmented_term(g - opts.separation_al_margin, lam[1:], opts.separation_al_weight))


def linearise(xs, us, params: OCPParams, cfg: PlannerConfig, opts: SolverOptions,
              bd: Bounds) -> tuple[QuadraticModel, StageQP]:
    """The GGN model of J at (xs, us) and the QP in (dX, dU): linearised RK4 dynamics (forward
    mode), the bounds shifted to the point, state bounds soft with `opts.bound_penalty`; the
    separation constraints (if any) as general rows C_k dx_k >= -g_k, soft with
    `opts.separation_penalty`."""
    model = quadratic_model(xs, us, params, cfg)
    # the dynamics' Jacobians, and F(x, u) itself as the auxiliary output
    jac = jax.vmap(jax.jacfwd(lambda x, u: (rk4_step(x, u, cfg.dt),) * 2, argnums=(0, 1), has_aux=True))
    (A, B), F = jac(xs[:-1], us)
    N = us.shape[0]
    sub = StageQP(Q=model.Hx, q=model.gx, R=model.Hu, r=model.gu, S=jnp.zeros((N, NU, NX)),
                A=A, B=B, b=F - xs[1:], x_init=params.x0 - xs[0],
                x_lower=bd.x_lo - xs, x_upper=bd.x_hi - xs, x_penalty=jnp.full(xs.shape, opts.bound_penalty),
                u_lower=bd.u_lo - us, u_upper=bd.u_hi - us, u_penalty=jnp.full(us.shape, jnp.inf))
    if not has_separation(params):
        return model, sub
    g, C = linearised(xs, params.separation, cfg)
    # rows on x_1..x_N (x_0 is given: a row there could not move)
    stages = jnp.arange(g.shape[0])[:, None] >= 1
    lower = jnp.where(params.separation.mask[None, :] & stages, -g, -jnp.inf)
    return model, sub._replace(C=C, c_lower=lower, c_upper=jnp.full(g.shape, jnp.inf),
                               c_penalty=jnp.full(g.shape, opts.separation_penalty))


def augmented_pieces(sub: StageQP, lam, opts: SolverOptions, dx=None):
    """The augmented Lagrangian's pieces for `linearise`'s QP `sub` at the multipliers lam
    (N+1, M): t = lam - weight (g - margin) (N+1, M; -inf where a constraint is absent), and
    which constraints' quadratic piece is active at the step dx (N+1, 5): t - weight C dx > 0
    (default dx = 0: t > 0). (weight, margin: `opts.separation_al_weight`,
    `opts.separation_al_margin`.)"""
    weight = opts.separation_al_weight
    t = jnp.where(jnp.isfinite(sub.c_lower), lam + weight * (sub.c_lower + opts.separation_al_margin), -jnp.inf)
    predicted = t if dx is None else t - weight * jnp.einsum("kmi,ki->km", sub.C, dx)
    return t, predicted > 0.0


def augmented_qp(model: QuadraticModel, sub: StageQP, t, active, opts: SolverOptions) -> tuple[QuadraticModel, StageQP]:
    """The separation rows of `linearise`'s QP moved into the Gauss-Newton model as
    `augmented_term` of their linearisation, with its pieces `active` (`augmented_pieces`):
    the gradient -sum_m t C_m and the Hessian weight sum_m C_m C_m' over the active ones.
    With the pieces active at dx = 0 this is the Gauss-Newton model of `augmented_term` at
    the linearisation point. Returns the model and the box-constrained QP."""
    gx = model.gx - jnp.einsum("km,kmi->ki", jnp.where(active, t, 0.0), sub.C)
    Hx = model.Hx + opts.separation_al_weight * jnp.einsum("km,kmi,kmj->kij", active.astype(t.dtype), sub.C, sub.C)
    return (model._replace(gx=gx, Hx=Hx),
            sub._replace(Q=Hx, q=gx, C=None, c_lower=None, c_upper=None, c_penalty=None))


def augmented_step(model: QuadraticModel, sub: StageQP, lam, warm_start: StageVectors, opts: SolverOptions):
    """The QP step of the augmented Lagrangian at the multipliers lam (N+1, M), from
    `linearise`'s model and QP with rows: the QP of the pieces active at the linearisation
    point, then, up to `opts.separation_al_pieces` times while they change, the QP of the
    pieces active at the last step (a semismooth Newton iteration on the linearised
    augmented Lagrangian, whose minimiser, for a large weight, is close to the rows' QP
    solution). The first QP has the fallback `opts` names; a later one that the active set
    does not solve ends the loop at the last solved step, so that the fallback runs at most
    once per SQP iteration. Returns (the QPStep of the last solved QP, with the iterations of
    all of them; the model and QP it solved; the Gauss-Newton model at the linearisation
    point, whose gradient is the merit's)."""
    t, active = augmented_pieces(sub, lam, opts)
    first_model, first_sub = augmented_qp(model, sub, t, active, opts)
    step = qp_step(first_sub, warm_start, opts)
    if opts.separation_al_pieces == 0:
        return step, first_model, first_sub, first_model

    pieces_at = lambda step: augmented_pieces(sub, lam, opts, step.solution.x)[1]
    without_fallback = dataclasses.replace(opts, qp_fallback=None)

    def changed(c):
        j, _, used, at_step, _, _ = c
        return (j < opts.separation_al_pieces) & jnp.any(at_step != used)

    def resolve(c):
        j, step, used, at_step, last_model, last_sub = c
        m, s = augmented_qp(model, sub, t, at_step, opts)
        new = qp_step(s, step.solution.multipliers, without_fallback)
        iterations = step.solution.iterations + new.solution.iterations      # every QP's count
        new = new._replace(solution=new.solution._replace(iterations=iterations))
        old = step._replace(solution=step.solution._replace(iterations=iterations))
        ok = new.solved
        pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(ok, x, y), a, b)
        step = pick(new, old)
        return (jnp.where(ok, j + 1, opts.separation_al_pieces), step, jnp.where(ok, at_step, used),
                pieces_at(step), pick(m, last_model), pick(s, last_sub))

    _, step, _, _, last_model, last_sub = jax.lax.while_loop(
        changed, resolve, (jnp.array(0), step, active, pieces_at(step), first_model, first_sub))
    return step, last_model, last_sub, first_model


def updated_separation_multipliers(g, lam, opts: SolverOptions):
    """The augmented Lagrangian's multiplier update from g (N, M) on x_1..x_N
    (`planned_separation`) and lam (N+1, M): clip(lam - weight (g - margin), 0,
    separation_penalty) on x_1..x_N, 0 at x_0 and for absent SVs; (N+1, M)."""
    step = jnp.clip(lam[1:] - opts.separation_al_weight * (g - opts.separation_al_margin), 0.0,
                    opts.separation_penalty)
    return jnp.zeros_like(lam).at[1:].set(step)


def initial_point(params: OCPParams, x_init, u_init, bd: Bounds):
    """Where `solve` starts from the guess (x_init (N+1, 5), u_init (N, 2)): x_0 replaced by
    params.x0, the inputs clipped to their bounds."""
    return jnp.asarray(x_init).at[0].set(params.x0), jnp.clip(jnp.asarray(u_init), bd.u_lo, bd.u_hi)


def merit_slope(model: QuadraticModel, sub: StageQP, xs, dx, du, terms: MeritTerms, mu,
                opts: SolverOptions, bd: Bounds):
    """The line search's slope of the exact-penalty merit along the QP step (dx, du) from
    xs, whose MeritTerms are `terms`: grad J' d - mu |defects|_1 + rho (|viol(x + d)|_1 -
    |viol(x)|_1) [+ rho_sep (the separation violation the linearised rows predict at the
    full step - the current one)]. Along a step that meets the linearised dynamics, the
    merit's directional derivative."""
    slope = (jnp.sum(model.gx * dx) + jnp.sum(model.gu * du) - mu * terms.defect_sum
             + opts.bound_penalty * (jnp.sum(bound_violation(xs + dx, bd.x_lo, bd.x_hi)) - terms.violation_sum))
    if not has_rows(sub):
        return slope
    predicted = jnp.maximum(sub.c_lower - jnp.einsum("kmi,ki->km", sub.C, dx), 0.0)[1:]
    return slope + opts.separation_penalty * (jnp.sum(predicted) - terms.separation_sum)


def stationarity(model: QuadraticModel, sub: StageQP, dx, du):
    """Scaled Lagrangian gradient at the linearisation point: at the QP solution (dx, du) it
    equals -H dz, measured as ||H dz||_inf / (1 + ||grad J||_inf)."""
    H_dz = jnp.concatenate([jnp.einsum("kij,kj->ki", model.Hx, dx).ravel(),
                            jnp.einsum("kij,kj->ki", model.Hu, du).ravel()])
    return jnp.max(jnp.abs(H_dz)) / gradient_scale(sub)


def termination_status(finite, stationary, terms: MeritTerms, iteration, opts: SolverOptions):
    """The status after an iteration: FAILED if a non-finite value appeared; CONVERGED if
    stationary and feasible to `tol_feas`; INFEASIBLE if stationary with the dynamics met but
    a state bound or separation constraint violated (the EV cannot meet it from x0); MAX_ITER
    otherwise (the loop stops at `max_iter`)."""
    return jnp.select(
        [~finite, stationary & (terms.feasibility <= opts.tol_feas),
         stationary & (terms.defect_max <= opts.tol_feas), iteration >= opts.max_iter],
        [FAILED, CONVERGED, INFEASIBLE, MAX_ITER], default=MAX_ITER)


def _iterate(it: _Iterate, params: OCPParams, cfg: PlannerConfig, opts: SolverOptions,
             bd: Bounds) -> _Iterate:
    """One SQP iteration: QP step, merit line search, termination test."""
    xs, us, rho = it.x, it.u, opts.bound_penalty
    model, sub = linearise(xs, us, params, cfg, opts, bd)
    augmented, lam = uses_augmented_lagrangian(params, opts), None
    if augmented:
        lam = separation_multipliers(it.y)
        step, model, sub, merit_model = augmented_step(model, sub, lam, it.y, opts)
    else:
        step, merit_model = qp_step(sub, it.y, opts), model
    qp = step.solution
    dx, du = qp.x, qp.u
    stat = stationarity(model, sub, dx, du)

    mu = jnp.maximum(it.mu, 1.1 * jnp.max(jnp.abs(qp.costate)))
    rho_sep = opts.separation_penalty
    slope = merit_slope(merit_model, sub, xs, dx, du, it.terms, mu, opts, bd)
    point_at = lambda alpha: (xs + alpha * dx, jnp.clip(us + alpha * du, bd.u_lo, bd.u_hi))

    def trial(alpha):
        terms = merit_terms(*point_at(alpha), params, cfg, bd, opts, lam)
        return merit(terms, mu, rho, rho_sep), terms

    steps = jnp.asarray(0.5 ** np.arange(opts.ls_steps))
    k, terms, full_merit = backtrack(trial, merit(it.terms, mu, rho, rho_sep), slope, steps)
    x_new, u_new = point_at(steps[k])

    finite = (jnp.all(jnp.isfinite(x_new)) & jnp.all(jnp.isfinite(u_new))
              & jnp.isfinite(stat) & jnp.isfinite(full_merit))
    iteration = it.iteration + 1
    stationary, y = step.solved & (stat <= opts.tol_stat), qp.multipliers
    if augmented:
        # stationary for the augmented Lagrangian is stationary for the OCP's Lagrangian once
        # the multipliers are at their update's fixed point (complementarity, in g's units)
        g = planned_separation(x_new, params, cfg)
        lam_new = updated_separation_multipliers(g, lam, opts)
        stationary &= jnp.max(jnp.abs(lam_new - lam)) <= opts.tol_feas * opts.separation_al_weight
        y = y._replace(c=-lam_new)
        terms = terms._replace(augmented=augmented_term(g - opts.separation_al_margin, lam_new[1:],
                                                        opts.separation_al_weight))
    status = termination_status(finite, stationary, terms, iteration, opts)
    new = _Iterate(x_new, u_new, terms, y, qp.costate, mu, iteration, it.qp_iterations + qp.iterations,
                   status, stat, (status != MAX_ITER) | (iteration >= opts.max_iter))
    # a non-finite step is not taken: keep the last finite iterate
    return jax.tree.map(lambda a, b: jnp.where(finite, a, b), new,
                        it._replace(status=FAILED, iteration=iteration, done=True))


def solve(params: OCPParams, x_init, u_init, cfg: PlannerConfig, opts: SolverOptions,
          multipliers: StageVectors | None = None) -> SQPResult:
    """Solve one OCP from the initial guess (x_init (N+1, 5), u_init (N, 2)); x_init[0] is
    replaced by params.x0 and u_init is clipped to the input bounds. multipliers: optional
    bound multipliers of a similar problem (`SQPResult.multipliers`, shifted), the first
    QP's warm start (default zero)."""
    require_float64("jaxpto's SQP solver (Planner.step_fn, Planner.policy(), sqp.solve)")
    bd = Bounds.of(cfg)
    x0, u0 = initial_point(params, x_init, u_init, bd)
    y0 = cold_multipliers(params, cfg) if multipliers is None else multipliers
    lam0 = separation_multipliers(y0) if uses_augmented_lagrangian(params, opts) else None
    start = _Iterate(x0, u0, merit_terms(x0, u0, params, cfg, bd, opts, lam0), y0, jnp.zeros((cfg.horizon, NX)),
                     jnp.zeros(()), jnp.array(0),
                     jnp.array(0), jnp.array(MAX_ITER), jnp.array(jnp.inf), jnp.array(False))
    final = jax.lax.while_loop(lambda it: ~it.done, lambda it: _iterate(it, params, cfg, opts, bd), start)
    # a solve that failed from its start (non-finite data) has no finite cost or residuals:
    # report them as inf, never NaN
    finite_or_inf = lambda a: jnp.where(jnp.isfinite(a), a, jnp.inf)
    separation = final.terms.separation_max if has_separation(params) else jnp.zeros(())
    return SQPResult(final.x, final.u, finite_or_inf(final.terms.cost), final.status, final.iteration,
                     final.qp_iterations, finite_or_inf(final.stationarity),
                     finite_or_inf(final.terms.feasibility), final.y, finite_or_inf(separation), final.costate)


def _shift_stages(a):
    """Drop the first stage and repeat the last: a (..., K, n) -> same shape."""
    return jnp.concatenate([a[..., 1:, :], a[..., -1:, :]], axis=-2)


def shift(xs, us, dt: float):
    """Warm start for the next control step: drop the first stage, repeat the last input,
    propagate the last state. xs (..., N+1, 5), us (..., N, 2) -> same shapes."""
    x_last = jnp.vectorize(lambda x, u: rk4_step(x, u, dt), signature="(n),(m)->(n)")(
        xs[..., -1, :], us[..., -1, :])
    return jnp.concatenate([xs[..., 1:, :], x_last[..., None, :]], axis=-2), _shift_stages(us)


def shift_multipliers(multipliers: StageVectors) -> StageVectors:
    """The inequality multipliers shifted like the plan (`shift`): each stage gets the next
    one's, the last is repeated. x (..., N+1, 5), u (..., N, 2), c (..., N+1, nc) -> same shapes."""
    return jax.tree.map(_shift_stages, multipliers)
