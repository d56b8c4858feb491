"""The fast encoders' convolution + max pooling (architecture.md "Performance"): the same
function as ``network.pooled_features``, with its backward pass written out."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jcount.config import NetworkConfig
from jcount.model.network import ACTIVATION_FNS, pooled_features, by_activation, hidden3_input


# The fast paths' convolution + pooling. A pooled cell is the max over its p x p pooling
# phases of act(conv + b); the activations are non-decreasing, so that is act(max over
# phases of conv + b). Each phase's convolution is k x k shifted, strided slices of the
# image times a weight, summed (elementwise work XLA:CPU fuses into one loop; its
# lax.conv with one input channel is several times slower). The backward pass is written
# out: the weight gradient is one matmul over the image's polyphase components and each
# phase's cotangent, taken only where that phase won the max; images get no gradient
# (they are data).
MONOTONE = ("relu", "tanh", "sigmoid")


def _act_grad(name: str, y: jax.Array) -> jax.Array:
    """d act / d z from the activation's output y = act(z)."""
    if name == "relu":
        return (y > 0).astype(y.dtype)
    if name == "tanh":
        return 1.0 - y * y
    if name == "sigmoid":
        return y * (1.0 - y)
    raise ValueError(f"no output-form derivative for activation {name!r}")


def _phase_slices(x: jax.Array, k: int, p: int, ph: int, pw: int):
    """For each pooling phase (a, b) and kernel offset (i, j): the image pixels under
    that tap for every pooled cell, x[n, p*r + a + i, p*c + b + j] -> [N, ph, pw]."""
    return [[x[:, a + i: a + i + p * (ph - 1) + 1: p, b + j: b + j + p * (pw - 1) + 1: p]
             for i in range(k) for j in range(k)]
            for a in range(p) for b in range(p)]


def _phase_convs(w, x, k, p, ph, pw) -> list[jax.Array]:
    """The convolution at each pooling phase, p*p arrays [N, F, ph, pw] (elementwise work
    that XLA fuses into its consumer)."""
    taps = w.reshape(k * k, -1)                                           # [k*k, F]
    return [sum(taps[t][None, :, None, None] * s[:, None] for t, s in enumerate(tap))
            for tap in _phase_slices(x, k, p, ph, pw)]


def _phase_max(w, x, k, p, ph, pw):
    """(max over phases of the convolution [N, F, ph, pw], index of the winning phase: the
    first on a tie). One variadic reduce over the phases gives both, so XLA:CPU computes
    the convolution once; a max and a separate argmax each computed it (twice the cost)."""
    convs = jnp.stack(_phase_convs(w, x, k, p, ph, pw))
    phase = jax.lax.broadcasted_iota(jnp.int8, convs.shape, 0)

    def first_max(a, b):
        (va, ia), (vb, ib) = a, b
        na, nb = jnp.isnan(va), jnp.isnan(vb)           # a NaN wins, as in jnp.maximum
        same = (vb == va) | (na & nb)
        take = (vb > va) | (nb & ~na) | (same & (ib < ia))  # order-free: the lowest phase
        return jnp.where(take, vb, va), jnp.where(take, ib, ia)
    init = (jnp.array(-jnp.inf, convs.dtype), jnp.int8(p * p))
    return jax.lax.reduce((convs, phase), init, first_max, (0,))


# XLA:CPU fuses a cheap elementwise producer into each of its consumers and computes it
# again in each: the convolution would be recomputed inside every hand window's slice and
# every fusion of the backward pass that reads the winning phase. ``materialize`` is the
# identity whose output XLA cannot fuse through: a while loop whose trip count (1) it
# cannot know when compiling (it removes ``optimization_barrier``, loops of a known trip
# count of 1 and loop-invariant values).
@jax.custom_vjp
def materialize(xs):
    """The identity on a pytree of arrays (its gradient too), computed into buffers."""
    return _materialize(xs)


