"""A drop-in, vectorised replacement of highway-env's `Road`: same results, bit for bit, faster.

highway-env's `Road` spends most of an environment step in two pure-Python loops:

* `Road.neighbour_vehicles` (called by every `IDMVehicle` one to four times per `act`, for
  its own lane and, in MOBIL, its side lanes) projects *every* vehicle and object onto the
  searched lane with `lane.local_coordinates` and keeps the nearest one ahead and behind;
* `Road.step`'s collision loop calls `handle_collisions` on all n (n - 1) / 2 vehicle pairs,
  each starting with a spherical pre-check that rejects almost all of them.

`VectorisedRoad` does both with numpy over all vehicles at once and calls the original Python
code only where it can make a difference:

* `neighbour_vehicles`, on a `StraightLane` (exact type) without
  `neighbour_vehicles_connected_lanes`: the lane coordinates of all vehicles and objects
  (Landmarks and the vehicle itself skipped, as the original does) in one go, then the few
  *candidates* that could be the front or the rear vehicle (those within a tolerance `eps`,
  a few micrometres, of being the nearest, of being on the lane, or of being ahead/behind)
  are re-evaluated with the original loop body (`lane.local_coordinates`, `lane.on_lane(...,
  margin=1)`, the same comparisons), in list order. Every vehicle that could be the
  original's answer is a candidate, and the loop over the candidates returns the same vehicle
  as the loop over all (same minimum, same tie rule: front, the last in list order among
  equal s; rear, the first), so the answer is the original's whatever the rounding of the
  vectorised coordinates. (They are a matrix product `delta @ [direction, direction_lateral].T`,
  BLAS gemv, which differs from the original's per-vehicle `np.dot` (BLAS ddot) in the last
  bit for ~40 % of random inputs on this machine's OpenBLAS; the elementwise form `dx * ux +
  dy * uy` happened to equal ddot there, but neither is guaranteed across BLAS builds, so the
  exact answer does not rely on it.) Other lane types and the connected-lanes mode use
  `Road.neighbour_vehicles`.
* `step`: every vehicle steps as in the original; then the spherical pre-check of
  `RoadObject._is_colliding` is evaluated for all pairs i < j at once, and
  `vehicles[i].handle_collisions(vehicles[j], dt)` is called, in the original order
  (i ascending, then j ascending, then vehicle i against the objects), only for the pairs
  the pre-check might not reject (see `VectorisedRoad.step` for why that is exactly
  equivalent). The objects loop is the original's.

No vehicle state is cached across calls (only which classes are Landmarks, see
`_landmark_types`): positions are read at each call (the environment, or an
adapter, may move vehicles between steps, and vehicles may be added to `road.vehicles`).

Use `use_vectorised_road(env)` after each `env.reset()` (reset builds a new `Road`).

Measured (benchmarks/highway_road.py, this repository's 2-core CPU machine, shared; highway-v0
with lanes_count=3, vehicles_count=50, policy/simulation frequency 10, median of
`env.unwrapped.step(None)` over the episodes of seeds 0, 1, 2):

    density 1, Kinematics observation (default):       36.6 -> 21.7 ms per step (1.69x)
    density 1, AttributesObservation(["time"]):         29.6 -> 14.3 ms per step (2.06x)
    density 2, Kinematics / AttributesObservation:      37.8 -> 22.3 (1.69x) / 28.9 -> 14.0 (2.07x)

one `neighbour_vehicles` call with 50 vehicles: ~260 -> ~85 us; `Road.step` ~7.2 -> ~2.0 ms.
What is left of the step is the vehicles' own `act` / `step` (IDM, MOBIL, steering control,
`get_closest_lane_index`: highway-env's code, unchanged here) and the observation.
"""

from __future__ import annotations

import abc

import numpy as np
from highway_env.road.lane import StraightLane
from highway_env.road.road import Road
from highway_env.vehicle.objects import Landmark, RoadObject

# Relative tolerance (times the magnitude of the coordinates involved) within which a
# vectorised lane coordinate / distance is not trusted to decide a comparison by itself.
# The true rounding difference between two evaluations of a 2-term dot product is below
# ~1e-15 relative; 1e-10 leaves a wide margin and still makes near-ties (a few micrometres
# on a 10 km road) rare, so the exact re-evaluation touches one or two vehicles per call.
_REL_TOL = 1e-10


