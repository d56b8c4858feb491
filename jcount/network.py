"""The network (paper, "Network architecture", Fig. 1b; design.md "The network").

Per time step: image -> Conv (filters x kernel x kernel, valid) -> activation -> max pool
-> Hidden 3 (dense) -> Elman Hidden 4 (input [Hidden 3, trigger] plus its own previous
activation) -> Number output (11, softmax) and Gesture output (7, sigmoid).

Parameters are a dict named after the paper's layers. The 15 steps are one ``lax.scan``;
the gesture loop is closed: the image at step t shows the hand of the posture nearest to
the gesture output at step t-1 (a discrete choice, no gradient), or the puppet's hand.

Three ways to get Hidden 3's input, equal up to rounding (``path``):
- plain: compose and encode every step's image inside the scan (B x 15 encodings);
- variants: a layout's frame at any step is one of 24 variants (trigger line off/on x 12
  hand states), so encode each of the batch's 10 layouts x 24 variants once, outside the
  scan, and let each step gather the pre-activation it needs (240 encodings);
- local (default): encode each layout's plain ball image once and add, per overlay (the
  line, each hand), the change on the few pooled cells the overlay can reach.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount.config import ACTIVATIONS, FEEDBACKS, NetworkConfig
from jcount.scene import postures, render
from jcount.skills import MAX_WORD, N_STEPS, Targets, nearest_posture

N_WORDS = MAX_WORD + 1          # number words 0..10
N_JOINTS = 7
N_HANDS = postures.N_POSTURES   # 11 pointing hands + none
N_VARIANTS = 2 * N_HANDS        # trigger line off/on x hand state
N_TRIGGERS = 2

Params = dict  # {"conv", "hidden3", "hidden4", "number", "gesture"} -> {"w", ("u"), "b"}

ACTIVATION_FNS = {"relu": jax.nn.relu, "tanh": jnp.tanh, "sigmoid": jax.nn.sigmoid}


# A layer's activation is static (its name, in a study) or traced (in a sweep, where grid
# points that differ only in activations share one program): an int32 index into
# ``ACTIVATIONS``, the choice made by ``lax.switch``, which under ``lax.map`` runs only the
# chosen branch.

def by_activation(spec, make):
    """``make(name)`` for a static activation ``spec``; for a traced index, a function
    that runs ``make(name)`` of the indexed name."""
    if isinstance(spec, str):
        return make(spec)
    branches = [make(name) for name in ACTIVATIONS]
    return lambda *args: jax.lax.switch(spec, branches, *args)


def activate(spec, z: jax.Array) -> jax.Array:
    return by_activation(spec, lambda name: ACTIVATION_FNS[name])(z)


def shape_only(net: NetworkConfig) -> NetworkConfig:
    """``net`` with the default activations: what its parameters' shapes depend on."""
    return dataclasses.replace(net, **{f.name: f.default for f in dataclasses.fields(net)
                                       if f.name.endswith("_activation")})


def with_activations(net: NetworkConfig, codes: jax.Array) -> NetworkConfig:
    """``net`` whose three activations are the traced indices ``codes`` [3] (conv,
    Hidden 3, Hidden 4). Only for use inside a trace."""
    return dataclasses.replace(net, conv_activation=codes[0], hidden3_activation=codes[1],
                               hidden4_activation=codes[2])


def _glorot(key: jax.Array, shape: tuple[int, ...], fan_in: int, fan_out: int) -> jax.Array:
    limit = jnp.sqrt(6.0 / (fan_in + fan_out))
    return jax.random.uniform(key, shape, jnp.float32, -limit, limit)


def init_params(key: jax.Array, net: NetworkConfig) -> Params:
    """Glorot-uniform weights from ``key``, zero biases (design.md "The network")."""
    k = net.kernel
    flat = net.flat_size()
    keys = dict(zip(("conv", "hidden3", "hidden4", "context", "number", "gesture"),
                    jax.random.split(key, 6)))
    z = lambda n: jnp.zeros((n,), jnp.float32)
    return {
        "conv": {"w": _glorot(keys["conv"], (k, k, 1, net.filters), k * k, k * k * net.filters),
                 "b": z(net.filters)},
        "hidden3": {"w": _glorot(keys["hidden3"], (flat, net.hidden3), flat, net.hidden3),
                    "b": z(net.hidden3)},
        "hidden4": {"w": _glorot(keys["hidden4"], (net.hidden3 + N_TRIGGERS, net.hidden4),
                                 net.hidden3 + N_TRIGGERS, net.hidden4),
                    "u": _glorot(keys["context"], (net.hidden4, net.hidden4),
                                 net.hidden4, net.hidden4),
                    "b": z(net.hidden4)},
        "number": {"w": _glorot(keys["number"], (net.hidden4, N_WORDS), net.hidden4, N_WORDS),
                   "b": z(N_WORDS)},
        "gesture": {"w": _glorot(keys["gesture"], (net.hidden4, N_JOINTS), net.hidden4,
                                 N_JOINTS),
                    "b": z(N_JOINTS)},
    }


