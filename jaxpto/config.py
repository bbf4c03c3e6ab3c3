"""Planner configuration: every parameter of SPEC §2-§6 as a frozen, hashable dataclass.

`PlannerConfig()` is the `default` preset: the safe formulation (`safety="safe"`, beyond the
paper: lane-aware perception, footprint separation with responsibility margins as
constraints, a fail-safe; README "The safe formulation") with the paper's costs and the
safety weight lambda = 5e5. `PlannerConfig.reproduction()` is the paper's formulation
(`safety="paper"`, SPEC §4) with lambda = 5e5, which reproduces the paper's behaviour (Table
II); `PlannerConfig.paper()` holds every value as printed in the paper (lambda = 5, with
which the safety term is negligible, SPEC §9.1). Being frozen and hashable,
a config is a static argument of the jitted solver: two configs that compare equal share one
compiled program.

`SolverOptions` holds the numerical options of the SQP and its QP (tolerances, iteration
caps); it is separate from the problem so that the same problem can be solved to full
convergence or in real-time mode.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

from .road import LANES
from .validation import as_floats, as_scalar, check_nonnegative, check_positive, is_number


# The numeric fields a gradient can flow to (`jaxpto.implicit`): the scalar parameters of the
# costs, the bounds, the safe formulation and the decision. Not the time grid (horizon, dt),
# the counts, the lanes or the decision's weight tuple.
TUNABLE = ("v_goal", "q_py", "q_v", "r_a", "r_omega_dot", "qt_py", "qt_theta", "qt_omega",
           "ell_a", "ell_b", "safety_c", "safety_eta", "safety_eps", "safety_lambda", "safety_gamma",
           "v_min", "v_max", "theta_max", "omega_max", "py_min", "py_max", "a_min", "a_max",
           "omega_dot_max", "eval_gamma", "rss_braking", "rss_reaction", "separation_margin")


class Ellipse(NamedTuple):
    """The safety barrier's ellipse: semi-axes a along x and b along y (m)."""

    a: float
    b: float