def _lane_coordinates(positions: list, lane: StraightLane):
    """Approximate `lane.local_coordinates` of all `positions` (a list of 2-vectors) on a
    StraightLane: (longitudinal (n,), lateral (n,), scale), scale >= the magnitude of the
    numbers involved (the rounding of the result differs from the original's np.dot in the
    last bits); None if the positions are not n 2-vectors."""
    try:
        flat = np.concatenate(positions).astype(np.float64, copy=False)
    except (ValueError, TypeError):
        return None
    if flat.shape != (2 * len(positions),):
        return None
    delta = flat.reshape(-1, 2) - lane.start
    rot = np.array([lane.direction, lane.direction_lateral], dtype=np.float64).T
    local = delta @ rot
    scale = 2.0 * float(np.abs(delta).max())
    return local[:, 0], local[:, 1], scale


_IS_LANDMARK: dict[type, bool] = {}
_IS_LANDMARK_TOKEN = [None]


def _landmark_types(objects: list) -> set:
    """The types of `objects` that are Landmarks: `isinstance(v, Landmark)` (an ABC check,
    ~1 us a call) once per type. The per-type answers are kept while `abc.get_cache_token()`
    is unchanged, i.e. while no ABC registers a virtual subclass (the only way the answer of
    `issubclass(t, Landmark)` for an existing class t could change); objects whose
    `__class__` is not their type are not supported."""
    token = abc.get_cache_token()
    if token != _IS_LANDMARK_TOKEN[0]:
        _IS_LANDMARK.clear()
        _IS_LANDMARK_TOKEN[0] = token
    found = set()
    for t in set(map(type, objects)):
        flag = _IS_LANDMARK.get(t)
        if flag is None:
            flag = _IS_LANDMARK[t] = issubclass(t, Landmark)
        if flag:
            found.add(t)
    return found


def _default_pre_check(obj) -> bool:
    """Whether obj.handle_collisions is RoadObject's (its spherical pre-check is the one
    vectorised in `VectorisedRoad.step`): not so for, e.g., highway-env's IntervalVehicle."""
    cls = type(obj)
    return (
        cls.handle_collisions is RoadObject.handle_collisions
        and cls._is_colliding is RoadObject._is_colliding
        and "handle_collisions" not in getattr(obj, "__dict__", {})
        and "_is_colliding" not in getattr(obj, "__dict__", {})
    )