# Padded widths (sweeps): a network of Hidden 3 / Hidden 4 widths (h3, h4) held in the
# arrays of a wider one, so that grid points of several widths share one program. The
# extra units' weights in and out are zero and stay zero (their gradients are masked in
# the update, ``learning.sgd_step``): an extra unit then adds exact zeros to every unit
# it feeds, and the padded network computes the narrow one's function (equal up to the
# order of a matmul's sums).

def pad_params(params: Params, wide: NetworkConfig) -> Params:
    """The narrow ``params`` placed into zero arrays of ``wide``'s shapes (no seed
    axis). Hidden 4's input rows are [Hidden 3 units, triggers]; the triggers' rows move
    to the end of the wide Hidden 3."""
    h3, h4 = params["hidden3"]["b"].shape[0], params["hidden4"]["b"].shape[0]
    H3, H4 = wide.hidden3, wide.hidden4
    if h3 > H3 or h4 > H4:
        raise ValueError(f"widths ({h3}, {h4}) exceed the padded ({H3}, {H4})")

    def into(a, shape):
        return jnp.zeros(shape, a.dtype).at[tuple(slice(0, n) for n in a.shape)].set(a)

    w4 = params["hidden4"]["w"]
    w4_wide = (jnp.zeros((H3 + N_TRIGGERS, H4), w4.dtype)
               .at[:h3, :h4].set(w4[:h3]).at[H3:, :h4].set(w4[h3:]))
    return {
        "conv": params["conv"],
        "hidden3": {"w": into(params["hidden3"]["w"], (wide.flat_size(), H3)),
                    "b": into(params["hidden3"]["b"], (H3,))},
        "hidden4": {"w": w4_wide,
                    "u": into(params["hidden4"]["u"], (H4, H4)),
                    "b": into(params["hidden4"]["b"], (H4,))},
        "number": {"w": into(params["number"]["w"], (H4, N_WORDS)),
                   "b": params["number"]["b"]},
        "gesture": {"w": into(params["gesture"]["w"], (H4, N_JOINTS)),
                    "b": params["gesture"]["b"]},
    }


def unpad_params(params: Params, narrow: NetworkConfig) -> Params:
    """The inverse of ``pad_params``."""
    h3, h4 = narrow.hidden3, narrow.hidden4
    w4 = params["hidden4"]["w"]
    return {
        "conv": params["conv"],
        "hidden3": {"w": params["hidden3"]["w"][:, :h3], "b": params["hidden3"]["b"][:h3]},
        "hidden4": {"w": jnp.concatenate([w4[:h3, :h4], w4[-N_TRIGGERS:, :h4]]),
                    "u": params["hidden4"]["u"][:h4, :h4], "b": params["hidden4"]["b"][:h4]},
        "number": {"w": params["number"]["w"][:h4], "b": params["number"]["b"]},
        "gesture": {"w": params["gesture"]["w"][:h4], "b": params["gesture"]["b"]},
    }


def width_mask(wide: NetworkConfig, widths: jax.Array) -> dict:
    """1 on the weights of a padded network that belong to the narrow one of ``widths``
    = (h3, h4) (traced), 0 on the padding: {layer: {leaf: mask}} for the padded layers."""
    H3, H4 = wide.hidden3, wide.hidden4
    on3 = jnp.arange(H3) < widths[0]                                       # [H3]
    on4 = jnp.arange(H4) < widths[1]                                       # [H4]
    rows4 = jnp.concatenate([on3, jnp.ones((N_TRIGGERS,), bool)])         # [H3 + 2]
    f = lambda m: m.astype(jnp.float32)
    return {
        "hidden3": {"w": f(jnp.broadcast_to(on3, (wide.flat_size(), H3))), "b": f(on3)},
        "hidden4": {"w": f(rows4[:, None] & on4[None]), "u": f(on4[:, None] & on4[None]),
                    "b": f(on4)},
        "number": {"w": f(jnp.broadcast_to(on4[:, None], (H4, N_WORDS)))},
        "gesture": {"w": f(jnp.broadcast_to(on4[:, None], (H4, N_JOINTS)))},
    }


def encode(params: Params, net: NetworkConfig, images: jax.Array,
           fast: bool = False) -> jax.Array:
    """Hidden 3's pre-activation of images [N, H, W] -> [N, hidden3] (``fast``: the
    convolution and pooling by ``conv_pool``, else by ``lax.conv`` and autodiff)."""
    pooled = (_fast_pooled if fast else _pooled)(params, net, images)     # [N, F, 19, 66]
    flat = pooled.reshape(pooled.shape[0], -1)                             # [N, 8778]
    return flat @ params["hidden3"]["w"] + params["hidden3"]["b"]


