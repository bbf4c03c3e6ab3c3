"""The planner (SPEC §6): all candidates solved as batch lanes of one SQP, then decided.

`Planner(cfg, candidates).step(memory, x, svs)` validates its input and calls one jitted
program; `Planner.step_fn` is the same step as a pure, traceable function of pytrees, for
use inside your own `jit` / `lax.scan` / `vmap`; `Planner.policy()` is the planner as a
`jaxpto.policy.Policy`, the form the simulators take. The memory (every candidate's warm
start and the previous goal) is a pytree.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import candidates as candidate_sets
from . import implicit, sqp
from .compile import jit
from .config import PlannerConfig, SolverOptions
from .costs import OCPParams
from .decision import decide
from .failsafe import braking_plan, overlap_free
from .guesses import lateral_move
from .model import NU, NX, predict_svs
from .perception import perceive
from .precision import in_float64
from .qp import StageVectors, zero_multipliers
from .separation import n_separated, separation_svs
from .road import nearest_lane_centre
from .validation import as_array, as_mask

# The planner's default: warm-started SQP capped at five iterations per control step, QPs to
# 1e-8 by the active-set method warm-started from the previous multipliers (its fallback, the
# interior point, capped at 15 iterations). Why five: README, "Why the default step does five
# SQP iterations"; benchmarks/closed_loop_modes.py compares the modes in closed loop.
PLANNER_OPTIONS = SolverOptions(max_iter=5, qp_tol=1e-8, qp_max_iter=15)
# On a CPU a batched computation costs about the sum of its lanes, so the safe formulation's
# planner solves the QP fallback one candidate after another when at most this many need it
# (`SolverOptions.qp_fallback_serial`; README, "The fallback for the few candidates that need it")
SERIAL_FALLBACK_ON_CPU = 2
# the safe formulation: a candidate whose separation constraints are violated by more than
# this (the normalised distance g of `jaxpto.separation`) is not admissible
SEPARATION_TOL = 0.01


class PlannerMemory(NamedTuple):
    """What the planner carries between steps: x (B, N+1, 5), u (B, N, 2) every
    candidate's warm start; y_prev () the previous chosen lateral goal (m); multipliers
    (StageVectors x (B, N+1, 5), u (B, N, 2)) every candidate's bound multipliers, the warm
    start of its first QP."""

    x: jax.Array
    u: jax.Array
    y_prev: jax.Array
    multipliers: StageVectors


class Plan(NamedTuple):
    """The result of one planning step (B candidates, M perceived SVs).

    u0 (2,) input to apply; choice () chosen candidate (-1: the fail-safe); y_goal, v_ref ()
    its target (the fail-safe's: its lane centre, 0 m/s);
    x (B, N+1, 5), u (B, N, 2) every candidate's trajectory; status (B,) int codes
    (`jaxpto.STATUS_NAMES`); iterations (B,) SQP iterations; qp_iterations (B,) QP
    iterations of all its QPs; cost (B,) J; admissible (B,); score (B,)
    evaluation (inf if not admissible); sub_costs (B, 4); min_h (B,); no_safe_candidate ();
    perceived (M, 4), perceived_mask (M,), perceived_index (M,) the SVs planned against;
    separation (B,) each candidate's largest separation violation (0 in the paper's
    formulation); fail_safe () whether the fail-safe drives this step; fail_safe_x (N+1, 5)
    the fail-safe's braking plan and fail_safe_clear () whether it keeps its footprint apart
    from every SV's prediction (the safe formulation; False and the current state repeated in
    the paper's).
    """

    u0: jax.Array
    choice: jax.Array
    y_goal: jax.Array
    v_ref: jax.Array
    x: jax.Array
    u: jax.Array
    status: jax.Array
    iterations: jax.Array
    qp_iterations: jax.Array
    cost: jax.Array
    admissible: jax.Array
    score: jax.Array
    sub_costs: jax.Array
    min_h: jax.Array
    no_safe_candidate: jax.Array
    perceived: jax.Array
    perceived_mask: jax.Array
    perceived_index: jax.Array
    separation: jax.Array
    fail_safe: jax.Array
    fail_safe_x: jax.Array
    fail_safe_clear: jax.Array


def cold_memory(x, targets, y_prev, cfg: PlannerConfig) -> PlannerMemory:
    """Initial warm starts: a 3 s lateral move to each candidate's goal at the current speed."""
    speed = jnp.maximum(x[3], 1.0)
    xs, us = jax.vmap(lambda y: lateral_move(x, y, speed, 3.0, cfg))(targets[:, 0])
    multipliers = jax.vmap(lambda _: zero_multipliers(cfg.horizon, NX, NU, n_separated(cfg)))(targets[:, 0])
    return PlannerMemory(xs, us, jnp.asarray(y_prev, jnp.float64), multipliers)


