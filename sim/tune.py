"""Tuning the planner's parameters by gradient descent on the closed-loop surrogate.

`tune(policy, scenarios, names)` runs optax's Adam on the logarithms of the named
`PlannerConfig.tunable` fields (positive parameters whose scales span decades: lambda from 5
to 5e5), minimising the mean of `sim.surrogate.episode_terms`' loss on a training batch of scenarios;
each iteration is one compiled value-and-gradient of the whole batch's episodes, the
scenarios sharded over the devices (one after another on each, as `sim.run_batch` runs them). It returns the
history and the config of the iterate with the lowest training loss, which
`python -m sim tune` then judges on held-out scenarios with the true (hard-decision) closed
loop and the true metrics (`sim.run_batch`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, PartitionSpec

from jaxpto.compile import jit
from jaxpto.config import TUNABLE, PlannerConfig
from jaxpto.geometry import LENGTH, WIDTH
from jaxpto.planner import PlannerPolicy
from jaxpto.precision import in_float64

from .batch import AXIS
from .behaviour import BehaviourParams
from .scenario import Scenario
from .surrogate import SOFTNESS, TEMPERATURE, LossWeights, episode_terms, mean_loss

# what `python -m sim tune` tunes by default: the safety term's weight and its ellipse. (Not
# q_v as well: the costs are invariant to scaling every weight together, and with the speed
# weight free Adam drifts along that direction instead of raising lambda; README, Tuning.)
DEFAULT_NAMES = ("safety_lambda", "ell_a", "ell_b")
# the box each tuned parameter stays in (Adam's step is projected onto it). The ellipse at
# most the smallest one that encloses the contact zone (the Minkowski sum of two footprints,
# half extents LENGTH x WIDTH: semi-axes sqrt(2) times those): a larger one is more
# conservative than contact requires and blocks the neighbouring lanes. Any other field
# within a factor SPAN of its starting value.
BOUNDS = {"safety_lambda": (1e-2, 1e8), "ell_a": (1.0, math.sqrt(2) * LENGTH),
          "ell_b": (0.5, math.sqrt(2) * WIDTH), "q_v": (1e2, 1e8)}
SPAN = 1e3


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """The history of a tuning run of I iterations over P parameters.

    names (P,); values {name: (I+1,)} the parameters before each iteration and after the last;
    loss (I,) the training loss at each iteration's parameters, terms {name: (I,)} its terms
    (batch means); gradient {name: (I,)} d loss / d log(value); best: the iteration with the
    lowest loss; cfg: the policy's config with the best iteration's values;
    compile_s, wall_s: compiling the value-and-gradient program, running the iterations.
    """

    names: tuple
    values: dict
    loss: np.ndarray
    terms: dict
    gradient: dict
    best: int
    cfg: PlannerConfig
    compile_s: float
    wall_s: float

    @property
    def best_values(self) -> dict:
        return {name: float(self.values[name][self.best]) for name in self.names}


def bounds(names: Sequence[str], cfg: PlannerConfig) -> dict:
    """{name: (low, high)} for each tuned field: `BOUNDS`, else cfg's value / SPAN to x SPAN."""
    return {n: BOUNDS.get(n, (getattr(cfg, n) / SPAN, getattr(cfg, n) * SPAN)) for n in names}


def check_names(names: Sequence[str], cfg: PlannerConfig) -> tuple:
    """The names as a tuple; ValueError for a name that is not tunable or a field that is not
    positive (its logarithm is what Adam moves)."""
    names = tuple(names)
    unknown = [n for n in names if n not in TUNABLE]
    if unknown or not names:
        raise ValueError(f"cannot tune {unknown or 'nothing'}; tunable PlannerConfig fields: {list(TUNABLE)}")
    bad = [n for n in names if not getattr(cfg, n) > 0]
    if bad:
        raise ValueError(f"tuning works on log-parameters: {bad} must be positive in the starting config")
    return names


