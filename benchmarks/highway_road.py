"""highway-env's step with its stock Road and with sim.highway.road.VectorisedRoad, and the cost of its observations.

highway-v0, lanes_count=3, vehicles_count=50, policy_frequency = simulation_frequency = 10,
duration 40 s, densities 1 and 2: the median wall time of `env.unwrapped.step(None)` (the
ego, highway-env's default controlled vehicle, keeps its last action; IDM/MOBIL traffic;
with the default Kinematics observation, and with the cheapest one, AttributesObservation
["time"]) over episodes with seeds 0, 1, 2 (an episode
ends at terminated or truncated), with the stock road and with the vectorised one, in the
same process; then, with the vectorised road, the median time of
`env.unwrapped.observation_type.observe()` for several observation configs (for an adapter
that ignores the observation: the cheapest one).
Run:  python benchmarks/highway_road.py [--seeds 0,1,2] [--densities 1,2]
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import highway_env
import numpy as np

from sim.highway.road import use_vectorised_road

BASE = {"lanes_count": 3, "vehicles_count": 50, "policy_frequency": 10, "simulation_frequency": 10, "duration": 40}

OBSERVATIONS = {
    "Kinematics (default)": {"type": "Kinematics"},
    "Kinematics, normalize=False, vehicles_count=1": {"type": "Kinematics", "normalize": False, "vehicles_count": 1},
    "Kinematics, vehicles_count=1, features=['presence'], normalize=False": {
        "type": "Kinematics", "vehicles_count": 1, "features": ["presence"], "normalize": False},
    "TimeToCollision": {"type": "TimeToCollision"},
    "AttributesObservation, attributes=[]": {"type": "AttributesObservation", "attributes": []},
    "AttributesObservation, attributes=['time']": {"type": "AttributesObservation", "attributes": ["time"]},
    "OccupancyGrid (default)": {"type": "OccupancyGrid"},
    "LidarObservation (default)": {"type": "LidarObservation"},
}


def step_times(density, seed, vectorised, observation=None):
    """Wall times (s) of every env.unwrapped.step(None) of one episode (and, where
    observation is given, of observe() after each step)."""
    config = dict(BASE, vehicles_density=density)
    if observation is not None:
        config["observation"] = observation
    env = gym.make("highway-v0", config=config)
    env.reset(seed=seed)
    if vectorised:
        use_vectorised_road(env)
    base = env.unwrapped
    steps, observes = [], []
    while True:
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = base.step(None)
        t1 = time.perf_counter()
        steps.append(t1 - t0)
        if observation is not None:
            t0 = time.perf_counter()
            base.observation_type.observe()
            observes.append(time.perf_counter() - t0)
        if terminated or truncated:
            break
    env.close()
    return steps, observes


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--densities", default="1,2")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    densities = [float(d) for d in args.densities.split(",")]
    print(f"highway-env {highway_env.__version__ if hasattr(highway_env, '__version__') else '?'}, "
          f"numpy {np.__version__}, Python {platform.python_version()} on {platform.machine()}")
    print(f"highway-v0 {BASE}, seeds {seeds}\n")
    print("| density | observation | stock ms/step (median) | vectorised ms/step (median) | speed-up | steps (stock, vectorised) |")
    print("|---|---|---|---|---|---|")
    cheapest = "AttributesObservation, attributes=['time']"
    for density in densities:
        for obs_name in ("Kinematics (default)", cheapest):
            stock, fast = [], []
            for seed in seeds:   # interleaved, so that a change of machine load hits both
                stock += step_times(density, seed, False, OBSERVATIONS[obs_name])[0]
                fast += step_times(density, seed, True, OBSERVATIONS[obs_name])[0]
            ms_stock, ms_fast = 1e3 * np.median(stock), 1e3 * np.median(fast)
            print(f"| {density:g} | {obs_name} | {ms_stock:.2f} | {ms_fast:.2f} | {ms_stock / ms_fast:.2f}x | "
                  f"{len(stock)}, {len(fast)} |", flush=True)

    print(f"\nobserve() with the vectorised road (density {densities[0]:g}, seed {seeds[0]}: "
          f"median over the episode's steps; step includes that observation)\n")
    print("| observation config | observe() ms (median) | step ms (median) |")
    print("|---|---|---|")
    for name, observation in OBSERVATIONS.items():
        try:
            steps, observes = step_times(densities[0], seeds[0], vectorised=True, observation=observation)
        except Exception as error:   # noqa: BLE001  (a config this env cannot use: say so)
            print(f"| {name} | failed: {type(error).__name__}: {error} | |", flush=True)
            continue
        print(f"| {name} | {1e3 * np.median(observes):.3f} | {1e3 * np.median(steps):.2f} |", flush=True)


if __name__ == "__main__":
    main()
