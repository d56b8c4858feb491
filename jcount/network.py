"""The network (paper, "Network architecture", Fig. 1b; SPEC section 4).

Per time step: image -> Conv (filters x kernel x kernel, valid) -> activation -> max pool
-> Hidden 3 (dense) -> Elman Hidden 4 (input [Hidden 3, trigger] plus its own previous
activation) -> Number output (11, softmax) and Gesture output (7, sigmoid).

Parameters are a dict named after the paper's layers. The 15 steps are one ``lax.scan``;
the gesture loop is closed: the image at step t shows the hand of the posture nearest to
the gesture output at step t-1 (a discrete choice, no gradient), or the puppet's hand.

Two ways to get Hidden 3's input, equal up to rounding:
- plain: compose and encode every step's image inside the scan (B x 15 encodings);
- fast: a layout's frame at any step is one of 24 variants (trigger line off/on x 12 hand
  states), so encode each of the batch's 10 layouts x 24 variants once, outside the scan,
  and let each step gather the pre-activation it needs (240 encodings).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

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
    x = images[..., None]                                                  # [N, H, W, 1]
    conv = jax.lax.conv_general_dilated(
        x, params["conv"]["w"], (1, 1), "VALID",
        dimension_numbers=("NHWC", "HWIO", "NHWC")) + params["conv"]["b"]
    a = ACTIVATION_FNS[net.conv_activation](conv)                          # [N, 38, 132, F]
    p = net.pool
    ph, pw = net.pooled_shape()
    # Max pooling as a reshape and a max: its gradient is far cheaper on XLA:CPU than
    # reduce_window's select-and-scatter.
    a = a[:, :ph * p, :pw * p].reshape(a.shape[0], ph, p, pw, p, net.filters)
    pooled = a.max(axis=(2, 4))                                            # [N, 19, 66, F]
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


def unroll(params: Params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
           seqs: Sequences, *, fast: bool = True) -> Outputs:
    """Run the 15 steps for every sequence. ``balls`` [L, H, W]: the layouts' ball images.

    ``fast`` encodes each layout's 24 variants once; otherwise every step's image is
    composed and encoded inside the scan (the plain path)."""
    tg = seqs.targets
    batch = seqs.layout.shape[0]
    visual = tg.visual.astype(jnp.int32)                                   # [B]
    if fast:
        n_layouts = balls.shape[0]
        table = encode(params, net, variants(scene, balls).reshape(-1, *balls.shape[1:]))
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