class VectorisedRoad(Road):
    """highway-env's `Road` with `neighbour_vehicles` and the collision pre-check of `step`
    vectorised with numpy; the results (returned vehicles, the order of the
    `handle_collisions` calls, every floating point number) are the original's. See the
    module docstring."""

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """`Road.neighbour_vehicles`: the preceding and following vehicles (or objects) of
        `vehicle` on `lane_index` (default: its lane), the same objects as the original."""
        if self.neighbour_vehicles_connected_lanes:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        if type(lane) is not StraightLane:
            return super().neighbour_vehicles(vehicle, lane_index)
        s = lane.local_coordinates(vehicle.position)[0]

        everything = self.vehicles + self.objects
        landmarks = _landmark_types(everything)
        if landmarks:
            others = [v for v in everything if v is not vehicle and type(v) not in landmarks]
        else:
            others = [v for v in everything if v is not vehicle]
        if not others:
            return None, None
        coords = _lane_coordinates([v.position for v in others], lane)
        if coords is None:   # odd positions (not 2-vectors): leave it all to the original
            return super().neighbour_vehicles(vehicle, lane_index)
        s_hat, l_hat, scale = coords
        # eps bounds, by orders of magnitude, the difference between (s_hat, l_hat) and the
        # original's (float(np.dot(position - start, direction)), ...): two roundings of
        # the same few operations on numbers of magnitude <= scale (~1e-15 * scale), and
        # the rounding of the operations below, so that each "maybe" below is implied by
        # the original's exact condition, and each "surely" implies it.
        if not scale < np.inf:   # NaN / inf positions: leave it all to the original
            return super().neighbour_vehicles(vehicle, lane_index)
        # on_lane(position, s_v, lat_v, margin=1) of a StraightLane, the same bounds:
        # |lat| <= width / 2 + 1 and -VEHICLE_LENGTH <= s_v < length + VEHICLE_LENGTH
        w2 = lane.width_at(s) / 2 + 1
        lo = -lane.VEHICLE_LENGTH
        hi = lane.length + lane.VEHICLE_LENGTH
        eps = _REL_TOL * (scale + abs(s) + abs(lo) + abs(hi) + w2 + 1.0)
        # signed distance inside the lane's bounds (>= 0: on the lane)
        inside = np.minimum(np.minimum(w2 - np.abs(l_hat), s_hat - lo), hi - s_hat)
        surely_on = inside >= eps
        ds = s_hat - s
        # front: s <= s_v, the smallest s_v. A true minimiser i has s_i <= s_j for every
        # surely eligible j, so ds_i <= min_j ds_j + 2 eps (4 eps: with the rounding);
        # rear: s_v < s, the largest s_v, symmetrically. Candidates: maybe on the lane,
        # and ds within [largest surely-rear - 4 eps, smallest surely-front + 4 eps] (a
        # superset of the maybe-front and maybe-rear vehicles that could be the nearest).
        upper = np.where(surely_on & (ds >= eps), ds, np.inf).min() + 4 * eps
        lower = np.where(surely_on & (ds <= -eps), ds, -np.inf).max() - 4 * eps
        cand = (inside >= -eps) & (ds >= lower) & (ds <= upper)

        idx = np.flatnonzero(cand).tolist()
        if not idx:
            return None, None
        ds_c = ds[idx].tolist()
        sure_c = surely_on[idx].tolist()
        front = [(k, d, ok) for k, d, ok in zip(idx, ds_c, sure_c) if d >= -eps]
        rear = [(k, d, ok) for k, d, ok in zip(idx, ds_c, sure_c) if d <= eps]

        # Every vehicle that could be the original's front (rear) vehicle is in `front`
        # (`rear`). One candidate, surely on the lane and surely ahead (behind): it is the
        # answer. Otherwise, the original loop body over the candidates, in list order,
        # with the original arithmetic: the same minimum / maximum, attained by the same
        # vehicles, the same tie rules (front: `s_v <= s_front`, the last in list order;
        # rear: `s_v > s_rear`, the first).
        exact = {}

        def exact_s(k):   # the original's s_v, or None when not on_lane(margin=1)
            if k not in exact:
                position = others[k].position
                s_v, lat_v = lane.local_coordinates(position)
                on = lane.on_lane(position, s_v, lat_v, margin=1)
                exact[k] = s_v if on else None
            return exact[k]

        v_front = v_rear = None
        if len(front) == 1 and front[0][2] and front[0][1] >= eps:
            v_front = others[front[0][0]]
        else:
            s_front = None
            for k, _, _ in front:
                s_v = exact_s(k)
                if s_v is not None and s <= s_v and (s_front is None or s_v <= s_front):
                    s_front = s_v
                    v_front = others[k]
        if len(rear) == 1 and rear[0][2] and rear[0][1] <= -eps:
            v_rear = others[rear[0][0]]
        else:
            s_rear = None
            for k, _, _ in rear:
                s_v = exact_s(k)
                if s_v is not None and s_v < s and (s_rear is None or s_v > s_rear):
                    s_rear = s_v
                    v_rear = others[k]
        return v_front, v_rear

    def step(self, dt: float) -> None:
        """`Road.step`: step every vehicle, then handle the collisions, in the original order.

        Why skipping pairs is exact. The original calls `vehicles[i].handle_collisions(
        vehicles[j], dt)` for every i < j. That call changes nothing (it returns, or
        `_is_colliding` returns (False, False, zeros) and neither branch runs) when
        `norm(vj.position - vi.position) > (vi.diagonal + vj.diagonal) / 2 + vi.speed * dt`
        (the pre-check, with vi's speed: asymmetric) or when the early returns on
        `check_collisions` / `collidable` fire. `handle_collisions` writes only `impact`,
        `crashed` and `hit`, never a position, speed or diagonal, so the pre-check can be
        evaluated for all pairs once, after the vehicle steps. A pair is skipped here only
        when the vectorised distance exceeds the threshold by more than a tolerance (far
        above the rounding difference between numpy's `linalg.norm` of a 2-vector and the
        vectorised `sqrt(dx*dx + dy*dy)`), so every skipped call would have been a no-op;
        the calls that are made are the original's, in the original order (i ascending, then
        j ascending, then vehicle i against `self.objects`), so the order of the `impact`
        writes (the last one wins) is kept. Vehicles whose `handle_collisions` or
        `_is_colliding` is not RoadObject's get all their calls."""
        for vehicle in self.vehicles:
            vehicle.step(dt)
        vehicles = list(self.vehicles)
        n = len(vehicles)
        rows = self._collision_candidates(vehicles, dt)
        objects = self.objects
        if rows is None:   # could not vectorise: the original loop
            for i, vehicle in enumerate(vehicles):
                for other in vehicles[i + 1 :]:
                    vehicle.handle_collisions(other, dt)
                for other in objects:
                    vehicle.handle_collisions(other, dt)
            return
        ii, jj = rows
        if not objects:
            for i, j in zip(ii.tolist(), jj.tolist()):
                vehicles[i].handle_collisions(vehicles[j], dt)
            return
        starts = np.searchsorted(ii, np.arange(n + 1))
        jj = jj.tolist()
        for i, vehicle in enumerate(vehicles):
            for j in jj[starts[i] : starts[i + 1]]:
                vehicle.handle_collisions(vehicles[j], dt)
            for other in objects:
                vehicle.handle_collisions(other, dt)

    @staticmethod
    def _collision_candidates(vehicles, dt):
        """Pairs (i, j), i < j, in row-major order (arrays ii, jj) whose spherical pre-check
        might pass, or None where the vehicles' attributes do not allow vectorising it."""
        n = len(vehicles)
        if n < 2:
            return np.zeros(0, int), np.zeros(0, int)
        try:
            pos = np.array([v.position for v in vehicles], dtype=np.float64)
            diag = np.array([v.diagonal for v in vehicles], dtype=np.float64)
            speed_dt = np.array([v.speed for v in vehicles], dtype=np.float64) * dt
        except (AttributeError, TypeError, ValueError):
            return None
        if pos.shape != (n, 2):
            return None
        dx = pos[None, :, 0] - pos[:, None, 0]   # [i, j]: other (j) - self (i)
        dy = pos[None, :, 1] - pos[:, None, 1]
        dist = np.sqrt(dx * dx + dy * dy)
        threshold = (diag[:, None] + diag[None, :]) / 2 + speed_dt[:, None]
        tol = _REL_TOL * (1.0 + np.abs(dist) + np.abs(threshold)) + 1e-12
        # skip only when surely rejected; NaNs compare False, so they are kept (called)
        maybe = ~(dist > threshold + tol)
        special = [i for i, v in enumerate(vehicles) if not _default_pre_check(v)]
        if special:
            maybe[special, :] = True
        ii, jj = np.nonzero(np.triu(maybe, 1))
        return ii, jj


