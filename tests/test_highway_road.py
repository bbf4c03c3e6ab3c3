"""sim.highway.road.VectorisedRoad: the same neighbours and the same traffic as highway-env's Road.

Exact comparisons only (`is` for the neighbours, bit equality for the states): the vectorised
road must not change a single bit of the simulation.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("highway_env")

import gymnasium as gym
import highway_env  # noqa: F401  (registers the environments)
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, Obstacle

import sim.highway.road as road_module
from sim.highway.road import VectorisedRoad, use_vectorised_road

CHEAP_OBSERVATION = {"type": "TimeToCollision"}


def _env(vehicles_count, density, **extra):
    config = {"lanes_count": 3, "vehicles_count": vehicles_count, "vehicles_density": density,
              "policy_frequency": 10, "simulation_frequency": 10, "observation": CHEAP_OBSERVATION}
    config.update(extra)
    return gym.make("highway-v0", config=config)


def _assert_same_neighbours(road, lanes=None):
    """Road.neighbour_vehicles and VectorisedRoad.neighbour_vehicles on `road`, for every
    vehicle, on its lane and its side lanes (or on each of `lanes`): the same objects."""
    assert isinstance(road, VectorisedRoad)
    checked = 0
    for vehicle in road.vehicles:
        for lane_index in lanes or [None, vehicle.lane_index, *road.network.side_lanes(vehicle.lane_index)]:
            want = Road.neighbour_vehicles(road, vehicle, lane_index)
            got = road.neighbour_vehicles(vehicle, lane_index)
            assert got[0] is want[0] and got[1] is want[1], (vehicle, lane_index, want, got)
            checked += 1
    return checked


@pytest.mark.parametrize("vehicles_count, density, seed", [(30, 1, 0), (50, 2, 1)])
def test_neighbours_on_random_scenes(vehicles_count, density, seed):
    env = _env(vehicles_count, density)
    env.reset(seed=seed)
    use_vectorised_road(env)
    road = env.unwrapped.road
    road.objects.append(Obstacle(road, road.vehicles[3].position + [15.0, 0.0]))
    road.objects.append(Landmark(road, road.vehicles[5].position + [10.0, 0.0]))
    for _ in range(4):   # lane changes under way: vehicles between lanes
        for _ in range(3):
            env.unwrapped.step(None)
        assert _assert_same_neighbours(road) >= 3 * len(road.vehicles)
    env.close()


@pytest.mark.parametrize("angle", [0.0, 0.3])
def test_neighbours_ties_and_lane_bounds(angle):
    """Vehicles at equal longitudinal positions (ties: front, the last in list order; rear,
    the first), exactly at the lane's lateral bound (width / 2 + margin 1) and its
    longitudinal bounds (-5, length + 5), an obstacle and a landmark (ignored)."""
    network = RoadNetwork.straight_road_network(3, length=200.0, angle=angle, speed_limit=30)
    road = VectorisedRoad(network=network, np_random=np.random.RandomState(0))
    lanes = network.lanes_list()
    lane_indices = list(network.lanes_dict())
    for lane in lanes:
        for s in (-5.0, -5.0 - 1e-12, 0.0, 20.0, 20.0, 40.0, 40.0, 60.0, 195.0, 205.0, 205.0 - 1e-12):
            for lateral in (0.0, 3.0, -3.0, 3.0 + 1e-12, 2.0):
                road.vehicles.append(Vehicle(road, lane.position(s, lateral), lane.heading_at(s), 20.0))
    road.objects.append(Obstacle(road, lanes[1].position(40.0, 0.0)))
    road.objects.append(Landmark(road, lanes[1].position(30.0, 0.0)))
    assert _assert_same_neighbours(road, lane_indices) == 3 * len(road.vehicles)


def test_neighbours_whatever_the_rounding(monkeypatch):
    """The vectorised coordinates only pick candidates; the answer is the original's even if
    they differ from np.dot's rounding by far more than the last bit."""
    original = road_module._lane_coordinates
    rng = np.random.default_rng(0)

    def perturbed(positions, lane):
        s_hat, l_hat, scale = original(positions, lane)
        noise = 1e-3 * road_module._REL_TOL * scale
        return (s_hat + rng.uniform(-noise, noise, s_hat.shape),
                l_hat + rng.uniform(-noise, noise, l_hat.shape), scale)

    monkeypatch.setattr(road_module, "_lane_coordinates", perturbed)
    test_neighbours_ties_and_lane_bounds(0.3)
    env = _env(50, 2)
    env.reset(seed=3)
    use_vectorised_road(env)
    for _ in range(3):
        env.unwrapped.step(None)
    _assert_same_neighbours(env.unwrapped.road)
    env.close()


