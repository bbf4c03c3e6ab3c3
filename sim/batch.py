"""Many closed-loop episodes as one program: vmap over scenarios, in chunks, over every device.

`run_batch(scenarios, driver)` runs each scenario of a batched `Scenario` (e.g. from
`sim.random_scenarios`) as one episode with the driver (a `jaxpto.Planner` or any policy),
exactly as `run_episode` would, and returns its metrics. Inside the compiled program each episode is reduced to its metrics
(`sim.metrics.trajectory_metrics`), so memory is bounded by the chunk, not by the batch.

Devices and hosts: the chunk's scenarios are sharded over a one-axis mesh of `devices`
(default: `jax.devices()`, every device of every process) with `jax.shard_map`, so each
device runs its own scenarios with no communication inside the episode. In a multi-process
run (`jax.distributed.initialize` first, in every process, each generating the same
scenarios), every process feeds its devices' share and receives every result.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxpto.compile import compile_once, jit
from jaxpto.planner import Plan, PlannerPolicy
from jaxpto.policy import Policy
from jaxpto.precision import in_float64
from jaxpto.sqp import FAILED

from .behaviour import BehaviourParams
from .closed_loop import as_policy, check_dt, check_traffic_params, simulate
from .metrics import decision_arrays, trajectory_metrics
from .scenario import Scenario

AXIS = "scenarios"


def episode_summary(scenario: Scenario, policy: Policy,
                    traffic_params: BehaviourParams = BehaviourParams()) -> dict:
    """One episode from the policy's initial state, reduced to its metrics (0-d arrays): those
    of `trajectory_metrics` and `failed`, the % of candidate solves with status failed (NaN
    for a policy without candidates). Pure: vmap it over scenarios."""
    rollout = simulate(scenario, policy, traffic_params)
    metrics = trajectory_metrics(rollout.ego, rollout.inputs, rollout.svs, policy.cfg,
                                 **decision_arrays(rollout.info))
    metrics["failed"] = (100.0 * jnp.mean((rollout.info.status == FAILED).astype(float))
                         if isinstance(rollout.info, Plan) else jnp.full((), jnp.nan))
    return metrics


@dataclasses.dataclass(frozen=True)
class BatchResult:
    """Per-scenario metrics of a batch and how the run went.

    metrics: name -> (n,) numpy array (the names of `episode_summary`); name: the
    policy's name; chunk_size: scenarios per compiled call; n_devices, n_processes: where
    it ran; compile_s: compiling the chunk program; wall_s: running every chunk (compile
    excluded), episodes_per_s = n / wall_s.
    """

    metrics: dict
    name: str
    chunk_size: int
    n_devices: int
    n_processes: int
    compile_s: float
    wall_s: float

    @property
    def n(self) -> int:
        return int(next(iter(self.metrics.values())).shape[0])

    @property
    def episodes_per_s(self) -> float:
        return self.n / self.wall_s if self.wall_s > 0 else math.inf


def _chunk(scenarios: Scenario, start: int, size: int, n: int) -> Scenario:
    """Scenarios start..start+size-1 of a batch with numpy leaves, past the end padded with
    the last one."""
    index = np.minimum(np.arange(start, start + size), n - 1)
    return jax.tree.map(lambda a: a[index], scenarios)


@in_float64
def run_batch(scenarios: Scenario, driver, *, chunk_size: int | None = None,
              devices=None, progress: bool = True,
              traffic_params: BehaviourParams = BehaviourParams(), values=None) -> BatchResult:
    """Run every scenario of the batch (leading axis n on every leaf) in closed loop with
    `driver` (a `jaxpto.Planner` or any policy).

    chunk_size: scenarios per compiled call, rounded up to a multiple of the number of
    devices; the last chunk is padded and the padding dropped. Default: 1 per CPU device
    (on a CPU a batch of episodes costs more per episode than one, README "Evaluation at
    scale"), 64 per device otherwise.
    devices: the devices to shard over (default: all, of every process). progress: a tqdm
    bar on process 0.
    values: optional {name: number} of `PlannerConfig.tunable` fields that replace the
    planner's (a planner only), as inputs of the compiled program: the results are those of
    the planner with cfg.replace(**values) up to round-off, and a sweep over them compiles
    once, where each changed config compiles its own program. A call with the policy, traffic
    parameters, devices and shapes of an earlier one reuses its program (compile_s 0).
    """
    from tqdm.auto import tqdm

    if not isinstance(scenarios, Scenario) or np.ndim(scenarios.ego) != 2:
        raise ValueError("scenarios must be a batched sim.Scenario (ego of shape (n, 5)); "
                         "use sim.random_scenarios or sim.stack_scenarios")
    policy = as_policy(driver)
    check_traffic_params(traffic_params)
    check_dt(scenarios.dt, policy.cfg)
    values = policy.cfg.checked_values(values)
    if values and not isinstance(policy, PlannerPolicy):
        raise ValueError(f"values replace a planner's parameters; {policy.name} is not a planner")
    scenarios = jax.tree.map(np.asarray, scenarios)     # one copy to the host, chunks index it
    for name, leaf in (("ego", scenarios.ego), ("svs", scenarios.svs)):
        if not np.all(np.isfinite(leaf)):
            raise ValueError(f"scenarios.{name} contains NaN or inf")
    devices = list(jax.devices() if devices is None else devices)
    n, n_dev = int(np.shape(scenarios.ego)[0]), len(devices)
    per_device = 1 if devices[0].platform == "cpu" else 64
    size = per_device * n_dev if chunk_size is None else int(chunk_size)
    if size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    size = -(-min(size, n) // n_dev) * n_dev
    mesh = Mesh(np.array(devices), (AXIS,))

    def device_share(scenarios, values):
        """The device's share of the chunk. One scenario is run unbatched: under a vmap, even
        of size 1, the planner's batch-level conds (`jaxpto.batching`) become selects."""
        driving = policy.with_values(values) if values else policy
        one = lambda scenario: episode_summary(scenario, driving, traffic_params)
        if size // n_dev > 1:
            return jax.vmap(one)(scenarios)
        return jax.tree.map(lambda a: a[None], one(jax.tree.map(lambda a: a[0], scenarios)))

    program = jit(jax.shard_map(device_share, mesh=mesh, in_specs=(PartitionSpec(AXIS), PartitionSpec()),
                                out_specs=PartitionSpec(AXIS), check_vma=False))

    def to_devices(host_tree, spec):
        sharding = NamedSharding(mesh, spec)
        return jax.tree.map(lambda a: jax.make_array_from_callback(np.shape(a), sharding, lambda i: a[i]),
                            host_tree)

    values = to_devices({name: np.asarray(v, np.float64) for name, v in values.items()}, PartitionSpec())
    compiled, compile_s = compile_once(("run_batch", policy, traffic_params, tuple(devices)), program.lower,
                                       to_devices(_chunk(scenarios, 0, size, n), PartitionSpec(AXIS)), values)
    results = []
    wall = 0.0
    with tqdm(total=n, unit="episode", disable=not progress or jax.process_index() != 0,
              desc=f"{policy.name} x{n}") as bar:
        for first in range(0, n, size):
            chunk = to_devices(_chunk(scenarios, first, size, n), PartitionSpec(AXIS))
            start = time.perf_counter()
            out = jax.block_until_ready(compiled(chunk, values))
            out = multihost_utils.process_allgather(out, tiled=True)
            wall += time.perf_counter() - start
            results.append({k: np.asarray(v)[:n - first] for k, v in out.items()})
            bar.update(min(size, n - first))
    metrics = {k: np.concatenate([r[k] for r in results]) for k in results[0]}
    return BatchResult(metrics, policy.name, size, n_dev, jax.process_count(), compile_s, wall)