def use_vectorised_road(env) -> None:
    """Replace the road of a highway-env environment `env` (a gymnasium env, wrapped or not,
    or its `.unwrapped`) by a `VectorisedRoad` with the same network, the same vehicles
    list (the same list object), objects, np_random (the same generator), record_history,
    neighbour_vehicles_connected_lanes and any other attribute, and point every vehicle's
    and object's `.road` at it. The simulation is then the same, bit for bit, and faster.

    Call it after every `env.reset()`: reset builds a new `Road` (highway-env's constructor
    resets once too, so use it after the reset that starts the episode). Calling it twice is
    a no-op. Raises ValueError if the environment has no road (`road` missing or None: never
    reset), TypeError if
    its road is not a plain `Road` (e.g. intersection-v0's `RegulatedRoad`, whose `step`
    differs)."""
    base = getattr(env, "unwrapped", env)
    road = getattr(base, "road", None)
    if road is None:
        raise ValueError(
            "use_vectorised_road: the environment has no road yet; call env.reset() first "
            "(and call use_vectorised_road again after every reset)"
        )
    if isinstance(road, VectorisedRoad):
        return
    if type(road) is not Road:
        raise TypeError(
            f"use_vectorised_road: only a plain highway_env Road can be replaced, not "
            f"{type(road).__module__}.{type(road).__qualname__}"
        )
    new = VectorisedRoad(
        network=road.network,
        vehicles=road.vehicles,
        road_objects=road.objects,
        np_random=road.np_random,
        record_history=road.record_history,
        neighbour_vehicles_connected_lanes=road.neighbour_vehicles_connected_lanes,
    )
    for name, value in vars(road).items():   # the same list objects (Road() replaces
        setattr(new, name, value)            # an empty list by a new one), and any extras
    for obj in list(new.vehicles) + list(new.objects):
        obj.road = new
    base.road = new
