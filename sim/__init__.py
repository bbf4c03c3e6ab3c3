"""sim: the closed-loop traffic simulator of SPEC §7, the episode metrics of SPEC §8, and
evaluation at scale on random scenarios.

    scenario.py          Scenario pytree, the paper's scenario, JSON in/out
    traffic.py           IDM motion of the surrounding vehicles
    behaviour.py         SV modes beyond the paper: braking, speed changes, lane changes, cut-ins
    random_scenarios.py  seeded random congested scenarios with those modes
    metrics.py           episode log -> Table II metrics, contacts and who is at fault
    drivers.py           baseline drivers of the EV as policies: IDM + MOBIL, IDM lane keeping
    closed_loop.py       lax.scan over steps: the policy's input, the plant, the traffic, the log
    batch.py             many episodes in one program: vmap, chunks, devices, processes
    stats.py             rates with Wilson intervals, distributions
    surrogate.py         the closed loop made differentiable: softmin decision, smooth overlap, episode loss
    tune.py              Adam on log-parameters over a batch of scenarios (`python -m sim tune`)
"""

from .batch import BatchResult, episode_summary, run_batch
from .behaviour import Behaviour, BehaviourParams, TrafficState
from .closed_loop import EpisodeCarry, EpisodeLog, Rollout, run_episode, simulate
from .drivers import DRIVERS, DriverInfo, IDMDriver, driver
from .metrics import collision_steps, episode_metrics, trajectory_metrics
from .random_scenarios import SETTINGS, TrafficSettings, random_scenarios, scenario_at
from .scenario import Scenario, paper_scenario, stack_scenarios
from .stats import summarise, wilson_interval
from .traffic import IDMParams, find_leaders, idm_acceleration, traffic_step

# The public names of `sim`, in one list.
__all__ = [
    # scenario
    "Scenario", "paper_scenario", "stack_scenarios",
    # traffic
    "IDMParams", "idm_acceleration", "find_leaders", "traffic_step",
    "Behaviour", "BehaviourParams", "TrafficState",
    # random scenarios
    "TrafficSettings", "SETTINGS", "random_scenarios", "scenario_at",
    # metrics
    "episode_metrics", "collision_steps", "trajectory_metrics",
    # baseline drivers of the EV
    "IDMDriver", "DriverInfo", "driver", "DRIVERS",
    # closed loop
    "run_episode", "simulate", "EpisodeLog", "Rollout", "EpisodeCarry",
    # at scale
    "run_batch", "episode_summary", "BatchResult", "summarise", "wilson_interval",
]
