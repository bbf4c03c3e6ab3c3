"""jaxpto: real-time parallel trajectory optimisation in JAX (see README.md).

Importing jaxpto enables float64 in JAX (the weights span 1e3..1e9).
"""
import jax

jax.config.update("jax_enable_x64", True)

from .compile import jit  # noqa: E402
from .config import PlannerConfig, SolverOptions  # noqa: E402
from .ocp import OCPSolution, solve_ocp  # noqa: E402
from .perception import perceive  # noqa: E402
from .planner import Plan, Planner, PlannerMemory  # noqa: E402
from .sqp import STATUS_NAMES  # noqa: E402

__all__ = ["jit", "PlannerConfig", "SolverOptions", "solve_ocp", "OCPSolution", "Planner", "Plan",
           "PlannerMemory", "perceive", "STATUS_NAMES"]
