"""A differentiable surrogate of the closed loop: an episode's loss as a smooth function of
the planner's parameters.

The planner's candidate solves are differentiable (`jaxpto.implicit`); two steps of the
closed loop are not, and the surrogate smooths them:

- the decision's argmin becomes a softmin: the EV applies the weighted mean of the
  candidates' first inputs, weights softmax(-score / temperature) over the admissible ones
  (`jaxpto.decision.choice_weights`; temperature 0 is the planner's own choice);
- a collision (footprints overlap: true or false) becomes a smooth penalty, the product of
  the two softened penetration depths of the footprints (`soft_overlap`).

`SoftPlannerPolicy(policy, values, temperature)` is the planner as a `jaxpto.policy.Policy`
whose tunable parameters (`PlannerConfig.tunable`) are traced values, so `sim.simulate`
with it is a function of them that `jax.grad` differentiates through the episode's
`lax.scan`. `episode_loss` is the loss of a rollout (speed loss + collisions + comfort);
`episode_terms` gives it for a batch of scenarios as a function of log-parameters, and
`batch_loss` its mean, what `sim.tune` descends.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp

from jaxpto.decision import choice_weights
from jaxpto.geometry import LENGTH, WIDTH, half_extents
from jaxpto.planner import PlannerPolicy, ValuedPlannerPolicy
from jaxpto.model import A, OMEGA_DOT, PX, V

from .behaviour import BehaviourParams
from .closed_loop import Rollout, simulate
from .metrics import _overlaps
from .scenario import Scenario

# the softmin's temperature, in score units (the evaluation ranges over [0, sum of
# eval_weights] = [0, 2850] with the paper's weights): candidates whose scores differ by a
# few hundred are told apart, ones within tens are blended
TEMPERATURE = 50.0
SOFTNESS = 0.25   # m: the overlap penalty's smoothing length
# m^2 s: the overlap integral at which the collision term is log 2 (a graze of 0.5 m^2 for
# one step); beyond it the term grows like its logarithm, so that an episode's first
# contact costs about as much as making a deep one deeper (the rate of collisions is
# what is judged, not their depth)
COLLISION_SCALE = 0.05


class LossWeights(NamedTuple):
    """The episode loss's terms: speed the mean squared relative speed error
    ((v - v_goal) / v_goal)^2; collision log(1 + O / COLLISION_SCALE), O the time integral
    of the soft overlap with every SV (m^2 s); comfort the mean of (a / 3 m/s^2)^2 +
    (omega_dot / 2 rad/s^2)^2 (the paper's bounds)."""

    speed: float = 1.0
    collision: float = 1.0
    comfort: float = 0.01


def soft_overlap(ego_state, svs, softness: float = SOFTNESS):
    """Smooth overlap of the EV's footprint with each SV's: ego_state (5,), svs (n, 4) -> (n,) m^2.

    With the penetration depths along the world axes, d_x = reach_x - |dx| and d_y likewise
    (reach: the sum of the two footprints' half extents on that axis, the EV's rotated
    footprint projected as in `jaxpto.geometry.footprints_overlap`), it is
    softplus_s(d_x) softplus_s(d_y), softplus_s(d) = s log(1 + exp(d / s)): the product of the
    depths where the footprints overlap deeply, positive and decaying like exp(-gap / s) where
    they do not, so an approach has a gradient before the contact.
    """
    dx, dy = svs[:, 0] - ego_state[0], svs[:, 1] - ego_state[1]
    ex, ey = half_extents(ego_state[2])
    reach_x, reach_y = ex + 0.5 * LENGTH, ey + 0.5 * WIDTH
    depth = lambda d: softness * jax.nn.softplus(d / softness)
    return depth(reach_x - jnp.abs(dx)) * depth(reach_y - jnp.abs(dy))


def episode_loss(rollout: Rollout, v_goal: float, dt: float, weights: LossWeights = LossWeights(),
                 softness: float = SOFTNESS) -> dict:
    """The loss of one episode and its terms (0-d arrays): speed, collision, comfort (each as
    in `LossWeights`, unweighted), total their weighted sum; and what it stands for: overlap
    the integral O (m^2 s), collided 1.0 if the footprints overlap at some step (else 0.0;
    the true outcome, no gradient), distance the distance travelled along the road (L_long,
    m). v_goal (m/s), dt (s)."""
    ego, svs, inputs = rollout.ego, rollout.svs, rollout.inputs
    overlap = dt * jnp.sum(jax.vmap(lambda x, o: jnp.sum(soft_overlap(x, o, softness)))(ego[1:], svs[1:]))
    terms = dict(
        speed=jnp.mean(((ego[1:, V] - v_goal) / v_goal) ** 2),
        collision=jnp.log1p(overlap / COLLISION_SCALE), overlap=overlap,
        comfort=jnp.mean((inputs[:, A] / 3.0) ** 2 + (inputs[:, OMEGA_DOT] / 2.0) ** 2),
        collided=jnp.any(_overlaps(ego, svs)).astype(ego.dtype),
        distance=ego[-1, PX] - ego[0, PX])
    terms["total"] = sum(getattr(weights, name) * terms[name] for name in LossWeights._fields)
    return terms


@dataclasses.dataclass(frozen=True, eq=False)
class SoftPlannerPolicy(ValuedPlannerPolicy):
    """The planner with traced parameters and a softmin decision, as a `jaxpto.policy.Policy`.

    policy: the `jaxpto.PlannerPolicy` (its config, candidates and solver options); values:
    {name: scalar} of `PlannerConfig.tunable` fields (traced ones included) replacing the
    config's, as in `jaxpto.planner.ValuedPlannerPolicy`; temperature: the softmin's
    (`jaxpto.decision.choice_weights`), 0 for the planner's own choice. The applied input is
    the weighted mean of the candidates' first inputs (the fail-safe's where it drives); the
    memory (warm starts, the previous goal) follows the hard choice, as the planner's. Not
    hashable: use it inside a traced function.
    """

    temperature: float = TEMPERATURE

    def step(self, memory, ego, svs, valid=None):
        u0, memory, plan = super().step(memory, ego, svs, valid)
        if self.temperature == 0:
            return u0, memory, plan
        weights = choice_weights(plan.score, plan.choice, self.temperature)
        return jnp.where(plan.fail_safe, u0, weights @ plan.u[:, 0]), memory, plan


def episode_terms(log_values: Mapping, scenarios: Scenario, policy: PlannerPolicy,
                  temperature: float = TEMPERATURE, weights: LossWeights = LossWeights(),
                  softness: float = SOFTNESS, traffic_params: BehaviourParams = BehaviourParams()) -> dict:
    """The `episode_loss` terms {name: (n,)} of each scenario of a batch (leading axis n on
    every leaf) in the soft closed loop, as a function of log_values {name: log of a
    `PlannerConfig.tunable` field}; pure (jit, grad, shard it; the rest static). The episodes
    run one after another (`lax.map`): on a CPU a vmap of planner episodes is slower per
    episode (README, Evaluation at scale)."""
    values = {name: jnp.exp(v) for name, v in log_values.items()}
    soft = SoftPlannerPolicy(policy, values, temperature)
    cfg = policy.cfg

    def one(scenario):
        rollout = simulate(scenario, soft, traffic_params)
        return episode_loss(rollout, cfg.v_goal, cfg.dt, weights, softness)

    return jax.lax.map(one, scenarios)


def mean_loss(terms: Mapping):
    """(mean total loss (), terms) of a batch's `episode_terms` {name: (n,)}: what `sim.tune`
    descends."""
    return jnp.mean(terms["total"]), terms


def batch_loss(log_values: Mapping, scenarios: Scenario, policy: PlannerPolicy, **options):
    """(mean total loss (), terms {name: (n,)}) of `episode_terms` (options: its keywords)."""
    return mean_loss(episode_terms(log_values, scenarios, policy, **options))
