"""The network (paper, "Network architecture", Fig. 1b; decisions.md "The network").

Per time step: image -> Conv (filters x kernel x kernel, valid) -> activation -> max pool
-> Hidden 3 (dense) -> Elman Hidden 4 (input [Hidden 3, trigger] plus its own previous
activation) -> Number output (11, softmax) and Gesture output (7, sigmoid).

Parameters are a dict named after the paper's layers. The 15 steps are one ``lax.scan``;
the gesture loop is closed: the image at step t shows the hand of the posture nearest to
the gesture output at step t-1 (a discrete choice, no gradient), or the puppet's hand.

This module is the model as a researcher would write it, every step's image composed and
encoded inside the scan, with autodiff for the gradients. The fast encodings, equal to
it up to rounding, are in ``model.encoders`` (behind ``encoders.unroll``'s
``encoder=``); sweeps' padded widths in ``model.padding``; the losses in
``engine.learning``.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jcount.config import INIT_ONLY, NetworkConfig
from jcount.config.checks import ACTIVATIONS, FEEDBACKS
from jcount.scene.skills import N_STEPS, MAX_WORD, Targets, nearest_posture
from jcount.scene import postures, render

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
    """``net`` with the default activations: what its parameters' shapes (and their
    initialisation) depend on."""
    return dataclasses.replace(net, **{f.name: f.default for f in dataclasses.fields(net)
                                       if f.name.endswith("_activation")})


def computed(net: NetworkConfig) -> NetworkConfig:
    """``net`` without what only its initialisation reads: what a compiled program of it
    depends on."""
    return dataclasses.replace(net, **INIT_ONLY)


def with_activations(net: NetworkConfig, codes: jax.Array) -> NetworkConfig:
    """``net`` whose three activations are the traced indices ``codes`` [3] (conv,
    Hidden 3, Hidden 4). Only for use inside a trace."""
    return dataclasses.replace(net, conv_activation=codes[0], hidden3_activation=codes[1],
                               hidden4_activation=codes[2])


def _glorot(key: jax.Array, shape: tuple[int, ...], fan_in: int, fan_out: int) -> jax.Array:
    limit = jnp.sqrt(6.0 / (fan_in + fan_out))
    return jax.random.uniform(key, shape, jnp.float32, -limit, limit)


def init_params(key: jax.Array, net: NetworkConfig) -> Params:
    """Glorot-uniform weights from ``key``, Hidden 4's two trigger rows times
    ``net.trigger_init_scale``; zero biases but the conv layer's, which start at
    ``net.conv_bias_init`` (decisions.md "The network")."""
    k = net.kernel
    flat = net.flat_size()
    keys = dict(zip(("conv", "hidden3", "hidden4", "context", "number", "gesture"),
                    jax.random.split(key, 6)))
    z = lambda n: jnp.zeros((n,), jnp.float32)
    return {
        "conv": {"w": _glorot(keys["conv"], (k, k, 1, net.filters), k * k, k * k * net.filters),
                 "b": jnp.full((net.filters,), net.conv_bias_init, jnp.float32)},
        "hidden3": {"w": _glorot(keys["hidden3"], (flat, net.hidden3), flat, net.hidden3),
                    "b": z(net.hidden3)},
        "hidden4": {"w": _glorot(keys["hidden4"], (net.hidden3 + N_TRIGGERS, net.hidden4),
                                 net.hidden3 + N_TRIGGERS, net.hidden4)
                    .at[net.hidden3:].multiply(net.trigger_init_scale),
                    "u": _glorot(keys["context"], (net.hidden4, net.hidden4),
                                 net.hidden4, net.hidden4),
                    "b": z(net.hidden4)},
        "number": {"w": _glorot(keys["number"], (net.hidden4, N_WORDS), net.hidden4, N_WORDS),
                   "b": z(N_WORDS)},
        "gesture": {"w": _glorot(keys["gesture"], (net.hidden4, N_JOINTS), net.hidden4,
                                 N_JOINTS),
                    "b": z(N_JOINTS)},
    }


def pooled_features(params, net: NetworkConfig, images: jax.Array) -> jax.Array:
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


def encode(params: Params, net: NetworkConfig, images: jax.Array) -> jax.Array:
    """Hidden 3's pre-activation of images [N, H, W] -> [N, hidden3]."""
    return hidden3_input(params, pooled_features(params, net, images))


