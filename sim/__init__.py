"""sim: the closed-loop traffic simulator of SPEC §7 and the episode metrics of SPEC §8.

    scenario.py   Scenario pytree, the paper's scenario, JSON in/out
    geometry.py   vehicle footprints and their overlap (separating axes)
    traffic.py    IDM motion of the surrounding vehicles
    metrics.py    episode log -> Table II metrics
    closed_loop.py  lax.scan over steps: perceive, plan, apply, move traffic, log
"""

import jaxpto  # noqa: F401  (first: enables float64, as everywhere in the project)

from .closed_loop import EpisodeLog, StepLog, run_episode, simulate
from .metrics import collision_steps, episode_metrics
from .scenario import Scenario, paper_scenario, stack_scenarios
from .traffic import IDMParams, find_leaders, idm_acceleration, traffic_step

# The public names of `sim`, in one list.
__all__ = [
    # scenario
    "Scenario", "paper_scenario", "stack_scenarios",
    # traffic
    "IDMParams", "idm_acceleration", "find_leaders", "traffic_step",
    # metrics
    "episode_metrics", "collision_steps",
    # closed loop
    "run_episode", "simulate", "EpisodeLog", "StepLog",
]
