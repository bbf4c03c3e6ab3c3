"""A traffic scenario: the EV's initial state, the SVs, their desired speeds and behaviour
modes (SPEC §7; the modes of `behaviour.py` go beyond the paper, which has none).

`Scenario` is a frozen dataclass registered as a JAX pytree: its arrays are the leaves
(so `jit`, `vmap` and `jax.tree.map` see through it) and `duration`, `dt` are static.
The constructor validates concrete inputs (shapes, finite values, desired speeds, no
overlapping vehicles at t = 0), raises `ValueError` naming the field, and stores them as
read-only float64 numpy arrays (whatever JAX's 64-bit mode); when any array is a tracer (a
scenario built inside `jit` / `vmap`) it only stores them. Rebuilding a
scenario from its leaves (`tree_unflatten`) never validates, so a stacked or transformed
scenario (`stack_scenarios`, `tree.map`) may hold any shapes.

JSON layout (`to_json` / `from_json` / `from_dict`); `dt` may be left out (0.1):

    {"ego": [px, py, theta, v, omega],
     "svs": [[ox, oy, vx, vy], ...],
     "sv_v_des": [v_des, ...],
     "duration": 20.0,
     "dt": 0.1,
     "behaviour": {"brake_time": [t or null, ...], ...}}

`behaviour` may be left out (IDM-only traffic, as in the paper); when given it holds every
field of `sim.behaviour.Behaviour`, one entry per SV, with null for "never" times.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxpto.geometry import footprints_overlap, sv_overlap_matrix
from jaxpto.precision import float64

from .behaviour import Behaviour

DT = 0.1                                         # s, the simulator's step (SPEC §7)
_ARRAY_FIELDS = ("ego", "svs", "sv_v_des")
_STATIC_FIELDS = ("duration", "dt")
_CHILDREN = _ARRAY_FIELDS + ("behaviour",)
_JSON_FIELDS = _ARRAY_FIELDS + _STATIC_FIELDS + ("behaviour",)
_TIME_FIELDS = ("brake_time", "speed_change_time")   # inf (JSON null): never
_FLAG_FIELDS = ("lane_changes", "cut_in")
_REQUIRED_JSON_FIELDS = _ARRAY_FIELDS + ("duration",)


def _is_tracer(value) -> bool:
    return isinstance(value, jax.core.Tracer)


def _float_array(name: str, value) -> np.ndarray:
    """`value` as a float64 numpy array, or a ValueError naming the field."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected an array of numbers, got {value!r} ({err})") from None
    return array