def hidden3_input(params: Params, pooled: jax.Array) -> jax.Array:
    """Hidden 3's pre-activation of pooled maps [N, F, 19, 66] -> [N, hidden3]."""
    flat = pooled.reshape(pooled.shape[0], -1)                             # [N, 8778]
    return flat @ params["hidden3"]["w"] + params["hidden3"]["b"]


class Sequences(NamedTuple):
    """A batch of sequences: which layout each shows, and what its skill asks."""
    layout: jax.Array    # [B] int32 index into the batch's layouts
    targets: Targets     # per-sequence triggers and per-step targets


class Outputs(NamedTuple):
    """Per-step outputs of a batch [B, 15, ...]."""
    logits: jax.Array    # [B, 15, 11] number-word logits
    gesture: jax.Array   # [B, 15, 7] gesture output (sigmoid)
    hand: jax.Array      # [B, 15] int32 the hand drawn in each step's image (11 = none)


def trigger_input(net: NetworkConfig, trigger: jax.Array) -> jax.Array:
    """The two trigger units' input to Hidden 4: ``Targets.trigger`` (1 on, 0 off) times
    ``net.trigger_value`` (the on-value; at 1.0 the targets' own array, untouched)."""
    if isinstance(net.trigger_value, float) and net.trigger_value == 1.0:
        return trigger
    return trigger * jnp.asarray(net.trigger_value, trigger.dtype)


# The recurrent cell and its two heads, defined once: the plain path below and the fast
# paths' frame-table loop (``encoders.loop``) both call them. The fast paths' backward
# pass (``encoders.loop.closed_loop``) is written out for this cell; a path that steps
# another cell would take autodiff's.

def elman_cell(act, x_in, h, u):
    """Hidden 4, an Elman layer (paper Fig. 1b): ``act``(``x_in`` + h @ u), where
    ``x_in`` is the step's input to Hidden 4 (Hidden 3's and the triggers' weighted
    sums, the bias included) and ``h`` the context, Hidden 4's last state."""
    return act(x_in + h @ u)


def number_logits(number: Params, h: jax.Array) -> jax.Array:
    """The Number layer's logits (its softmax is the loss's) of Hidden 4 ``h`` [..., h4]."""
    return h @ number["w"] + number["b"]


def gesture_output(gesture: Params, h: jax.Array) -> jax.Array:
    """The Gesture layer's output (sigmoid) of Hidden 4 ``h`` [..., h4]."""
    return jax.nn.sigmoid(h @ gesture["w"] + gesture["b"])


def _elman_step(params: Params, net: NetworkConfig, h4, pre3, trigger):
    h3 = activate(net.hidden3_activation, pre3)
    x = jnp.concatenate([h3, trigger], axis=-1)
    h4 = elman_cell(lambda z: activate(net.hidden4_activation, z),
                    x @ params["hidden4"]["w"] + params["hidden4"]["b"], h4,
                    params["hidden4"]["u"])
    return h4, number_logits(params["number"], h4), gesture_output(params["gesture"], h4)


class Hands(NamedTuple):
    """Which hands each step's image shows (decisions.md "Skills"): the network's own, and the
    puppet's in addition. [B] and [15, B]; 11 = none."""
    closed: jax.Array    # [B] bool: the own hand is that of the posture nearest the last
                         # gesture output (else ``given``)
    given: jax.Array     # [15, B] int32 the own hand when not closed (teacher forcing)
    puppet: jax.Array    # [15, B] int32 the puppet's hand


