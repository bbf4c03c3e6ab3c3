"""Control flow that sees the batch under `jax.vmap`.

`vmap` turns a `lax.cond` whose predicate differs between lanes into a select that evaluates
both branches for every lane, so a per-candidate "solve again if this QP failed" costs the
fallback on every call. `when_any` decides for the whole batch instead: the work runs when at
least one lane needs it (for all lanes, as vmap must, or for the active lanes one after another
when only a few are: `serial_up_to`) and is skipped otherwise.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def when_any(active, fn, *args, serial_up_to: int = 0):
    """fn(*args) where `active` (a traced bool), zeros of the same structure where not.

    Unbatched this is `lax.cond(active, fn, zeros)`. Under `vmap`, fn is evaluated (vmapped,
    for every lane) only if some lane is active, and inactive lanes get zeros. Under several
    nested vmaps the outer ones turn the decision back into a select (fn then runs for every
    outer lane, as with a plain `lax.cond`).

    serial_up_to: under `vmap`, when at most this many lanes are active and some lane is not,
    fn runs unbatched for each active lane in turn instead of for every lane (0: never). On a
    CPU a batched computation costs about its lanes' sum (an interior point on one lane of
    six: a quarter), so running lanes in turn pays only where it skips one: a batch whose
    lanes are all active, a batch of one included, runs batched. On a GPU the batch is nearly
    free and this only serialises. Under nested vmaps the outer ones evaluate both ways.

    fn is traced once, to a jaxpr that every branch below evaluates (tracing a solver's
    Python code is far slower than replaying its jaxpr).
    """
    closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*args)
    out_tree = jax.tree.structure(out_shape)

    def call(*args):
        return jax.tree.unflatten(out_tree, jax.core.eval_jaxpr(closed.jaxpr, closed.consts, *jax.tree.leaves(args)))

    def zeros(*_, lanes=()):
        return jax.tree.map(lambda s: jnp.zeros(lanes + s.shape, s.dtype), out_shape)

    def select(active, *args):
        """fn on every lane, zeros on the inactive ones; active (lanes,)."""
        lanes = lambda a: active.reshape(active.shape + (1,) * (a.ndim - 1))
        return jax.tree.map(lambda a: jnp.where(lanes(a), a, jnp.zeros_like(a)), jax.vmap(call)(*args))

    def serial(active, *args):
        """fn unbatched for each active lane in turn, zeros on the others; active (lanes,)."""
        order = jnp.argsort(~active, stable=True)          # the active lanes first

        def one(i, out):
            lane = order[i]
            value = call(*jax.tree.map(lambda a: a[lane], args))
            return jax.tree.map(lambda o, v: o.at[lane].set(v), out, value)

        return lax.fori_loop(0, jnp.sum(active), one, zeros(lanes=active.shape))

    def some(active, *args):
        """fn where some lane is active: for every lane, or for the active ones in turn where
        they are at most serial_up_to and not all of the lanes."""
        limit = min(serial_up_to, active.shape[0] - 1)
        if limit < 1:
            return select(active, *args)
        return lax.cond(jnp.sum(active) <= limit, serial, select, active, *args)

    @jax.custom_batching.custom_vmap
    def run(active, *args):
        return lax.cond(active, call, zeros, *args)

    @run.def_vmap
    def _rule(axis_size, in_batched, active, *args):
        full = lambda a, batched: a if batched else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a))
        active, *args = jax.tree.map(full, (active, *args), tuple(in_batched))
        out = lax.cond(jnp.any(active), some, lambda *_: zeros(lanes=(axis_size,)), active, *args)
        return out, jax.tree.map(lambda _: True, out)

    return run(jnp.asarray(active, bool), *args)