@dataclass(frozen=True)
class PlannerConfig:
    """Problem parameters of SPEC §2-§6 (units: m, s, rad). Keyword per parameter."""

    # horizon and model (§2, §4)
    horizon: int = 50                 # N, number of shooting intervals
    dt: float = 0.1                   # Ts, s
    v_goal: float = 15.0              # v_g, cruise speed, m/s
    # tracking and input weights (§4)
    q_py: float = 1e3
    q_v: float = 1e5
    r_a: float = 2e4
    r_omega_dot: float = 1e6
    qt_py: float = 1e9
    qt_theta: float = 1e9
    qt_omega: float = 1e6
    # spatiotemporal safety term (§4)
    ell_a: float = 3.0                # ellipse semi-axis along x, m
    ell_b: float = 2.0                # ellipse semi-axis along y, m
    safety_c: float = 8.0
    safety_eta: float = 1.0
    safety_eps: float = 1e-5
    safety_lambda: float = 5e5        # paper prints 5 (§9.1)
    safety_gamma: float = 50.0        # discount, in steps (§9.3)
    n_perceived: int = 3              # M
    # bounds (§2)
    v_min: float = 0.0
    v_max: float = 24.0
    theta_max: float = 0.227
    omega_max: float = 5.0
    py_min: float = -10.5
    py_max: float = -1.5
    a_min: float = -1.5
    a_max: float = 3.0
    omega_dot_max: float = 2.0
    # candidates and decision (§6)
    lanes: tuple[float, ...] = LANES
    eval_weights: tuple[float, float, float, float] = (2500.0, 150.0, 100.0, 100.0)
    n_c: int = 10
    eval_gamma: float = 40.0
    # the formulation: "safe" (beyond the paper, the default) or "paper" (SPEC §4)
    safety: str = "safe"
    # the safe formulation (README "The safe formulation")
    a_emergency: float = -6.0         # the fail-safe's braking, m/s^2 (nominal plans keep a_min)
    rss_braking: float = 6.0          # braking every vehicle can do, in the responsibility gap, m/s^2
    rss_reaction: float = 0.1         # reaction time in the responsibility gap, s
    separation_margin: float = 0.25   # clearance kept beyond the footprints, m

    @classmethod
    def paper(cls, **overrides) -> "PlannerConfig":
        """Every value as printed in the paper (the paper's formulation, lambda = 5);
        `overrides` as in the constructor."""
        return cls(**{"safety_lambda": 5.0, "safety": "paper", **overrides})

    @classmethod
    def reproduction(cls, **overrides) -> "PlannerConfig":
        """The paper's formulation with lambda = 5e5: the reproduction of its Table II
        (SPEC §9.1); `overrides` as in the constructor."""
        return cls(**{"safety": "paper", **overrides})

    @property
    def safe(self) -> bool:
        """Whether this is the safe formulation (`safety == "safe"`)."""
        return self.safety == "safe"

    def __post_init__(self) -> None:
        for name in ("horizon", "n_perceived", "n_c"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name} must be an int, got {value!r}")
        if self.horizon < 2:
            raise ValueError(f"horizon must be at least 2 steps, got {self.horizon}")
        if self.n_perceived < 0:
            raise ValueError(f"n_perceived must be >= 0, got {self.n_perceived}")
        if not 0 <= self.n_c <= self.horizon:
            raise ValueError(f"n_c must lie in [0, horizon], got {self.n_c}")
        for name in ("dt", "ell_a", "ell_b", "safety_eta", "safety_eps", "safety_gamma",
                     "eval_gamma", "theta_max", "omega_max", "omega_dot_max"):
            check_positive(name, getattr(self, name))
        for name in ("q_py", "q_v", "qt_py", "qt_theta", "qt_omega", "safety_lambda",
                     "safety_c", "v_goal"):
            check_nonnegative(name, getattr(self, name))
        for name in ("r_a", "r_omega_dot"):   # the QP needs a positive definite input Hessian
            check_positive(name, getattr(self, name))
        for lo, hi in (("v_min", "v_max"), ("py_min", "py_max"), ("a_min", "a_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ValueError(f"need finite {lo} < {hi}, got {lo}={a!r}, {hi}={b!r}")
        if self.a_min > 0 or self.a_max < 0:
            raise ValueError("the input bounds must contain a = 0 (a_min <= 0 <= a_max)")
        if self.safety_eta < 1.0:
            # H = 2 / (eta + h) must stay positive and finite for every h >= -1
            raise ValueError(f"safety_eta must be >= 1 (H has a pole at h = -eta, and h >= -1), "
                             f"got {self.safety_eta!r}")
        if self.safety not in ("safe", "paper"):
            raise ValueError(f"safety must be 'safe' or 'paper', got {self.safety!r}")
        for name in ("rss_braking",):
            check_positive(name, getattr(self, name))
        for name in ("rss_reaction", "separation_margin"):
            check_nonnegative(name, getattr(self, name))
        if not (is_number(self.a_emergency) and self.a_emergency <= self.a_min):
            raise ValueError(f"a_emergency must be a number <= a_min = {self.a_min}, got {self.a_emergency!r}")
        if not self.v_min <= self.v_goal <= self.v_max:
            raise ValueError(f"v_goal must lie in [v_min, v_max] = [{self.v_min}, {self.v_max}], got {self.v_goal!r}")
        lanes = as_floats("lanes", self.lanes)
        if not lanes or not all(math.isfinite(y) and self.py_min <= y <= self.py_max for y in lanes):
            raise ValueError(f"lanes must be a non-empty tuple of finite lane centres within "
                             f"[py_min, py_max] = [{self.py_min}, {self.py_max}], got {self.lanes!r}")
        if any(right >= left for right, left in zip(lanes, lanes[1:])):
            raise ValueError(f"lanes must be strictly increasing (the right lane first, y to the left), "
                             f"got {self.lanes!r}")
        object.__setattr__(self, "lanes", lanes)
        weights = as_floats("eval_weights", self.eval_weights)
        if len(weights) != 4 or not all(math.isfinite(w) and w >= 0 for w in weights):
            raise ValueError(f"eval_weights must be 4 non-negative numbers, got {self.eval_weights!r}")
        object.__setattr__(self, "eval_weights", weights)

    @property
    def ellipse(self) -> Ellipse:
        """The barrier's semi-axes (ell_a, ell_b)."""
        return Ellipse(self.ell_a, self.ell_b)

    def replace(self, **changes) -> "PlannerConfig":
        """A copy with some parameters changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def tunable(self) -> dict[str, float]:
        """{name: value} of the `TUNABLE` fields: the point at which `jaxpto.implicit` takes
        gradients with respect to the configuration."""
        return {name: getattr(self, name) for name in TUNABLE}

    def with_values(self, values) -> "PlannerConfig":
        """This config with some `TUNABLE` fields set to `values` ({name: scalar array}, traced
        ones included), for use inside a traced function (`jaxpto.implicit.solve`). The copy is
        neither validated nor hashable (no static argument); `replace` gives a checked config."""
        unknown = sorted(set(values) - set(TUNABLE))
        if unknown:
            raise ValueError(f"not tunable PlannerConfig fields: {unknown}; tunable: {list(TUNABLE)}")
        copy = object.__new__(PlannerConfig)
        for f in dataclasses.fields(self):
            object.__setattr__(copy, f.name, values.get(f.name, getattr(self, f.name)))
        return copy

    def checked_values(self, values) -> dict:
        """values ({name: number} of `TUNABLE` fields, or None: none) as {name: float}, checked as
        this config's own fields are: ValueError naming a field that is not tunable, a value
        that is not a finite number, or one outside the field's range."""
        values = {} if values is None else dict(values)
        self.with_values(values)                             # the names: tunable fields only
        values = {name: as_scalar(value, f"values[{name!r}]") for name, value in values.items()}
        self.replace(**values)                               # the numbers: validated as a config's
        return values


@dataclass(frozen=True)
class SolverOptions:
    """Numerical options of the Gauss-Newton SQP (SPEC §5).

    max_iter       SQP iteration cap.
    tol_stat       stationarity tolerance: ||grad_z L||_inf / (1 + ||grad J||_inf).
    tol_feas       feasibility tolerance on dynamics defects and bound violations.
    qp_solver      "active_set": the warm-started active-set method (`active_set`);
                   "interior_point": the interior point alone (`interior_point`).
    qp_fallback    what solves a QP the active-set method has not solved: "interior_point"
                   or None (the SQP then takes the active-set method's last iterate).
    qp_active_set_iter  active-set iteration cap of each QP before the fallback.
    qp_fallback_serial  under `vmap` (the planner's candidates), when at most this many QPs of
                   the batch need the fallback, and not all of them, it solves them one after
                   another instead of solving the whole batch (`batching.when_any`); 0: the
                   whole batch. On a CPU the batch costs about the sum of its lanes, so this
                   is cheaper there (2 cuts the safe PTO6 step by about a third: README, "The
                   safe formulation"; the planner's default there, `planner.default_options`); on
                   a GPU, or under a further vmap (`sim.run_batch` on a GPU), keep 0. It
                   changes the iterates only by round-off.
    qp_fallback_marks_violated  the fallback's multipliers name its active set for the
                   active-set method (the next QP's warm start). With True a soft side that
                   its solution violates gets the penalty itself as its multiplier, which the
                   active-set method reads as violated; the interior point's own multiplier
                   there only approaches the penalty, so with False (the default: every result
                   in the README) the side is handed on as active and imposed. Warm-started at
                   the fallback's solution of an infeasible QP, the active-set method then
                   fails, and with True it stops after one iteration (tests/test_sqp.py).
    qp_max_iter    interior-point iteration cap of each QP.
    qp_tol         QP tolerance on its scaled KKT residuals and complementarity.
    ls_steps       number of backtracking step sizes tried (1, 1/2, ... 1/2^(ls_steps-1)).
    bound_penalty  L1 penalty on state-bound violations (exact penalty: with it the plan
                   stays finite and meaningful when the EV starts outside its bounds).
    separation_penalty  L1 penalty on violations of the safe formulation's separation
                   constraints (exact above their multipliers).
    separation_method  how the SQP imposes the separation constraints: "rows" (linearised into
                   general rows of the QP, soft with `separation_penalty`) or
                   "augmented_lagrangian" (a PHR augmented-Lagrangian term in the Gauss-Newton
                   model, so that the QP is box-constrained; its multipliers, capped at
                   `separation_penalty`, are updated after every SQP iteration and carried
                   like the rows' multipliers). Both have the same KKT points.
    separation_al_weight  the augmented Lagrangian's quadratic weight (per unit of g squared).
    separation_al_margin  the augmented Lagrangian imposes g >= this margin (>= 0, in g's
                   units). It approaches the constraint from the violated side, so a plan
                   stopped after a few SQP iterations violates g >= margin a little; a margin
                   near the planner's admissibility tolerance (0.01) keeps it within g >= -0.01.
    separation_al_pieces  how many times an SQP iteration of the augmented Lagrangian may
                   re-choose the term's active pieces at the QP's step and solve the QP again
                   (`sqp.augmented_step`: a semismooth Newton step on the linearised term);
                   0: the Gauss-Newton model of the linearisation point only, whose step runs
                   through the constraints it does not see yet, so that the multipliers swing
                   between 0 and the cap (docs/safe_step_cost.md).
    """

    max_iter: int = 200
    tol_stat: float = 1e-6
    tol_feas: float = 1e-9
    qp_solver: str = "active_set"
    qp_fallback: str | None = "interior_point"
    qp_active_set_iter: int = 12
    qp_fallback_serial: int = 0
    qp_fallback_marks_violated: bool = False
    qp_max_iter: int = 40
    qp_tol: float = 1e-9
    ls_steps: int = 12
    bound_penalty: float = 1e9
    separation_penalty: float = 1e8
    separation_method: str = "rows"
    separation_al_weight: float = 1e9
    separation_al_margin: float = 0.0
    separation_al_pieces: int = 2

    @classmethod
    def real_time(cls, iterations: int = 1, **overrides) -> "SolverOptions":
        """Real-time iteration: a fixed small number of SQP iterations per call (as ACADO's RTI)."""
        return cls(**{"max_iter": iterations, **overrides})

    def __post_init__(self) -> None:
        if self.qp_solver not in ("active_set", "interior_point"):
            raise ValueError(f"qp_solver must be 'active_set' or 'interior_point', got {self.qp_solver!r}")
        if self.qp_fallback not in ("interior_point", None):
            raise ValueError(f"qp_fallback must be 'interior_point' or None, got {self.qp_fallback!r}")
        if self.separation_method not in ("rows", "augmented_lagrangian"):
            raise ValueError("separation_method must be 'rows' or 'augmented_lagrangian', "
                             f"got {self.separation_method!r}")
        if not isinstance(self.qp_fallback_marks_violated, bool):
            raise ValueError(f"qp_fallback_marks_violated must be a bool, got {self.qp_fallback_marks_violated!r}")
        for name, least in (("max_iter", 1), ("qp_active_set_iter", 1), ("qp_max_iter", 1), ("ls_steps", 1),
                            ("qp_fallback_serial", 0), ("separation_al_pieces", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"{name} must be an int >= {least}, got {value!r}")
        for name in ("tol_stat", "tol_feas", "qp_tol", "bound_penalty", "separation_penalty",
                     "separation_al_weight"):
            check_positive(name, getattr(self, name))
        check_nonnegative("separation_al_margin", self.separation_al_margin)
