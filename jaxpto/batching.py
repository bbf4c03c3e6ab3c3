"""Control flow that sees the batch under `jax.vmap`.

`vmap` turns a `lax.cond` whose predicate differs between lanes into a select that evaluates
both branches for every lane, so a per-candidate "solve again if this QP failed" costs the
fallback on every call. `when_any` decides for the whole batch instead: the work runs when at
least one lane needs it (then for all lanes, as vmap must) and is skipped otherwise.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def _zeros(fn, *args):
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(fn, *args))


def when_any(active, fn, *args):
    """fn(*args) where `active` (a traced bool), zeros of the same structure where not.

    Unbatched this is `lax.cond(active, fn, zeros)`. Under `vmap`, fn is evaluated (vmapped,
    for every lane) only if some lane is active, and inactive lanes get zeros. Under several
    nested vmaps the outer ones turn the decision back into a select (fn then runs for every
    outer lane, as with a plain `lax.cond`).
    """

    def select(active, *args):
        """fn on every lane, zeros on the inactive ones; active (lanes,)."""
        lanes = lambda a: active.reshape(active.shape + (1,) * (a.ndim - 1))
        return jax.tree.map(lambda a: jnp.where(lanes(a), a, jnp.zeros_like(a)), jax.vmap(fn)(*args))

    @jax.custom_batching.custom_vmap
    def run(active, *args):
        return lax.cond(active, fn, lambda *a: _zeros(fn, *a), *args)

    @run.def_vmap
    def _rule(axis_size, in_batched, active, *args):
        full = lambda a, batched: a if batched else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a))
        active, *args = jax.tree.map(full, (active, *args), tuple(in_batched))
        out = lax.cond(jnp.any(active), select, lambda _, *a: _zeros(jax.vmap(fn), *a), active, *args)
        return out, jax.tree.map(lambda _: True, out)

    return run(jnp.asarray(active, bool), *args)
