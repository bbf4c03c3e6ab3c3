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


@pytest.mark.parametrize("n_active", [0, 1, 2, 3, 5])
def test_serial_lanes_equal_the_batched_ones(n_active):
    """serial_up_to: up to that many active lanes run fn one after another, more the whole
    batch; either way each active lane gets fn of its own arguments (the batched values, to
    round-off) and the others zeros."""
    rng = np.random.default_rng(n_active)
    x, y = rng.normal(size=(5, 3)), rng.normal(size=5)
    active = np.zeros(5, bool)
    active[rng.permutation(5)[:n_active]] = True
    fn = lambda x, y: {"a": jnp.cumsum(jnp.sin(x)) * y, "b": jnp.sum(x ** 2) + y}
    batched = jax.jit(jax.vmap(lambda a, x, y: when_any(a, fn, x, y)))(active, x, y)
    serial = jax.jit(jax.vmap(lambda a, x, y: when_any(a, fn, x, y, serial_up_to=3)))(active, x, y)
    for key in ("a", "b"):
        np.testing.assert_allclose(serial[key], batched[key], rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(serial["a"], np.where(active[:, None], np.cumsum(np.sin(x), axis=1) * y[:, None], 0.0),
                               rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(serial["b"], np.where(active, np.sum(x ** 2, axis=1) + y, 0.0), rtol=1e-14)


def test_serial_lanes_run_fn_once_each():
    """With two active lanes of six, fn runs unbatched twice (a host callback per call of the
    unbatched fn; batched, one call reports every lane at once)."""
    calls = []

    def fn(x):
        jax.debug.callback(lambda v: calls.append(np.shape(v)), x)
        return 2.0 * x

    active = np.array([False, True, False, False, True, False])
    out = jax.jit(jax.vmap(lambda a, x: when_any(a, fn, x, serial_up_to=2)))(active, jnp.arange(6.0))
    jax.block_until_ready(out)
    np.testing.assert_array_equal(out, np.where(active, 2.0 * np.arange(6.0), 0.0))
    assert calls == [(), ()], calls


@pytest.mark.parametrize("active", [[True], [True, True], [True, False], [False, True, True]])
def test_serial_only_where_it_skips_a_lane(active):
    """With serial_up_to=2, the active lanes run in turn only when some lane is inactive: a
    batch whose lanes are all active (one lane included) runs batched, once, with the same
    values (a host callback that sees the batch as one array: `jax.debug.callback` would be
    called lane by lane)."""
    calls = []

    def double(v):
        calls.append(np.shape(v))
        return 2.0 * v

    def fn(x):
        return jax.pure_callback(double, jax.ShapeDtypeStruct(x.shape, x.dtype), x,
                                 vmap_method="broadcast_all")

    active = np.array(active)
    x = jnp.arange(float(active.size))
    out = jax.jit(jax.vmap(lambda a, x: when_any(a, fn, x, serial_up_to=2)))(active, x)
    jax.block_until_ready(out)
    np.testing.assert_array_equal(out, np.where(active, 2.0 * np.arange(active.size), 0.0))
    assert calls == ([active.shape] if active.all() else [()] * int(active.sum())), calls
