"""The fast paths' hand-written pieces against plain autodiff: convolution + pooling,
the closed loop's backward pass, and the seeds sharded over devices."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcount import network, run
from jcount.config import NetworkConfig
from jcount.scene import render


@pytest.mark.parametrize("activation", network.MONOTONE)
@pytest.mark.parametrize("kernel, pool", [(3, 2), (4, 3)])
def test_conv_pool_equals_lax_conv(activation, kernel, pool):
    net = NetworkConfig(filters=3, kernel=kernel, pool=pool, conv_activation=activation)
    params = network.init_params(jax.random.key(0), net)
    params["conv"]["b"] = jnp.asarray([0.05, -0.02, 0.1])
    images = jnp.clip(jax.random.uniform(jax.random.key(1), (3, 17, 23)) - 0.3, 0.0, 1.0)
    ct = jax.random.normal(jax.random.key(2), network._pooled(params, net, images).shape)

    def loss(fn):
        return lambda p: jnp.sum(fn(p, net, images) * ct)
    np.testing.assert_allclose(network._fast_pooled(params, net, images),
                               network._pooled(params, net, images), rtol=1e-6, atol=1e-6)
    g_fast = jax.grad(loss(network._fast_pooled))(params)["conv"]
    g_ref = jax.grad(loss(network._pooled))(params)["conv"]
    for name in ("w", "b"):
        scale = float(jnp.abs(g_ref[name]).max())
        assert scale > 0
        np.testing.assert_allclose(g_fast[name], g_ref[name], rtol=0, atol=1e-5 * scale)


def test_closed_loop_backward_equals_autodiff():
    """The written-out backward pass of the recurrence against JAX's own derivative of
    the same forward scan."""
    kg, kc, ku, kw, kb, kr = jax.random.split(jax.random.key(3), 6)
    rows, batch, width = 24, 5, 6
    G = jax.random.normal(kg, (rows, width))
    c = jax.random.normal(kc, (batch, width))
    U = jax.random.normal(ku, (width, width))
    wg, bg = 3.0 * jax.random.normal(kw, (width, 7)), jax.random.normal(kb, (7,))
    gestures = render.make_scene().gestures
    row0 = jnp.asarray([0, 12, 0, 12, 0])
    own = jnp.asarray([True, True, False, True, False])
    puppet = jax.random.randint(kr, (15, batch), 0, 12)
    ct = jax.random.normal(jax.random.key(4), (15, batch, width))

    def fast(G, c, U):
        hs, _ = network.closed_loop(G, c, U, wg, bg, gestures, row0, own, puppet, "sigmoid")
        return jnp.sum(hs * ct)

    def plain(G, c, U):
        (hs, _), _ = network._closed_loop_fwd(G, c, U, wg, bg, gestures, row0, own, puppet,
                                              "sigmoid")
        return jnp.sum(hs * ct)
    hands = network.closed_loop(G, c, U, wg, bg, gestures, row0, own, puppet, "sigmoid")[1]
    assert len(np.unique(np.asarray(hands))) >= 3
    for a, b in zip(jax.grad(fast, (0, 1, 2))(G, c, U), jax.grad(plain, (0, 1, 2))(G, c, U)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_over_seeds_pads_and_shards():
    """An odd seed count over the devices: each seed's result is its own."""
    xs = {"a": jnp.arange(3.0)[:, None] * jnp.ones((3, 4)), "k": jnp.arange(3)}

    def f(x, shared):
        return x["a"] * shared + x["k"], jnp.sum(x["a"])
    got = jax.jit(lambda xs: run.over_seeds(f, xs, jnp.float32(2.0)))(xs)
    want = jax.lax.map(lambda x: f(x, 2.0), xs)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_array_equal(a, b)
