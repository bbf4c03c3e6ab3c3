"""The SQP's search: how far to go along a QP step, by backtracking on an exact-penalty merit.

    phi(X, U) = J + mu * sum |defects| + rho * sum (state-bound violations)
                  [+ rho_sep * sum (separation violations), the safe formulation's rows,
                   or its augmented-Lagrangian term]

`backtrack` tries the step sizes 1, 1/2, 1/4, ... (one merit evaluation per trial, usually
one) and takes the first, the longest, that satisfies the Armijo condition
phi(alpha) <= phi(0) + ARMIJO * alpha * min(slope, 0), or the shortest. It knows nothing
about the problem: the caller's `trial(alpha)` evaluates a point.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

ARMIJO = 1e-4   # sufficient-decrease fraction of the directional derivative


class MeritTerms(NamedTuple):
    """What the merit and the stopping test need to know of a point: J, the sums (for the
    merit) and maxima (for feasibility) of |defects|, of the state-bound violations and, for
    a problem with separation constraints, of their violations (else None); augmented: the
    separation's augmented-Lagrangian term where the SQP imposes them so (the merit's
    separation part then, and separation_sum None)."""

    cost: jax.Array
    defect_sum: jax.Array
    violation_sum: jax.Array
    defect_max: jax.Array
    violation_max: jax.Array
    separation_sum: jax.Array | None = None
    separation_max: jax.Array | None = None
    augmented: jax.Array | None = None

    @property
    def feasibility(self):
        f = jnp.maximum(self.defect_max, self.violation_max)
        return f if self.separation_max is None else jnp.maximum(f, self.separation_max)


def merit(terms: MeritTerms, mu, rho, rho_sep=None):
    """phi = J + mu sum |defects| + rho sum violations (+ rho_sep sum separation violations, or
    the augmented-Lagrangian term)."""
    value = terms.cost + mu * terms.defect_sum + rho * terms.violation_sum
    if terms.separation_sum is not None:
        value = value + rho_sep * terms.separation_sum
    return value if terms.augmented is None else value + terms.augmented


def backtrack(trial: Callable, merit0, slope, steps):
    """The longest step of `steps` (descending, steps[0] = 1) that satisfies Armijo, else the
    last. trial(alpha) -> (merit value, aux) evaluates the point at step size alpha.

    Returns (index k into steps, aux of that point, merit value of the full step)."""
    bound = lambda alpha: merit0 + ARMIJO * alpha * jnp.minimum(slope, 0.0)

    def attempt(k):
        value, aux = trial(steps[k])
        return value <= bound(steps[k]), aux, value

    full_ok, full, full_value = attempt(0)
    k, _, aux = jax.lax.while_loop(
        lambda c: ~c[1] & (c[0] < steps.shape[0] - 1),
        lambda c: (c[0] + 1, *attempt(c[0] + 1)[:2]), (jnp.array(0), full_ok, full))
    return k, aux, full_value
