"""jaxpto: real-time parallel trajectory optimisation in JAX (see README.md).

jaxpto computes in float64; importing it changes no global JAX setting (`jaxpto.precision`).
"""

from .compile import jit
from .config import PlannerConfig, SolverOptions
from . import implicit
from .ocp import OCPSolution, solve_ocp, solve_ocp_fn
from .perception import perceive
from .planner import Plan, Planner, PlannerMemory, PlannerPolicy
from .policy import Policy
from .precision import Float64Required, float64
from .sqp import STATUS_NAMES

__all__ = ["jit", "PlannerConfig", "SolverOptions", "solve_ocp", "solve_ocp_fn", "implicit", "OCPSolution",
           "Planner", "Plan", "PlannerMemory", "PlannerPolicy", "Policy", "perceive", "STATUS_NAMES",
           "float64", "Float64Required"]
