"""The network (paper, "Network architecture", Fig. 1b; SPEC section 4).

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

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount.config import NetworkConfig
from jcount.scene import postures, render
from jcount.skills import MAX_WORD, Targets, nearest_posture

N_WORDS = MAX_WORD + 1          # number words 0..10
N_JOINTS = 7
N_HANDS = postures.N_POSTURES   # 11 pointing hands + none
N_VARIANTS = 2 * N_HANDS        # trigger line off/on x hand state
N_TRIGGERS = 2

Params = dict  # {"conv", "hidden3", "hidden4", "number", "gesture"} -> {"w", ("u"), "b"}

ACTIVATION_FNS = {"relu": jax.nn.relu, "tanh": jnp.tanh, "sigmoid": jax.nn.sigmoid}


def _glorot(key: jax.Array, shape: tuple[int, ...], fan_in: int, fan_out: int) -> jax.Array:
    limit = jnp.sqrt(6.0 / (fan_in + fan_out))
    return jax.random.uniform(key, shape, jnp.float32, -limit, limit)


def init_params(key: jax.Array, net: NetworkConfig) -> Params:
    """Glorot-uniform weights from ``key``, zero biases (SPEC section 4)."""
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


def encode(params: Params, net: NetworkConfig, images: jax.Array) -> jax.Array:
    """Hidden 3's pre-activation of images [N, H, W] -> [N, hidden3]."""
    pooled = _pooled(params, net, images)                                  # [N, 19, 66, F]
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
    h3 = ACTIVATION_FNS[net.hidden3_activation](pre3)
    x = jnp.concatenate([h3, trigger], axis=-1)
    h4 = ACTIVATION_FNS[net.hidden4_activation](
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


@functools.lru_cache(maxsize=None)
def variant_boxes(net: NetworkConfig):
    """Static plan of the local path: the pooled-cell box that the trigger line changes,
    the box each hand changes, and the (line, hand) pairs whose boxes overlap, for which
    the correction is computed jointly over the union box (so the sum stays exact)."""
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
    """conv -> activation -> max pool of images [N, h, w] -> [N, h', w', F]."""
    conv = jax.lax.conv_general_dilated(
        images[..., None], params["conv"]["w"], (1, 1), "VALID",
        dimension_numbers=("NHWC", "HWIO", "NHWC")) + params["conv"]["b"]
    a = ACTIVATION_FNS[net.conv_activation](conv)
    p = net.pool
    ph, pw = a.shape[1] // p, a.shape[2] // p
    # Max pooling as a reshape and a max: its gradient is far cheaper on XLA:CPU than
    # reduce_window's select-and-scatter.
    a = a[:, :ph * p, :pw * p].reshape(a.shape[0], ph, p, pw, p, a.shape[3])
    return a.max(axis=(2, 4))


def _correction(params, net, balls, overlay, box):
    """Hidden 3 pre-activation change [L, hidden3] when ``overlay`` [H, W] is added to the
    ball images [L, H, W] (then clipped), computed on the pooled cells of ``box`` alone."""
    r0, r1, c0, c1 = box
    k, p = net.kernel, net.pool
    y0, y1, x0, x1 = r0 * p, r1 * p + k - 1, c0 * p, c1 * p + k - 1
    crop = balls[:, y0:y1, x0:x1]
    with_overlay = jnp.minimum(crop + overlay[y0:y1, x0:x1], 1.0)
    diff = _pooled(params, net, with_overlay) - _pooled(params, net, crop)  # [L, nr, nc, F]
    ph, pw = net.pooled_shape()
    w3 = params["hidden3"]["w"].reshape(ph, pw, net.filters, -1)[r0:r1, c0:c1]
    return diff.reshape(diff.shape[0], -1) @ w3.reshape(-1, w3.shape[-1])


def encode_variants(params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
                    path: str = "local") -> jax.Array:
    """Hidden 3 pre-activations of every frame of each layout: [L, 2 (line), 12 (hand),
    hidden3]. ``variants`` encodes the 24 frames in full; ``local`` encodes the plain ball
    image once and adds, for the line and each hand, the change on the few pooled cells
    whose receptive field the overlay touches (convolution and pooling are local, Hidden
    3 is linear before its activation: exact up to rounding)."""
    if path == "variants":
        frames = variants(scene, balls)
        table = encode(params, net, frames.reshape(-1, *balls.shape[1:]))
        return table.reshape(*frames.shape[:3], -1)
    line_box, hand_boxes, joint = variant_boxes(net)
    base = encode(params, net, balls)                                      # [L, hidden3]
    zero = jnp.zeros_like(base)
    d_line = (_correction(params, net, balls, scene.line, line_box)
              if line_box is not None else zero)
    d_hand = jnp.stack([_correction(params, net, balls, scene.hands[h], box)
                        if box is not None else zero for h, box in enumerate(hand_boxes)],
                       axis=1)                                             # [L, 12, h3]
    off = base[:, None] + d_hand
    on = off + d_line[:, None]
    for h, box in joint:  # overlapping line and hand: one correction over the union
        both = jnp.minimum(scene.line + scene.hands[h], 1.0)
        on = on.at[:, h].set(base + _correction(params, net, balls, both, box))
    return jnp.stack([off, on], axis=1)


def unroll(params: Params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
           seqs: Sequences, *, path: str = "local") -> Outputs:
    """Run the 15 steps for every sequence. ``balls`` [L, H, W]: the layouts' ball images.

    ``path``: "local" or "variants" encode each layout's 24 frames once, outside the scan
    (``encode_variants``); "plain" composes and encodes every step's image inside it."""
    if path not in PATHS:
        raise ValueError(f"unknown path {path!r}; known: {PATHS}")
    tg = seqs.targets
    batch = seqs.layout.shape[0]
    visual = tg.visual.astype(jnp.int32)                                   # [B]
    if path != "plain":
        n_layouts = balls.shape[0]
        table = encode_variants(params, net, scene, balls, path)
        table = table.reshape(n_layouts * N_VARIANTS, -1)                  # [L*24, hidden3]
        row0 = seqs.layout * N_VARIANTS + visual * N_HANDS                 # [B]

        def pre3_of(hand):
            return table[row0 + hand]
    else:
        def pre3_of(hand):
            frames = render.compose(scene, balls[seqs.layout], tg.visual[:, None, None],
                                    hand)
            return encode(params, net, frames)

    own = tg.own_hand

    def step(carry, xs):
        h4, seen = carry                     # seen: nearest posture of the last gesture
        puppet_hand = xs
        hand = jnp.where(own, seen, puppet_hand)
        h4, logits, gesture = _elman_step(params, net, h4, pre3_of(hand), tg.trigger)
        seen = nearest_posture(jax.lax.stop_gradient(gesture), scene.gestures)
        return (h4, seen.astype(jnp.int32)), (logits, gesture, hand)

    h0 = jnp.zeros((batch, net.hidden4), params["hidden4"]["b"].dtype)
    seen0 = jnp.full((batch,), render.NO_HAND, jnp.int32)                  # nothing at t = 0
    _, (logits, gesture, hand) = jax.lax.scan(step, (h0, seen0), tg.puppet_hand.T)
    swap = lambda a: jnp.swapaxes(a, 0, 1)
    return Outputs(swap(logits), swap(gesture), swap(hand))