def _materialize(xs):
    first = jax.tree.leaves(xs)[0].reshape(-1)[0]
    once = (first == first).astype(jnp.int32)   # noqa: PLR0124 (1, or 0 if NaN: identity)

    def body(c):
        return c[0] + 1, jax.tree.map(lambda a: a * once.astype(a.dtype), c[1])
    return jax.lax.while_loop(lambda c: c[0] < once, body, (jnp.int32(0), xs))[1]


materialize.defvjp(lambda xs: (_materialize(xs), None), lambda _, ct: (ct,))


def _pool_grid(x, k: int, p: int) -> tuple[int, int]:
    """The pooled cells (rows, columns) of images x [N, h, w]."""
    return (x.shape[1] - k + 1) // p, (x.shape[2] - k + 1) // p


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5))
def conv_pool(w, b, x, k: int, p: int, activation: str):
    """act(conv(x, w) + b) max-pooled p x p: x [N, h, w], w [k, k, F] -> [N, F, h', w'].
    Without a gradient (the evaluation), the winning phase is not needed: a plain max."""
    ph, pw = _pool_grid(x, k, p)
    best = _materialize(functools.reduce(jnp.maximum, _phase_convs(w, x, k, p, ph, pw)))
    return ACTIVATION_FNS[activation](best + b[None, :, None, None])


def _conv_pool_fwd(w, b, x, k, p, activation):
    ph, pw = _pool_grid(x, k, p)
    best, arg = _materialize(_phase_max(w, x, k, p, ph, pw))
    y = ACTIVATION_FNS[activation](best + b[None, :, None, None])          # [N, F, ph, pw]
    return y, (x, y, arg)


def _conv_pool_bwd(k, p, activation, res, dy):
    x, y, arg = res
    ph, pw = y.shape[2], y.shape[3]
    d = (dy * _act_grad(activation, y)).transpose(0, 2, 3, 1)             # [N, ph, pw, F]
    arg = arg.transpose(0, 2, 3, 1)
    # The weight gradient by polyphase components: the pixel under tap (i, j) of phase
    # (a, b) at cell (r, c) is x[p*r + a + i, p*c + b + j], one of only s*s = (p+k-1)^2
    # strided images (16, not the 36 (phase, tap) pairs). One matmul of those images
    # [s*s, cells] by the cotangents [cells, phase x filter] (each phase's cotangent only
    # where it won the max) gives every (image, phase) product; a tap's gradient is the
    # sum of the p*p entries with u = a + i, v = b + j.
    s = p + k - 1
    poly = jnp.stack([x[:, u:u + p * (ph - 1) + 1:p, v:v + p * (pw - 1) + 1:p]
                      for u in range(s) for v in range(s)]).reshape(s * s, -1)
    won = jnp.stack([jnp.where(arg == q, d, 0.0) for q in range(p * p)], axis=3)
    prod = (poly @ won.reshape(poly.shape[1], -1)).reshape(s, s, p, p, -1)
    dw = jnp.stack([jnp.stack([sum(prod[a + i, b + j, a, b] for a in range(p) for b in range(p))
                               for j in range(k)]) for i in range(k)])    # [k, k, F]
    return dw, d.sum(axis=(0, 1, 2)), None


conv_pool.defvjp(_conv_pool_fwd, _conv_pool_bwd)


def fast_pooled(params, net: NetworkConfig, images: jax.Array) -> jax.Array:
    """``network.pooled_features`` by ``conv_pool`` (equal up to rounding)."""
    if isinstance(net.conv_activation, str) and net.conv_activation not in MONOTONE:
        return pooled_features(params, net, images)
    w = params["conv"]["w"][:, :, 0, :]
    return by_activation(net.conv_activation, lambda a: lambda w, b, x: conv_pool(
        w, b, x, net.kernel, net.pool, a))(w, params["conv"]["b"], images)


def encode(params, net: NetworkConfig, images: jax.Array) -> jax.Array:
    """``network.encode`` with the convolution and pooling by ``conv_pool``."""
    return hidden3_input(params, fast_pooled(params, net, images))