def variants(scene: render.Scene, balls: jax.Array) -> jax.Array:
    """All frames of each layout: [L, H, W] -> [L, 2 (line), 12 (hand), H, W]."""
    line = jnp.array([0.0, 1.0])[:, None, None, None] * scene.line         # [2, 1, H, W]
    frames = balls[:, None, None] + line[None] + scene.hands[None, None]
    return jnp.minimum(frames, 1.0)


class Sequences(NamedTuple):
    """A batch of sequences: which layout each shows, and what its skill asks."""
    layout: jax.Array    # [B] int32 index into the batch's layouts
    targets: Targets     # per-sequence triggers and per-step targets


class Outputs(NamedTuple):
    """Per-step outputs of a batch [B, 15, ...]."""
    logits: jax.Array    # [B, 15, 11] number-word logits
    gesture: jax.Array   # [B, 15, 7] gesture output (sigmoid)
    hand: jax.Array      # [B, 15] int32 the hand drawn in each step's image (11 = none)


def _elman_step(params: Params, net: NetworkConfig, h4, pre3, trigger):
    h3 = activate(net.hidden3_activation, pre3)
    x = jnp.concatenate([h3, trigger], axis=-1)
    h4 = activate(net.hidden4_activation,
        x @ params["hidden4"]["w"] + h4 @ params["hidden4"]["u"] + params["hidden4"]["b"])
    logits = h4 @ params["number"]["w"] + params["number"]["b"]
    gesture = jax.nn.sigmoid(h4 @ params["gesture"]["w"] + params["gesture"]["b"])
    return h4, logits, gesture


PATHS = ("local", "variants", "plain")


def _pool_box(support: np.ndarray, net: NetworkConfig) -> tuple[int, int, int, int] | None:
    """Pooled cells (r0, r1, c0, c1) whose receptive field touches ``support`` [H, W]."""
    k, p = net.kernel, net.pool
    ph, pw = net.pooled_shape()
    ch, cw = net.conv_shape()
    touched = np.zeros((ch, cw), bool)                 # conv outputs that see the overlay
    for i in range(k):
        for j in range(k):
            touched |= support[i:i + ch, j:j + cw]
    cells = touched[:ph * p, :pw * p].reshape(ph, p, pw, p).any(axis=(1, 3))
    if not cells.any():
        return None
    rows, cols = np.nonzero(cells.any(axis=1))[0], np.nonzero(cells.any(axis=0))[0]
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _overlaps(a, b) -> bool:
    return (a is not None and b is not None and a[0] < b[1] and b[0] < a[1]
            and a[2] < b[3] and b[2] < a[3])


def variant_boxes(net: NetworkConfig):
    """Static plan of the local path: the pooled-cell box that the trigger line changes,
    the box each hand changes, and the (line, hand) pairs whose boxes overlap, for which
    the correction is computed jointly over the union box (so the sum stays exact)."""
    return _variant_boxes(net.kernel, net.pool)


@functools.cache
def _variant_boxes(kernel: int, pool: int):
    net = NetworkConfig(kernel=kernel, pool=pool)     # only the geometry matters
    _, hands, line, _ = render._scene_numpy()
    line_box = _pool_box(line > 0, net)
    hand_boxes = tuple(_pool_box(h > 0, net) for h in hands)
    joint = {}
    for h, box in enumerate(hand_boxes):
        if _overlaps(box, line_box):
            joint[h] = (min(box[0], line_box[0]), max(box[1], line_box[1]),
                        min(box[2], line_box[2]), max(box[3], line_box[3]))
    return line_box, hand_boxes, tuple(sorted(joint.items()))


def _pooled(params, net: NetworkConfig, images: jax.Array) -> jax.Array:
    """conv -> activation -> max pool of images [N, h, w] -> [N, F, h', w'], written as a
    researcher would (``lax.conv`` and autodiff): the plain path's reference."""
    conv = jax.lax.conv_general_dilated(
        images[..., None], params["conv"]["w"], (1, 1), "VALID",
        dimension_numbers=("NHWC", "HWIO", "NHWC")) + params["conv"]["b"]
    a = activate(net.conv_activation, conv)
    p = net.pool
    ph, pw = a.shape[1] // p, a.shape[2] // p
    # Max pooling as a reshape and a max: its gradient is far cheaper on XLA:CPU than
    # reduce_window's select-and-scatter.
    a = a[:, :ph * p, :pw * p].reshape(a.shape[0], ph, p, pw, p, a.shape[3])
    return a.max(axis=(2, 4)).transpose(0, 3, 1, 2)                     # [N, F, h', w']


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


def _fast_pooled(params, net: NetworkConfig, images: jax.Array) -> jax.Array:
    """``_pooled`` by ``conv_pool`` (equal up to rounding)."""
    if isinstance(net.conv_activation, str) and net.conv_activation not in MONOTONE:
        return _pooled(params, net, images)
    w = params["conv"]["w"][:, :, 0, :]
    return by_activation(net.conv_activation, lambda a: lambda w, b, x: conv_pool(
        w, b, x, net.kernel, net.pool, a))(w, params["conv"]["b"], images)