@in_float64
def tune(policy: PlannerPolicy, scenarios: Scenario, names: Sequence[str] = DEFAULT_NAMES, *,
         iterations: int = 70, learning_rate: float = 0.5, temperature: float = TEMPERATURE,
         weights: LossWeights = LossWeights(), softness: float = SOFTNESS,
         traffic_params: BehaviourParams = BehaviourParams(), devices=None,
         callback: Callable[[int, float, dict], None] | None = None) -> TuneResult:
    """Adam on the log-parameters `names` of policy.cfg, from their values in it (each kept
    in its box of `bounds`), over
    `iterations` steps of the surrogate loss on the batched `scenarios` (all of them at
    every step). devices: to shard the scenarios over (default: the local devices; as many
    as divide the batch). callback(i, loss, values) after each iteration (progress printing)."""
    if not isinstance(policy, PlannerPolicy):
        raise ValueError(f"policy must be a jaxpto.PlannerPolicy (Planner.policy()), got {type(policy).__name__}")
    if not isinstance(scenarios, Scenario) or np.ndim(scenarios.ego) != 2:
        raise ValueError("scenarios must be a batched sim.Scenario (ego of shape (n, 5))")
    if int(iterations) < 1 or not learning_rate > 0 or not temperature >= 0:
        raise ValueError("need iterations >= 1, learning_rate > 0 and temperature >= 0")
    names = check_names(names, policy.cfg)
    box = bounds(names, policy.cfg)
    log_box = {n: (math.log(lo), math.log(hi)) for n, (lo, hi) in box.items()}
    # the parameters as numbers (exactly the config's where it lies in the box: a config that
    # tuning leaves unchanged is the same config, not one rounded through exp(log(.)))
    current = {n: float(np.clip(getattr(policy.cfg, n), *box[n])) for n in names}
    log_values = {n: jnp.log(jnp.asarray(v, jnp.float64)) for n, v in current.items()}

    def terms(log_values, scenarios):
        return episode_terms(log_values, scenarios, policy, temperature=temperature, weights=weights,
                             softness=softness, traffic_params=traffic_params)

    devices = list(jax.local_devices() if devices is None else devices)
    n_dev = math.gcd(len(devices), int(np.shape(scenarios.ego)[0]))
    if n_dev > 1:
        mesh = Mesh(np.array(devices[:n_dev]), (AXIS,))     # as `sim.run_batch` shards its chunks
        terms = jax.shard_map(terms, mesh=mesh, in_specs=(PartitionSpec(), PartitionSpec(AXIS)),
                              out_specs=PartitionSpec(AXIS), check_vma=False)

    loss = lambda log_values, scenarios: mean_loss(terms(log_values, scenarios))
    start = time.perf_counter()
    value_and_grad = jit(jax.value_and_grad(loss, has_aux=True)).lower(log_values, scenarios).compile()
    compile_s = time.perf_counter() - start
    optimiser = optax.adam(learning_rate)
    state = optimiser.init(log_values)
    history = dict(values={n: [] for n in names}, loss=[], terms={}, gradient={n: [] for n in names})
    start = time.perf_counter()
    for i in range(int(iterations)):
        (value, terms), grad = value_and_grad(log_values, scenarios)
        value = float(value)
        if not math.isfinite(value) or not all(np.isfinite(float(g)) for g in grad.values()):
            raise FloatingPointError(f"tuning iteration {i}: the loss or its gradient is not finite ({value})")
        for n in names:
            history["values"][n].append(current[n])
            history["gradient"][n].append(float(grad[n]))
        history["loss"].append(value)
        for k, v in terms.items():
            history["terms"].setdefault(k, []).append(float(np.mean(v)))
        updates, state = optimiser.update(grad, state)
        log_values = {n: jnp.clip(v, *log_box[n]) for n, v in optax.apply_updates(log_values, updates).items()}
        current = {n: float(jnp.exp(v)) for n, v in log_values.items()}
        if callback is not None:
            callback(i, value, {n: history["values"][n][-1] for n in names})   # the point evaluated
    wall_s = time.perf_counter() - start
    for n in names:
        history["values"][n].append(current[n])
    loss_history = np.asarray(history["loss"])
    best = int(np.argmin(loss_history))
    best_values = {n: history["values"][n][best] for n in names}
    return TuneResult(names, {n: np.asarray(v) for n, v in history["values"].items()}, loss_history,
                      {k: np.asarray(v) for k, v in history["terms"].items()},
                      {n: np.asarray(v) for n, v in history["gradient"].items()}, best,
                      policy.cfg.replace(**best_values), compile_s, wall_s)