def _episode(seed, vectorised, obstacle, steps=30):
    """States of every vehicle after each of `steps` highway-env steps (IDM traffic, the ego
    keeping its action), with an obstacle in front of the ego or none (the two code paths of
    VectorisedRoad.step)."""
    env = _env(30, 3)
    env.reset(seed=seed)
    base = env.unwrapped
    ego_lane = base.road.network.get_lane(base.vehicle.lane_index)
    s_ego = ego_lane.local_coordinates(base.vehicle.position)[0]
    if obstacle:
        base.road.objects.append(Obstacle(base.road, ego_lane.position(s_ego + 60.0, 0.0)))
    if vectorised:
        use_vectorised_road(env)
        assert type(base.road) is VectorisedRoad
    else:
        assert type(base.road) is Road
    states = []
    for _ in range(steps):
        base.step(None)
        vehicles = base.road.vehicles
        states.append((
            np.array([v.position for v in vehicles]),
            np.array([v.heading for v in vehicles]),
            np.array([v.speed for v in vehicles]),
            np.array([v.crashed for v in vehicles]),
            [v.lane_index for v in vehicles],
            np.array([o.crashed or o.hit for o in base.road.objects]),
        ))
    rng_state = base.road.np_random.bit_generator.state
    env.close()
    return states, rng_state


@pytest.mark.parametrize("obstacle", [False, True])
def test_episode_bit_identical(obstacle, seed=0):
    stock, stock_rng = _episode(seed, vectorised=False, obstacle=obstacle)
    fast, fast_rng = _episode(seed, vectorised=True, obstacle=obstacle)
    assert len(stock) == len(fast)
    for k, (a, b) in enumerate(zip(stock, fast)):
        for name, x, y in zip(("position", "heading", "speed", "crashed", "lane", "object hit"), a, b):
            if isinstance(x, np.ndarray):
                assert x.dtype == y.dtype and np.array_equal(x, y), (k, name)
                assert x.tobytes() == y.tobytes(), (k, name)   # bit for bit (signed zeros too)
            else:
                assert x == y, (k, name)
    assert stock_rng == fast_rng
    # the collision path was exercised: crashes among the traffic (not only the ego)
    crashed = stock[-1][3]
    assert crashed.sum() >= 2
    assert crashed[1:].sum() >= 2, "no crash between two traffic vehicles: pick another seed"


def test_use_vectorised_road_needs_a_reset():
    # highway-env's constructor already resets once, so an env without a road is one whose
    # road was never built (or was dropped)
    env = _env(10, 1)
    env.unwrapped.road = None
    with pytest.raises(ValueError, match="reset"):
        use_vectorised_road(env)
    with pytest.raises(ValueError, match="reset"):
        use_vectorised_road(env.unwrapped)
    with pytest.raises(ValueError, match="reset"):
        use_vectorised_road(object())
    env.reset(seed=0)
    stock = env.unwrapped.road
    use_vectorised_road(env)
    road = env.unwrapped.road
    assert type(road) is VectorisedRoad
    assert road.vehicles is stock.vehicles and road.objects is stock.objects
    assert road.network is stock.network and road.np_random is stock.np_random
    assert all(v.road is road for v in road.vehicles)
    use_vectorised_road(env)   # a second call: no-op
    assert env.unwrapped.road is road
    env.close()


@pytest.mark.parametrize("with_obstacle", [False, True])
def test_pileup_collision_order(with_obstacle):
    """Overlapping vehicles: one vehicle's impact is written by several pairs (the last one
    wins), so the order of the handle_collisions calls shows in the positions."""
    def scene(cls):
        network = RoadNetwork.straight_road_network(2, speed_limit=30)
        road = cls(network=network, np_random=np.random.RandomState(0))
        for x, y, heading, speed in [(0.0, 0.0, 0.0, 20.0), (3.0, 0.5, 0.2, 10.0), (6.0, -0.3, -0.1, 15.0),
                                     (4.0, 3.0, 0.4, 12.0), (80.0, 0.0, 0.0, 20.0), (8.5, 1.0, 0.0, 0.0)]:
            road.vehicles.append(Vehicle(road, [x, y], heading, speed))
        if with_obstacle:
            road.objects.append(Obstacle(road, [5.0, 1.0]))
        return road

    stock, fast = scene(Road), scene(VectorisedRoad)
    for _ in range(3):
        stock.step(0.1)
        fast.step(0.1)
        for a, b in zip(stock.vehicles + stock.objects, fast.vehicles + fast.objects):
            assert np.asarray(a.position).tobytes() == np.asarray(b.position).tobytes()
            assert a.heading == b.heading and a.speed == b.speed and a.crashed == b.crashed
            assert np.asarray(a.impact).tobytes() == np.asarray(b.impact).tobytes()
    assert sum(v.crashed for v in stock.vehicles) >= 4