def _hand_windows(net: NetworkConfig):
    return _hand_windows_of(net.kernel, net.pool)


def _windows(boxes, grid) -> tuple[int, int, tuple]:
    """One window size (rows, columns of pooled cells) that holds each of ``boxes``, and
    each window's start, placed over its box inside the ``grid``: the overlays are then
    corrected in one batched computation. Cells of a window outside its overlay's box
    see no overlay, so their correction is exactly zero."""
    ph, pw = grid
    nr = max(b[1] - b[0] for b in boxes)
    nc = max(b[3] - b[2] for b in boxes)
    return nr, nc, tuple((min(b[0], ph - nr), min(b[2], pw - nc)) for b in boxes)


@functools.cache
def _hand_windows_of(kernel: int, pool: int):
    """The hands with a box, and their windows (``_windows``)."""
    net = NetworkConfig(kernel=kernel, pool=pool)
    _, hand_boxes, _ = variant_boxes(net)
    hands = tuple(h for h, box in enumerate(hand_boxes) if box is not None)
    if not hands:
        return (), 0, 0, ()
    return (hands, *_windows([hand_boxes[h] for h in hands], net.pooled_shape()))


# Two hands in one frame (design.md "Skills"): the puppet's hand is drawn in addition to the
# network's own. A puppet sequence always has the trigger line; its frame with own hand h
# and puppet hand p (both pointing postures) is one of the PAIRS, h <= p (the sum is
# symmetric; h = p is one hand drawn twice, summed and clipped like any overlay).
PAIRS = tuple((h, p) for h in range(postures.BASE) for p in range(h, postures.BASE))
PAIR_INDEX = np.zeros((N_HANDS, N_HANDS), np.int32)   # [own, puppet] -> index into PAIRS
for _i, (_h, _p) in enumerate(PAIRS):
    PAIR_INDEX[_h, _p] = PAIR_INDEX[_p, _h] = _i


def _union(a, b):
    return (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))


@functools.cache
def _pair_plan(kernel: int, pool: int):
    """The pairs whose two hands' boxes overlap, with the box their joint change needs (and
    whether the line's box joins it); every other pair's change is the sum of its hands'
    own, exactly (each pooled cell sees only the overlays whose box holds it)."""
    net = NetworkConfig(kernel=kernel, pool=pool)
    line_box, hand_boxes, _ = variant_boxes(net)
    joint = []
    for i, (h, p) in enumerate(PAIRS):
        a, b = hand_boxes[h], hand_boxes[p]
        if a is None or b is None or not _overlaps(a, b):
            continue
        box = _union(a, b)
        with_line = _overlaps(box, line_box)
        joint.append((i, _union(box, line_box) if with_line else box, with_line))
    return tuple(joint)