def plan_step(memory: PlannerMemory, x, svs, targets, cfg: PlannerConfig, opts: SolverOptions,
              valid=None, values=None):
    """One planning step, pure. x (5,) EV state; svs (n, 4); targets (B, 2) (y_g, v_ref);
    valid: optional (n,) bool of real SV rows; values: optional {name: scalar} of
    `PlannerConfig.tunable` fields that replace cfg's, as differentiable inputs (the
    candidates' solves by `jaxpto.implicit`). Returns (Plan, next PlannerMemory).

    The safe formulation (cfg.safe) keeps the paper's costs (against the nearest
    cfg.n_perceived SVs) and adds separation constraints against each lane's leader and
    follower; it admits only candidates that are not failed, keep their separation (to
    SEPARATION_TOL) and whose footprints stay apart from every SV's constant-velocity prediction
    over the whole horizon, and drives the fail-safe when none is."""
    values = {} if values is None else values
    cfg_static, cfg = cfg, cfg.with_values(values)
    perceived, mask, index = perceive(x, svs, cfg.n_perceived, valid)
    svs_pred = predict_svs(perceived, cfg.horizon, cfg.dt)
    separation = separation_svs(x, svs, cfg, valid) if cfg.safe else None
    params = OCPParams(x, svs_pred, mask, targets[:, 0], targets[:, 1], separation)
    solve = jax.vmap(implicit.solve, in_axes=(OCPParams(None, None, None, 0, 0, None), 0, 0, None, None, 0, None))
    result = solve(params, memory.x, memory.u, cfg_static, opts, memory.multipliers, values)
    failed = result.status == sqp.FAILED
    usable = ~failed
    if cfg.safe:      # footprints apart from every SV's prediction, over the whole horizon
        every = predict_svs(svs, cfg.horizon, cfg.dt)
        real = jnp.ones(svs.shape[:1], bool) if valid is None else valid
        clear = lambda xs: overlap_free(xs, every, real)
        usable = usable & jax.vmap(clear)(result.x) & (result.separation <= SEPARATION_TOL)
    decision = decide(result.x, result.u, targets[:, 0], memory.y_prev, svs_pred, mask, cfg, usable)
    c = decision.choice
    if cfg.safe:
        lane = nearest_lane_centre(x[1], cfg.lanes)
        fail_safe_x, fail_safe_u = braking_plan(x, lane, cfg)
        engaged = decision.no_safe_candidate
        u0 = jnp.where(engaged, fail_safe_u[0], result.u[c, 0])
        choice = jnp.where(engaged, -1, c)
        y_goal, v_ref = jnp.where(engaged, lane, targets[c, 0]), jnp.where(engaged, 0.0, targets[c, 1])
        fail_safe_clear = clear(fail_safe_x)
    else:
        u0, choice, y_goal, v_ref = result.u[c, 0], c, targets[c, 0], targets[c, 1]
        engaged, fail_safe_clear = jnp.array(False), jnp.array(False)
        fail_safe_x = jnp.broadcast_to(x, (cfg.horizon + 1, NX))
    plan = Plan(u0=u0, choice=choice, y_goal=y_goal, v_ref=v_ref,
                x=result.x, u=result.u, status=result.status, iterations=result.iterations,
                qp_iterations=result.qp_iterations, cost=result.cost, admissible=decision.admissible,
                score=decision.score, sub_costs=decision.sub_costs, min_h=decision.min_h,
                no_safe_candidate=decision.no_safe_candidate, perceived=perceived,
                perceived_mask=mask, perceived_index=index, separation=result.separation,
                fail_safe=engaged, fail_safe_x=fail_safe_x, fail_safe_clear=fail_safe_clear)
    # warm starts: each candidate's own solution shifted; a failed one starts afresh
    xs_next, us_next = sqp.shift(result.x, result.u, cfg.dt)
    fresh = cold_memory(xs_next[c, 0], targets, 0.0, cfg)
    restart = lambda cold, warm: jnp.where(failed.reshape(failed.shape + (1,) * (warm.ndim - 1)), cold, warm)
    warm = PlannerMemory(xs_next, us_next, y_goal, sqp.shift_multipliers(result.multipliers))
    memory = warm._replace(x=restart(fresh.x, warm.x), u=restart(fresh.u, warm.u),
                           multipliers=jax.tree.map(restart, fresh.multipliers, warm.multipliers))
    return plan, memory