def _static_float(name: str, value) -> float:
    if isinstance(value, bool) or _is_tracer(value):
        raise ValueError(f"{name} must be a Python number (static), got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {number!r}")
    return number


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """Initial conditions of one episode.

    ego       (5,)   EV state [px, py, theta, v, omega] at t = 0 (m, m, rad, m/s, rad/s).
    svs       (n, 4) SV states [ox, oy, vx, vy] at t = 0 (m, m, m/s, m/s), n >= 0.
    sv_v_des  (n,)   IDM desired speed of each SV (m/s), >= 0.
    duration  float  episode length (s), a positive multiple of dt (static).
    dt        float  simulator step (s), 0.1 by default (static).
    behaviour Behaviour  per-SV modes (`sim.behaviour`); default: IDM only, as in the paper.

    A batch of scenarios (`stack_scenarios`) has a leading axis on every array.
    """

    ego: Any
    svs: Any
    sv_v_des: Any
    duration: float = 20.0
    dt: float = DT
    behaviour: Any = None

    def __post_init__(self) -> None:
        dt = _static_float("dt", self.dt)
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        duration = _static_float("duration", self.duration)
        if duration <= 0:
            raise ValueError(f"duration must be > 0 s, got {duration}")
        steps = duration / dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ValueError(f"duration must be a whole number of steps of dt = {dt} s, "
                             f"got {duration} s ({steps:.6g} steps)")
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "duration", duration)
        arrays = [getattr(self, name) for name in _ARRAY_FIELDS]
        if any(_is_tracer(a) for a in arrays + list(self.behaviour or ())):   # inside jit/vmap
            for name, array in zip(_ARRAY_FIELDS, arrays):
                object.__setattr__(self, name, jnp.asarray(array))
            if self.behaviour is None:
                object.__setattr__(self, "behaviour", Behaviour.idm_only(self.svs.shape[0], self.sv_v_des))
            return
        ego, svs, v_des = (_float_array(name, a) for name, a in zip(_ARRAY_FIELDS, arrays))
        if svs.size == 0:
            svs = svs.reshape(0, 4)              # [] or np.zeros((0, 4)): no SVs
        if v_des.size == 0:
            v_des = v_des.reshape(0)
        _validate(ego, svs, v_des)
        for name, array in zip(_ARRAY_FIELDS, (ego, svs, v_des)):
            object.__setattr__(self, name, _read_only(array))
        behaviour = Behaviour.idm_only(svs.shape[0], v_des) if self.behaviour is None else self.behaviour
        object.__setattr__(self, "behaviour", _validated_behaviour(behaviour, svs.shape[0]))

    # ------------------------------------------------------------------ properties
    @property
    def n_steps(self) -> int:
        """Number of simulator steps K = duration / dt."""
        return int(round(self.duration / self.dt))

    @property
    def n_svs(self) -> int:
        """Number of SVs n."""
        return int(np.shape(self.svs)[-2])

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        """The scenario as plain Python lists and floats (one scenario, not a batch)."""
        if np.ndim(self.ego) != 1:
            raise ValueError("to_dict / to_json write one scenario; this one is a batch "
                             f"(ego has shape {np.shape(self.ego)})")
        behaviour = {name: [None if np.isinf(v) else float(v) for v in np.asarray(value)]
                     if name in _TIME_FIELDS else np.asarray(value).tolist()
                     for name, value in self.behaviour._asdict().items()}
        return {"ego": np.asarray(self.ego).tolist(), "svs": np.asarray(self.svs).tolist(),
                "sv_v_des": np.asarray(self.sv_v_des).tolist(),
                "duration": self.duration, "dt": self.dt, "behaviour": behaviour}

    def to_json(self, path) -> None:
        """Write the scenario to a JSON file (layout in the module docstring)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_dict(cls, data) -> "Scenario":
        """A validated scenario from a dict with the JSON layout's fields."""
        if not isinstance(data, dict):
            raise ValueError(f"a scenario must be a JSON object (dict), got {type(data).__name__}")
        missing = [name for name in _REQUIRED_JSON_FIELDS if name not in data]
        if missing:
            raise ValueError(f"scenario: missing field(s) {', '.join(map(repr, missing))}")
        unknown = sorted(set(data) - set(_JSON_FIELDS))
        if unknown:
            raise ValueError(f"scenario: unknown field(s) {', '.join(map(repr, unknown))}; "
                             f"expected {', '.join(_JSON_FIELDS)}")
        for name in _ARRAY_FIELDS:               # no strings or nested dicts posing as numbers
            _check_numbers(name, data[name])
        return cls(ego=data["ego"], svs=data["svs"], sv_v_des=data["sv_v_des"],
                   duration=data["duration"], dt=data.get("dt", DT),
                   behaviour=_behaviour_from_dict(data["behaviour"]) if "behaviour" in data else None)

    @classmethod
    def from_json(cls, path) -> "Scenario":
        """A validated scenario from a JSON file; ValueError if the text is not valid JSON
        or a field is missing or malformed."""
        text = Path(path).read_text()
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: malformed JSON ({err})") from None
        return cls.from_dict(data)


def _check_numbers(name: str, value) -> None:
    """Nested lists of numbers (ints or floats, not bools or strings), else ValueError."""
    if isinstance(value, (list, tuple)):
        for item in value:
            _check_numbers(name, item)
    elif isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name}: expected numbers, found {value!r}")


def _behaviour_from_dict(data) -> Behaviour:
    """A Behaviour from its JSON object (null times: never); ValueError naming the field."""
    if not isinstance(data, dict):
        raise ValueError(f"behaviour must be a JSON object, got {type(data).__name__}")
    missing = [name for name in Behaviour._fields if name not in data]
    unknown = sorted(set(data) - set(Behaviour._fields))
    if missing or unknown:
        raise ValueError(f"behaviour: missing field(s) {missing}, unknown field(s) {unknown}; "
                         f"expected {', '.join(Behaviour._fields)}")
    fields = {}
    for name in Behaviour._fields:
        values = data[name]
        if not isinstance(values, list):
            raise ValueError(f"behaviour.{name}: expected a list (one entry per SV), got {values!r}")
        if name in _TIME_FIELDS:
            values = [math.inf if v is None else v for v in values]
        if name in _FLAG_FIELDS:
            if not all(isinstance(v, bool) for v in values):
                raise ValueError(f"behaviour.{name}: expected true/false per SV, got {values!r}")
        else:
            _check_numbers(f"behaviour.{name}", values)
        fields[name] = values
    return Behaviour(**fields)


def _validated_behaviour(behaviour, n: int) -> Behaviour:
    """behaviour as a Behaviour of jnp arrays, each (n,); ValueError naming a bad field."""
    if not isinstance(behaviour, Behaviour):
        raise ValueError(f"behaviour must be a sim.Behaviour, got {type(behaviour).__name__}")
    fields = {}
    for name, value in behaviour._asdict().items():
        array = np.asarray(value, bool if name in _FLAG_FIELDS else np.float64)
        if array.shape != (n,):
            raise ValueError(f"behaviour.{name} must have shape ({n},), one entry per SV, got {array.shape}")
        if name not in _FLAG_FIELDS:
            bad = np.isnan(array) if name in _TIME_FIELDS else ~np.isfinite(array)
            if np.any(bad) or np.any(array < 0):
                raise ValueError(f"behaviour.{name} must be {'>= 0 or inf' if name in _TIME_FIELDS else 'finite and >= 0'}, "
                                 f"got {array.tolist()}")
        fields[name] = _read_only(array)
    return Behaviour(**fields)