def hands_of(tg: Targets, feedback: str = "closed", closed: jax.Array | None = None
             ) -> Hands:
    """The hands of a batch's steps. Closed (evaluation always): the own hand follows the
    network's own gestures. Teacher (training's ``feedback = "teacher"``): at step t it is
    the hand of step t-1's *target* posture (none at t = 0, nor at base), as a pipeline
    that pre-renders the sequences would, so every step's frame is known before the
    scan. Mix (scheduled sampling): ``closed`` [B] bool says which sequences are closed
    loop; the others are teacher-forced."""
    if feedback not in FEEDBACKS:
        raise ValueError(f"unknown feedback {feedback!r}; known: {FEEDBACKS}")
    if (feedback == "mix") != (closed is not None):
        raise ValueError("feedback \"mix\" needs the closed sequences (``closed``), and "
                         "only it takes them")
    batch = tg.gesture.shape[0]
    if feedback == "closed":
        given = jnp.full((N_STEPS, batch), render.NO_HAND, jnp.int32)
    else:
        given = jnp.concatenate([jnp.full((batch, 1), render.NO_HAND, jnp.int32),
                                 tg.gesture[:, :-1].astype(jnp.int32)], axis=1).T
    if closed is None:
        closed = jnp.full((batch,), feedback == "closed")
    return Hands(closed, given, tg.puppet_hand.T)


def gesture_loop(advance, h0, hands: Hands, gestures, emit):
    """The closed gesture loop's 15 steps. At step t the image shows the own hand (where
    the loop is closed, that of the posture nearest the gesture output at t-1, none at
    t = 0; else the given one) and the puppet's. ``advance(h, own, puppet)`` -> (Hidden
    4, gesture output, extra): one step from the frame of those hands. Each step outputs
    ``emit(h, own, extra, seen)``; ``seen``, the posture nearest its gesture output, is
    the next step's own hand (a discrete choice: no gradient flows through it)."""
    def step(carry, xs):
        h, seen = carry
        given, puppet = xs
        own = jnp.where(hands.closed, seen, given)
        h, gesture, extra = advance(h, own, puppet)
        seen = nearest_posture(jax.lax.stop_gradient(gesture), gestures).astype(jnp.int32)
        return (h, seen), emit(h, own, extra, seen)

    seen0 = jnp.full(hands.closed.shape, render.NO_HAND, jnp.int32)       # nothing at t = 0
    return jax.lax.scan(step, (h0, seen0), (hands.given, hands.puppet))[1]


def unroll(params: Params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
           seqs: Sequences, *, feedback: str = "closed",
           closed: jax.Array | None = None) -> Outputs:
    """Run the 15 steps for every sequence, composing and encoding every step's image
    (the reference every fast encoder is tested against, ``model.encoders``).
    ``balls`` [L, H, W]: the layouts' ball images. ``feedback``: the own hand is that of
    the posture nearest the last gesture output ("closed", always in evaluation) or of
    the last step's target ("teacher"), or by sequence (``closed``, "mix")."""
    tg = seqs.targets
    hands = hands_of(tg, feedback, closed)

    def advance(h4, own, puppet):
        frames = render.compose(scene, balls[seqs.layout], tg.visual[:, None, None], own,
                                puppet)
        h4, logits, gesture = _elman_step(params, net, h4, encode(params, net, frames),
                                          trigger_input(net, tg.trigger))
        return h4, gesture, (logits, gesture)

    h0 = jnp.zeros((seqs.layout.shape[0], net.hidden4), params["hidden4"]["b"].dtype)
    logits, gesture, own = gesture_loop(advance, h0, hands, scene.gestures,
                                        lambda h, own, extra, seen: (*extra, own))
    swap = lambda a: jnp.swapaxes(a, 0, 1)
    return Outputs(swap(logits), swap(gesture), swap(own))