_plan_step_jit = jit(plan_step, static_argnames=("cfg", "opts"))


@dataclasses.dataclass(frozen=True)
class PlannerPolicy:
    """The planner as a `jaxpto.policy.Policy`: state = the PlannerMemory; info = the Plan.

    cfg, options: as the Planner's; targets: the candidates ((y_goal, v_ref), ...) as a tuple
    (hashable); name: the candidate set's name."""

    cfg: PlannerConfig
    targets: tuple
    options: SolverOptions
    name: str

    def init(self, ego, svs=None) -> PlannerMemory:
        """Cold warm starts from ego (5,); the previous goal is the lane centre nearest to it."""
        ego = jnp.asarray(ego)
        return cold_memory(ego, jnp.asarray(self.targets), nearest_lane_centre(ego[1], self.cfg.lanes), self.cfg)

    def step(self, memory: PlannerMemory, ego, svs, valid=None):
        plan, memory = self.plan(memory, ego, svs, valid)
        return plan.u0, memory, plan

    def plan(self, memory: PlannerMemory, ego, svs, valid=None, values=None):
        """`plan_step` with this policy's candidates, config and options: (Plan, PlannerMemory)."""
        return plan_step(memory, ego, svs, jnp.asarray(self.targets), self.cfg, self.options, valid, values)

    def with_values(self, values: Mapping) -> "ValuedPlannerPolicy":
        """This policy with the `PlannerConfig.tunable` fields in values {name: scalar}
        replacing the config's, as inputs (traced ones included) rather than constants."""
        return ValuedPlannerPolicy(self, values)


@dataclasses.dataclass(frozen=True, eq=False)
class ValuedPlannerPolicy:
    """A `PlannerPolicy` whose tunable fields are values {name: scalar} (traced ones included),
    as a `jaxpto.policy.Policy`: the plans are those of cfg.replace(**values) up to round-off,
    and one compiled program serves every value. `cfg` is the policy's own (the values are
    not in it). Not hashable: build it inside the traced function (`PlannerPolicy.with_values`)."""

    policy: PlannerPolicy
    values: Mapping

    @property
    def cfg(self) -> PlannerConfig:
        return self.policy.cfg

    @property
    def name(self) -> str:
        return self.policy.name

    def init(self, ego, svs=None) -> PlannerMemory:
        return self.policy.init(ego, svs)

    def step(self, memory: PlannerMemory, ego, svs, valid=None):
        plan, memory = self.policy.plan(memory, ego, svs, valid, self.values)
        return plan.u0, memory, plan


def default_options(cfg: PlannerConfig) -> SolverOptions:
    """The options `Planner(cfg)` plans with when given none: PLANNER_OPTIONS (a warm-started
    SQP capped at 5 iterations), and in the safe formulation on a CPU backend
    (`jax.default_backend()`) the QP fallback serial for up to SERIAL_FALLBACK_ON_CPU
    candidates (`batching.when_any`, which keeps a batch batched when all its lanes need the
    fallback, PTO1's one included). It changes the iterates by round-off only. The fallback
    stays batched in the paper's formulation, whose QPs rarely need it, and on a GPU, where a
    batch costs about one lane (README, "The fallback for the few candidates that need it")."""
    if cfg.safe and jax.default_backend() == "cpu":
        return dataclasses.replace(PLANNER_OPTIONS, qp_fallback_serial=SERIAL_FALLBACK_ON_CPU)
    return PLANNER_OPTIONS