def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.array(array)
    array.setflags(write=False)
    return array


def _validate(ego: np.ndarray, svs: np.ndarray, v_des: np.ndarray) -> None:
    """Shapes, finite values, desired speeds and no overlap at t = 0; ValueError naming the
    field."""
    if ego.shape != (5,):
        raise ValueError(f"ego must have shape (5,) [px, py, theta, v, omega], got {ego.shape}")
    if svs.ndim != 2 or svs.shape[1] != 4:
        raise ValueError(f"svs must have shape (n, 4) [ox, oy, vx, vy], got {svs.shape}")
    if v_des.ndim != 1:
        raise ValueError(f"sv_v_des must have shape (n,), got {v_des.shape}")
    if v_des.shape[0] != svs.shape[0]:
        raise ValueError(f"sv_v_des has {v_des.shape[0]} entries but svs has {svs.shape[0]} "
                         "vehicles: need one desired speed per SV")
    for name, array in (("ego", ego), ("svs", svs), ("sv_v_des", v_des)):
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{name} contains NaN or inf: {array.tolist()}")
    if np.any(v_des < 0):
        raise ValueError(f"sv_v_des must be >= 0 m/s, got {v_des.tolist()}")
    if np.any(svs[:, 2] < 0):
        raise ValueError(f"svs: vx must be >= 0 m/s (traffic drives in +x), got {svs[:, 2].tolist()}")
    with float64():
        ev_hits = np.flatnonzero(np.asarray(footprints_overlap(ego, svs)))
        sv_pairs = np.asarray(sv_overlap_matrix(svs))
    if ev_hits.size:
        raise ValueError(f"svs: SV(s) {ev_hits.tolist()} overlap the ego vehicle (ego) at t = 0")
    pairs = np.argwhere(np.triu(sv_pairs))
    if pairs.size:
        raise ValueError(f"svs: SVs {[tuple(p) for p in pairs.tolist()]} overlap each other at t = 0")


# ---------------------------------------------------------------------- pytree
def _flatten_with_keys(scn: Scenario):
    children = tuple((jax.tree_util.GetAttrKey(name), getattr(scn, name)) for name in _CHILDREN)
    return children, (scn.duration, scn.dt)


def _unflatten(aux, children) -> Scenario:
    scn = object.__new__(Scenario)               # no validation: leaves may be anything
    for name, value in zip(_CHILDREN, children):
        object.__setattr__(scn, name, value)
    for name, value in zip(_STATIC_FIELDS, aux):
        object.__setattr__(scn, name, value)
    return scn


jax.tree_util.register_pytree_with_keys(
    Scenario, _flatten_with_keys, _unflatten,
    flatten_func=lambda scn: (tuple(getattr(scn, n) for n in _CHILDREN), (scn.duration, scn.dt)))


# ---------------------------------------------------------------------- helpers
def paper_scenario() -> Scenario:
    """The paper's scenario (SPEC §7): EV [0, -6, 0, 15, 0], nine SVs, 20 s at 10 Hz."""
    svs_and_v_des = [
        ([-10.0, -10.0, 9.5, 0.0], 10.0), ([25.0, -10.0, 8.5, 0.0], 8.0),
        ([60.0, -10.0, 9.0, 0.0], 12.0), ([70.0, -6.0, 8.0, 0.0], 9.5),
        ([85.0, -6.0, 8.5, 0.0], 8.5), ([100.0, -6.0, 9.2, 0.0], 9.0),
        ([130.0, -2.0, 10.0, 0.0], 8.0), ([110.0, -2.0, 8.0, 0.0], 8.5),
        ([160.0, -2.0, 12.0, 0.0], 9.2),
    ]
    return Scenario(ego=[0.0, -6.0, 0.0, 15.0, 0.0],
                    svs=[s for s, _ in svs_and_v_des], sv_v_des=[v for _, v in svs_and_v_des],
                    duration=20.0, dt=DT)


def stack_scenarios(scenarios: Sequence[Scenario]) -> Scenario:
    """Scenarios with the same number of SVs, duration and dt stacked along a new leading
    axis (ego (B, 5), svs (B, n, 4), sv_v_des (B, n), behaviour fields (B, n)), for `jax.vmap`."""
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("stack_scenarios needs at least one scenario")
    first = scenarios[0]
    for i, scn in enumerate(scenarios[1:], start=1):
        if scn.n_svs != first.n_svs:
            raise ValueError(f"scenario {i} has {scn.n_svs} SVs, scenario 0 has {first.n_svs}: "
                             "only scenarios of equal size can be stacked")
        if (scn.duration, scn.dt) != (first.duration, first.dt):
            raise ValueError(f"scenario {i} has duration/dt {(scn.duration, scn.dt)}, scenario 0 "
                             f"has {(first.duration, first.dt)}: they must agree to be stacked")
    return jax.tree.map(lambda *leaves: np.stack([np.asarray(leaf) for leaf in leaves]), *scenarios)
