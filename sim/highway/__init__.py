"""jaxpto in highway-env (Leurent's `highway-env`, the field's common highway simulator): any
jaxpto policy as the ego driver of a highway-env environment, judged by highway-env's traffic
and collision check. Optional: `pip install -e '.[highway]'`; the rest of the project does not
import it.

- `frames`: highway-env's frame <-> jaxpto's (py = -2 - y, heading and yaw rate negated), and
  the planner's lanes for a highway-env road;
- `ego.JaxptoEgo`: the EV as a highway-env vehicle moved by jaxpto's model;
- `road.VectorisedRoad`: highway-env's road with its neighbour search and collision pre-check
  vectorised (the same traffic, bit for bit);
- `episode`: `run_episode(env, policy, seed)`, the baseline `HighwayEnvDriver` (highway-env's
  own IDM + MOBIL vehicle as the EV), crash attribution and metrics; `episode_log` turns an
  episode into the project's `sim.EpisodeLog` (its Rerun recordings, the same entity layout);
- `cli`: `python -m sim highway`.
"""

from .episode import (HighwayEnvDriver, HighwayLog, episode_log, episode_metrics, highway_config,  # noqa: F401
                      make_env, run_episode)
from .frames import ego_pose, ego_state, planner_config_for, sv_states  # noqa: F401
