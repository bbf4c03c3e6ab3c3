"""`batching.when_any`: fn where a lane is active, zeros elsewhere, and under vmap the work
is skipped for the whole batch when no lane needs it (seen through a host callback)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpto.batching import when_any


def _counting(calls):
    """fn(x, y) = (sin(x) + y, 2 x), which reports every evaluation to the host."""

    def fn(x, y):
        jax.debug.callback(lambda: calls.append(1))
        return {"a": jnp.sin(x) + y, "b": 2.0 * x}

    return fn


@pytest.mark.parametrize("active", [True, False])
def test_unbatched_is_a_cond(active):
    calls = []
    out = jax.jit(lambda a, x, y: when_any(a, _counting(calls), x, y))(active, jnp.arange(3.0), 1.0)
    expected = {"a": np.sin(np.arange(3.0)) + 1.0, "b": 2.0 * np.arange(3.0)} if active else {"a": 0.0, "b": 0.0}
    np.testing.assert_allclose(out["a"], expected["a"] * np.ones(3))
    np.testing.assert_allclose(out["b"], expected["b"] * np.ones(3))
    assert len(calls) == int(active)


def test_vmap_gives_fn_on_active_lanes_and_zeros_elsewhere():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5, 3)), rng.normal(size=5)
    active = np.array([True, False, True, True, False])
    calls = []
    out = jax.jit(jax.vmap(lambda a, x, y: when_any(a, _counting(calls), x, y)))(active, x, y)
    a = np.where(active[:, None], np.sin(x) + y[:, None], 0.0)
    b = np.where(active[:, None], 2.0 * x, 0.0)
    np.testing.assert_allclose(out["a"], a)
    np.testing.assert_allclose(out["b"], b)
    assert calls, "fn was not evaluated although some lanes are active"


def test_vmap_skips_the_work_when_no_lane_is_active():
    calls = []
    f = jax.jit(jax.vmap(lambda a, x: when_any(a, _counting(calls), x, 1.0)))
    out = f(np.zeros(4, bool), np.ones((4, 3)))
    jax.block_until_ready(out)
    assert calls == [], "fn ran for a batch in which no lane is active"
    assert all(np.all(np.asarray(v) == 0.0) for v in out.values())
    # a plain cond under vmap becomes a select and evaluates fn for every call
    plain = jax.jit(jax.vmap(lambda a, x: jax.lax.cond(a, _counting(calls), lambda x, y: {"a": x, "b": x}, x, 1.0)))
    jax.block_until_ready(plain(np.zeros(4, bool), np.ones((4, 3))))
    assert calls, "the premise of when_any: vmap of lax.cond evaluates both branches"


def test_nested_vmap_and_unbatched_arguments():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 3, 4))
    active = rng.random((2, 3)) < 0.5
    fn = lambda x, y: jnp.cumsum(x) * y
    out = jax.jit(jax.vmap(jax.vmap(lambda a, x: when_any(a, fn, x, 3.0))))(active, x)
    np.testing.assert_allclose(out, np.where(active[..., None], np.cumsum(x, axis=-1) * 3.0, 0.0))