class Planner:
    """Batched candidates + decision, warm-started step by step (SPEC §6, §10).

    cfg: PlannerConfig (default preset if None); candidates: "pto1" | "pto3" | "pto6" or a
    list of (y_goal, v_ref); options: SolverOptions (default `default_options`: a
    warm-started SQP capped at 5 iterations; SolverOptions() converges fully;
    SolverOptions.real_time() does one iteration).
    """

    def __init__(self, cfg: PlannerConfig | None = None, candidates="pto6",
                 options: SolverOptions | None = None):
        self.cfg = PlannerConfig() if cfg is None else cfg
        if not isinstance(self.cfg, PlannerConfig):
            raise ValueError(f"cfg must be a PlannerConfig, got {type(self.cfg).__name__}")
        self.options = default_options(self.cfg) if options is None else options
        if not isinstance(self.options, SolverOptions):
            raise ValueError(f"options must be a SolverOptions, got {type(self.options).__name__}")
        self.targets = candidate_sets.resolve(candidates, self.cfg)
        self.candidates = candidates if isinstance(candidates, str) else "custom"

    @property
    def n_candidates(self) -> int:
        return self.targets.shape[0]

    def policy(self) -> PlannerPolicy:
        """This planner as a `jaxpto.policy.Policy` (for `sim.run_episode`, `sim.simulate`,
        `sim.run_batch` and other simulators)."""
        return PlannerPolicy(self.cfg, tuple(map(tuple, self.targets.tolist())), self.options, self.candidates)

    @in_float64
    def init(self, x0) -> PlannerMemory:
        """The memory before the first step, for the EV at x0 (5,)."""
        x0 = as_array(x0, (NX,), "x0")
        return self.policy().init(x0)

    def step_fn(self, memory: PlannerMemory, x, svs, valid=None, values=None):
        """The planning step as a pure function (no validation), for jit/scan/vmap; it needs
        JAX's 64-bit mode (`jaxpto.precision`)."""
        return plan_step(memory, x, svs, jnp.asarray(self.targets), self.cfg, self.options, valid, values)

    @in_float64
    def step(self, memory: PlannerMemory, x, svs, valid=None, values=None):
        """Plan from the EV state x (5,) among the SVs svs (n, 4) [ox, oy, vx, vy].

        valid: optional (n,) bool marking real rows (pad svs to a fixed n to avoid
        recompiling when the number of vehicles changes). values: optional {name: number}
        of `PlannerConfig.tunable` fields that replace the config's, as inputs of the
        compiled step: a sweep over them compiles once, and the plan is that of
        cfg.replace(**values) up to round-off. Returns (Plan, PlannerMemory).
        """
        x = as_array(x, (NX,), "x")
        svs = as_array(svs, (None, 4), "svs")
        self._check_memory(memory)
        valid = as_mask(valid, svs.shape[0], "valid")          # None: every row real
        values = self.cfg.checked_values(values)
        return _plan_step_jit(memory, x, svs, jnp.asarray(self.targets), self.cfg, self.options, valid,
                              values or None)

    def _check_memory(self, memory) -> None:
        if not isinstance(memory, PlannerMemory):
            raise ValueError(f"memory must be the PlannerMemory from Planner.init/step, got {type(memory).__name__}")
        B, N = self.n_candidates, self.cfg.horizon
        if not isinstance(memory.multipliers, StageVectors):
            raise ValueError(f"memory.multipliers must be a StageVectors, got {type(memory.multipliers).__name__}")
        checks = [("x", memory.x, (B, N + 1, NX)), ("u", memory.u, (B, N, NU)), ("y_prev", memory.y_prev, ()),
                  ("multipliers.x", memory.multipliers.x, (B, N + 1, NX)),
                  ("multipliers.u", memory.multipliers.u, (B, N, NU))]
        if self.cfg.safe:
            checks.append(("multipliers.c", memory.multipliers.c, (B, N + 1, n_separated(self.cfg))))
        for name, value, shape in checks:
            if tuple(np.shape(value)) != shape:
                raise ValueError(f"memory.{name} has shape {np.shape(value)}, expected {shape} for this planner")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"memory.{name} contains NaN or inf")