def _overlay_cells(params, net: NetworkConfig, balls, overlays, starts, nr, nc):
    """The pooled cells [L, F, nr, O, nc] of the ball images [L, H, W] with each of
    ``overlays`` [H, W] added (then clipped), on the nr x nc cells from its ``start``.

    The O crops lie side by side in one wide image per layout (each crop's width rounded
    up to a multiple of the pool, so its cells align), which keeps the arrays' minor
    dimension long; cells that straddle two crops are computed and dropped."""
    k, p = net.kernel, net.pool
    hc, wc = nr * p + k - 1, nc * p + k - 1
    stride = -(-wc // p)                                  # pooled columns per crop
    crops = [jnp.minimum(balls[:, r * p:r * p + hc, c * p:c * p + wc]
                         + ov[r * p:r * p + hc, c * p:c * p + wc], 1.0)
             for ov, (r, c) in zip(overlays, starts)]
    pad = [(0, 0), (0, 0), (0, stride * p - wc)]
    wide = jnp.concatenate([jnp.pad(cr, pad) for cr in crops], axis=2)     # [L, hc, O*s*p]
    cells = _fast_pooled(params, net, wide)                               # [L, F, nr, ~O*s]
    n_layouts, n_over = balls.shape[0], len(overlays)
    cells = jnp.pad(cells, [(0, 0)] * 3 + [(0, n_over * stride - cells.shape[3])])
    return cells.reshape(n_layouts, net.filters, nr, n_over, stride)[..., :nc]


# Hidden 3's pre-activation of the plain images and of every overlay's change, as one
# function with its backward pass written out. An overlay's change is the difference of
# its box of cells (with the overlay) and the plain image's cells there, times that box's
# Hidden 3 weights (cells outside the box cannot change, so the box alone is exact).
# Backward, every box's weight gradient is added into the plain images' weight gradient in
# place, and every box's cotangent into the plain cells' cotangent in place
# (``dynamic_update_slice``), instead of one padded full-size copy per box.

@functools.partial(jax.custom_vjp, nondiff_argnums=(4, 5))
def local_hidden3(pooled, cells, w3, b3, boxes, grid):
    """pooled [L, F, ph, pw]; cells: per group [L, F, nr, O, nc] (O windows); ``boxes``:
    per group, per window, (r0, r1, c0, c1, dr, dc): the box of pooled cells the overlay
    changes, and where it starts inside the window. -> (base [L, h3], per group the
    changes [L, O, h3])."""
    return _local_hidden3_fwd(pooled, cells, w3, b3, boxes, grid)[0]


def _box_weights(w3, box, grid):
    r0, r1, c0, c1 = box[:4]
    w3v = w3.reshape(-1, *grid, w3.shape[-1])                              # [F, ph, pw, h3]
    return w3v[:, r0:r1, c0:c1].reshape(-1, w3.shape[-1])                  # [X, h3]


MATERIALIZE_DIFFS_FROM = 64     # layouts; see _box_diffs


def _box_diffs(pooled, c, group):
    """Each box's cells with the overlay minus without: per box [L, X].

    For many layouts (the evaluation's 250) the differences are computed as [L, F, rows,
    columns] and flattened after ``_materialize``: XLA:CPU fuses the flattening into the
    subtraction otherwise, and its loop over the flat [L, X] output (a short run of
    columns per row) is some 4x slower. For a training batch's 10 layouts the loop costs
    more than it saves (both measured)."""
    diffs = [c[:, :, dr:dr + r1 - r0, o, dc:dc + c1 - c0] - pooled[:, :, r0:r1, c0:c1]
             for o, (r0, r1, c0, c1, dr, dc) in enumerate(group)]
    if pooled.shape[0] >= MATERIALIZE_DIFFS_FROM:
        diffs = _materialize(diffs)
    return [d.reshape(pooled.shape[0], -1) for d in diffs]


def _local_hidden3_fwd(pooled, cells, w3, b3, boxes, grid):
    base = pooled.reshape(pooled.shape[0], -1) @ w3 + b3
    outs, res = [], []
    for c, group in zip(cells, boxes):
        diff = _box_diffs(pooled, c, group)                                # O x [L, X]
        # one 2-D matmul per box: XLA:CPU runs these faster than one batched einsum
        outs.append(jnp.stack([d @ _box_weights(w3, box, grid)
                               for d, box in zip(diff, group)], axis=1))   # [L, O, h3]
        res.append(diff)
    return (base, tuple(outs)), (pooled, w3, tuple(res), tuple(c.shape for c in cells))


def _local_hidden3_bwd(boxes, grid, res, cts):
    pooled, w3, diffs, shapes = res
    ct_base, ct_outs = cts
    n_layouts, n_filters = pooled.shape[:2]
    flat = pooled.reshape(n_layouts, -1)
    d_pooled = (ct_base @ w3.T).reshape(pooled.shape)
    dw = (flat.T @ ct_base).reshape(n_filters, *grid, -1)                 # [F, ph, pw, h3]
    d_cells = []
    for diff, ct, group, shape in zip(diffs, ct_outs, boxes, shapes):
        nr, nc = shape[2], shape[4]
        per_window = []
        for o, box in enumerate(group):
            r0, r1, c0, c1, dr, dc = box
            gw = (diff[o].T @ ct[:, o]).reshape(n_filters, r1 - r0, c1 - c0, -1)
            at = (0, r0, c0, 0)
            dw = jax.lax.dynamic_update_slice(dw, jax.lax.dynamic_slice(dw, at, gw.shape) + gw,
                                              at)
            dd = (ct[:, o] @ _box_weights(w3, box, grid).T).reshape(
                n_layouts, n_filters, r1 - r0, c1 - c0)
            at = (0, 0, r0, c0)
            d_pooled = jax.lax.dynamic_update_slice(
                d_pooled, jax.lax.dynamic_slice(d_pooled, at, dd.shape) - dd, at)
            per_window.append(jnp.pad(dd, [(0, 0), (0, 0), (dr, nr - dr - (r1 - r0)),
                                           (dc, nc - dc - (c1 - c0))]))
        d_cells.append(jnp.stack(per_window, axis=3))                      # [L, F, nr, O, nc]
    return d_pooled, tuple(d_cells), dw.reshape(w3.shape), ct_base.sum(axis=0)


local_hidden3.defvjp(_local_hidden3_fwd, _local_hidden3_bwd)


def encode_variants(params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
                    path: str = "local", pairs: bool = False):
    """Hidden 3 pre-activations of every frame of each layout: [L, 2 (line), 12 (hand),
    hidden3], and with ``pairs`` those of the two-hand frames too: [L, len(PAIRS),
    hidden3] (line on, own and puppet hand, ``PAIRS``), else None. ``variants`` encodes
    the frames in full; ``local`` encodes the plain ball image once and adds, for the
    line and each hand (and each pair of hands whose boxes overlap), the change on the
    few pooled cells whose receptive field the overlay touches (convolution and pooling
    are local, Hidden 3 is linear before its activation: exact up to rounding)."""
    if path == "variants":
        frames = variants(scene, balls)
        table = encode(params, net, frames.reshape(-1, *balls.shape[1:]), fast=True)
        table = table.reshape(*frames.shape[:3], -1)
        if not pairs:
            return table, None
        two = jnp.stack([jnp.minimum(balls + scene.line + scene.hands[h] + scene.hands[q],
                                     1.0) for h, q in PAIRS], axis=1)    # [L, P, H, W]
        pair = encode(params, net, two.reshape(-1, *balls.shape[1:]), fast=True)
        return table, pair.reshape(balls.shape[0], len(PAIRS), -1)
    line_box, hand_boxes, joint = variant_boxes(net)
    hands, nr, nc, hand_starts = _hand_windows(net)
    pooled = _fast_pooled(params, net, balls)                              # [L, F, ph, pw]
    # the groups of windows: the hands (one window size, each hand's own box inside its
    # window), the line, each joint (line, hand) box, and the overlapping pairs of hands
    groups = []
    if hands:
        groups.append(([scene.hands[h] for h in hands], hand_starts, nr, nc,
                       tuple((*hand_boxes[h], hand_boxes[h][0] - r, hand_boxes[h][2] - c)
                             for h, (r, c) in zip(hands, hand_starts))))
    overlays = ([(scene.line, line_box)] if line_box is not None else []) + [
        (jnp.minimum(scene.line + scene.hands[h], 1.0), box) for h, box in joint]
    for overlay, (r0, r1, c0, c1) in overlays:
        groups.append(([overlay], ((r0, c0),), r1 - r0, c1 - c0, ((r0, r1, c0, c1, 0, 0),)))
    pair_plan = _pair_plan(net.kernel, net.pool) if pairs else ()
    if pair_plan:
        boxes = [box for _, box, _ in pair_plan]
        pr, pc, starts = _windows(boxes, net.pooled_shape())
        ovs = [jnp.minimum(scene.hands[PAIRS[i][0]] + scene.hands[PAIRS[i][1]]
                           + (scene.line if with_line else 0.0), 1.0)
               for i, _, with_line in pair_plan]
        groups.append((ovs, starts, pr, pc, tuple((*b, b[0] - r, b[2] - c)
                                                  for b, (r, c) in zip(boxes, starts))))
    cells = tuple(_overlay_cells(params, net, balls, ovs, st, rows, cols)
                  for ovs, st, rows, cols, _ in groups)
    base, changes = local_hidden3(pooled, cells, params["hidden3"]["w"],
                                  params["hidden3"]["b"], tuple(g[4] for g in groups),
                                  net.pooled_shape())
    changes = list(changes)
    d_pairs = changes.pop() if pair_plan else None
    zero = jnp.zeros_like(base)
    d_hand = [zero] * N_HANDS
    if hands:
        d = changes.pop(0)
        for i, h in enumerate(hands):
            d_hand[h] = d[:, i]
    off = base[:, None] + jnp.stack(d_hand, axis=1)                        # [L, 12, h3]
    d_line = changes.pop(0)[:, 0] if line_box is not None else zero
    on = off + d_line[:, None]
    for (h, _), d in zip(joint, changes):  # overlapping line and hand: the union's change
        on = on.at[:, h].set(base + d[:, 0])
    table = jnp.stack([off, on], axis=1)
    if not pairs:
        return table, None
    # a pair of disjoint boxes changes each box as its hand alone does
    none = on[:, render.NO_HAND]
    pair = [on[:, h] + on[:, q] - none for h, q in PAIRS]
    for j, (i, _, with_line) in enumerate(pair_plan):
        pair[i] = base + d_pairs[:, j] + (0.0 if with_line else d_line)
    return table, jnp.stack(pair, axis=1)                                  # [L, P, h3]


# The fast paths' recurrence. Hidden 3 is a function of the frame alone, so its
# contribution to Hidden 4, act3(pre3) @ W4[:hidden3], is one matmul over the table of
# frames (G), and a step only gathers its row. The scan carries the closed loop; its
# backward pass is written out so that each step does one matmul (the cotangent through
# the recurrence) and every weight gradient is one matmul over all steps afterwards,
# instead of fifteen small accumulations. The Number and Gesture outputs are computed
# from all steps' Hidden 4 at once, outside the scan.

class Hands(NamedTuple):
    """Which hands each step's image shows (design.md "Skills"): the network's own, and the
    puppet's in addition. [B] and [15, B]; 11 = none."""
    closed: jax.Array    # [B] bool: the own hand is that of the posture nearest the last
                         # gesture output (else ``given``)
    given: jax.Array     # [15, B] int32 the own hand when not closed (teacher forcing)
    puppet: jax.Array    # [15, B] int32 the puppet's hand


def hands_of(tg: Targets, feedback: str = "closed") -> Hands:
    """The hands of a batch's steps. Closed (evaluation always): the own hand follows the
    network's own gestures. Teacher (training's ``feedback = "teacher"``): at step t it is
    the hand of step t-1's *target* posture (none at t = 0, nor at base), as a pipeline
    that pre-renders the sequences would, so every step's frame is known before the
    scan."""
    if feedback not in FEEDBACKS:
        raise ValueError(f"unknown feedback {feedback!r}; known: {FEEDBACKS}")
    batch = tg.gesture.shape[0]
    if feedback == "teacher":
        given = jnp.concatenate([jnp.full((batch, 1), render.NO_HAND, jnp.int32),
                                 tg.gesture[:, :-1].astype(jnp.int32)], axis=1).T
    else:
        given = jnp.full((N_STEPS, batch), render.NO_HAND, jnp.int32)
    return Hands(jnp.full((batch,), feedback == "closed"), given, tg.puppet_hand.T)


def _frame_rows(row0, pair0, own, puppet):
    """The row of the frame table for own hand ``own`` and puppet hand ``puppet`` [B]:
    a single-hand frame's (``row0`` + the hand shown), or, both hands drawn, the pair's
    (``pair0`` + its index in ``PAIRS``). Without a pair table (``pair0`` None) both
    hands never show."""
    single = row0 + jnp.where(puppet == render.NO_HAND, own, puppet)
    if pair0 is None:
        return single
    both = (own != render.NO_HAND) & (puppet != render.NO_HAND)
    return jnp.where(both, pair0 + jnp.asarray(PAIR_INDEX)[own, puppet], single)


@functools.partial(jax.custom_vjp, nondiff_argnums=(9,))
def closed_loop(G, c, U, wg, bg, gestures, row0, pair0, hands: Hands, activation: str):
    """Hidden 4 [15, B, h4] and the own hand in each step's image [15, B].

    G [R, h4]: each frame's input to Hidden 4 (a row per (layout, line, hand), then per
    (layout, pair of hands)); c [B, h4]: the triggers' input plus the bias; U: the context
    weights; the step's frame is the row of its own and puppet hands (``_frame_rows``)."""
    return _closed_loop_fwd(G, c, U, wg, bg, gestures, row0, pair0, hands, activation)[0]


def _scan_loop(G, c, U, wg, bg, gestures, row0, pair0, hands: Hands, act, emit):
    """The closed loop's 15 steps; each step outputs ``emit(h, own, rows, seen)``: its
    Hidden 4, its own hand, its frame's row, and the posture nearest its gesture output
    (the next own hand)."""
    def step(carry, xs):
        h, seen = carry                      # seen: nearest posture of the last gesture
        given, puppet = xs
        own = jnp.where(hands.closed, seen, given)
        rows = _frame_rows(row0, pair0, own, puppet)
        h = act(G[rows] + c + h @ U)
        seen = nearest_posture(jax.nn.sigmoid(h @ wg + bg), gestures).astype(jnp.int32)
        return (h, seen), emit(h, own, rows, seen)

    h0 = jnp.zeros(c.shape, c.dtype)
    seen0 = jnp.full(row0.shape, render.NO_HAND, jnp.int32)               # nothing at t = 0
    return jax.lax.scan(step, (h0, seen0), (hands.given, hands.puppet))[1]


def _closed_loop_fwd(G, c, U, wg, bg, gestures, row0, pair0, hands, activation):
    hs, own, rows = _scan_loop(G, c, U, wg, bg, gestures, row0, pair0, hands,
                               ACTIVATION_FNS[activation],
                               lambda h, own, rows, seen: (h, own, rows))
    return (hs, own), (G, U, hs, rows)


def _closed_loop_bwd(activation, res, cts):
    G, U, hs, rows = res
    d_hs = cts[0]
    slope = _act_grad(activation, hs)

    def back(dh, xs):
        d_out, s = xs
        dz = (d_out + dh) * s
        return dz @ U.T, dz

    _, dz = jax.lax.scan(back, jnp.zeros_like(hs[0]), (d_hs, slope), reverse=True)
    prev = jnp.concatenate([jnp.zeros_like(hs[:1]), hs[:-1]])            # h_{t-1}
    n = hs.shape[-1]
    dU = prev.reshape(-1, n).T @ dz.reshape(-1, n)
    dG = jnp.zeros_like(G).at[rows.reshape(-1)].add(dz.reshape(-1, n))
    return dG, dz.sum(axis=0), dU, None, None, None, None, None, None


closed_loop.defvjp(_closed_loop_fwd, _closed_loop_bwd)


def unroll(params: Params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
           seqs: Sequences, *, path: str = "local", feedback: str = "closed") -> Outputs:
    """Run the 15 steps for every sequence. ``balls`` [L, H, W]: the layouts' ball images.

    ``path``: "local" or "variants" encode each layout's frames once, outside the scan
    (``encode_variants``); "plain" composes and encodes every step's image inside it.
    ``feedback``: the own hand is that of the posture nearest the last gesture output
    ("closed", always in evaluation) or of the last step's target ("teacher")."""
    if path not in PATHS:
        raise ValueError(f"unknown path {path!r}; known: {PATHS}")
    tg = seqs.targets
    hands = hands_of(tg, feedback)
    batch = seqs.layout.shape[0]
    if path != "plain":
        # teacher forcing gives a puppet sequence its own target hand, always none there
        return _fast_unroll(params, net, scene, balls, seqs, path, hands,
                            pairs=feedback == "closed")

    def step(carry, xs):
        h4, seen = carry                     # seen: nearest posture of the last gesture
        given, puppet = xs
        own = jnp.where(hands.closed, seen, given)
        frames = render.compose(scene, balls[seqs.layout], tg.visual[:, None, None], own,
                                puppet)
        h4, logits, gesture = _elman_step(params, net, h4, encode(params, net, frames),
                                          tg.trigger)
        seen = nearest_posture(jax.lax.stop_gradient(gesture), scene.gestures)
        return (h4, seen.astype(jnp.int32)), (logits, gesture, own)

    h0 = jnp.zeros((batch, net.hidden4), params["hidden4"]["b"].dtype)
    seen0 = jnp.full((batch,), render.NO_HAND, jnp.int32)                  # nothing at t = 0
    _, (logits, gesture, own) = jax.lax.scan(step, (h0, seen0), (hands.given, hands.puppet))
    swap = lambda a: jnp.swapaxes(a, 0, 1)
    return Outputs(swap(logits), swap(gesture), swap(own))


def _loop_inputs(params, net, scene, balls, seqs, path, pairs: bool):
    """The fast paths' frame table and per-sequence inputs of the closed loop: (G [L*24
    (+ L*P), h4], c [B, h4], row0 [B], pair0 [B] or None). ``pairs``: the two-hand frames
    too (a closed loop's puppet sequences may show both hands)."""
    tg = seqs.targets
    n_layouts, h3 = balls.shape[0], net.hidden3
    table, pair = encode_variants(params, net, scene, balls, path, pairs)
    pre3 = table.reshape(n_layouts * N_VARIANTS, h3)
    if pairs:
        pre3 = jnp.concatenate([pre3, pair.reshape(-1, h3)])
    a3 = activate(net.hidden3_activation, pre3)
    w4 = params["hidden4"]["w"]
    G = a3 @ w4[:h3]                                                       # [rows, h4]
    c = tg.trigger @ w4[h3:] + params["hidden4"]["b"]                      # [B, h4]
    row0 = seqs.layout * N_VARIANTS + tg.visual.astype(jnp.int32) * N_HANDS
    pair0 = n_layouts * N_VARIANTS + seqs.layout * len(PAIRS) if pairs else None
    return G, c, row0, pair0


def _fast_unroll(params, net, scene, balls, seqs, path, hands: Hands, pairs: bool):
    G, c, row0, pair0 = _loop_inputs(params, net, scene, balls, seqs, path, pairs)
    g = params["gesture"]
    loop = by_activation(net.hidden4_activation,
                         lambda a: lambda *args: closed_loop(*args, a))
    hs, own = loop(G, c, params["hidden4"]["u"], g["w"], g["b"], scene.gestures, row0,
                   pair0, hands)
    hs = jnp.swapaxes(hs, 0, 1)                                            # [B, 15, h4]
    logits = hs @ params["number"]["w"] + params["number"]["b"]
    gesture = jax.nn.sigmoid(hs @ g["w"] + g["b"])
    return Outputs(logits, gesture, own.T)


def decisions(params: Params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
              seqs: Sequences) -> tuple[jax.Array, jax.Array]:
    """What the network says and where it points at each step, for evaluation (no
    gradients): (argmax number word [B, 15], posture nearest the gesture output [B, 15]).

    The local path's closed loop, keeping only these two per step: the loop already
    finds the nearest posture (it draws that hand next), and no [15, B, h4] history is
    stored."""
    tg = seqs.targets
    G, c, row0, pair0 = _loop_inputs(params, net, scene, balls, seqs, "local", pairs=True)
    g, nw = params["gesture"], params["number"]
    act = by_activation(net.hidden4_activation, lambda a: ACTIVATION_FNS[a])

    def emit(h, own, rows, seen):
        return jnp.argmax(h @ nw["w"] + nw["b"], axis=-1).astype(jnp.int32), seen
    said, pointed = _scan_loop(G, c, params["hidden4"]["u"], g["w"], g["b"], scene.gestures,
                               row0, pair0, hands_of(tg), act, emit)
    return said.T, pointed.T
