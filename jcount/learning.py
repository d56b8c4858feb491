"""Learning (paper, "Pre-training sessions"; design.md "Learning"): losses, the stage's
trainable mask and the optimizers (SGD, Adam) written by hand.

Per sequence, the number loss is the cross-entropy summed over the 15 steps and the
gesture loss the squared error summed over steps and the 7 joints; a batch sums (or
averages, ``Config.reduction``) them. The update is
``params -= eta_num * grad(L_num) + eta_gest * grad(L_gest)`` on the stage's trainable
layers; backpropagation runs through time through the Elman recurrence, and the hand
feedback is data, not a gradient path.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jcount import encoders, network
from jcount.encoders.conv import materialize
from jcount.config import NetworkConfig
from jcount.scene import render
from jcount.scene.layouts import Layouts
from jcount.skills import Targets, targets

# Gesture pre-training trains everything but the Number output layer (paper, Fig. 6).
NUMBER_LAYERS = ("number",)


class Batch(NamedTuple):
    """One training or test batch: 10 layouts, and the skill of each sub-batch."""
    layouts: Layouts      # columns [10, 11], keys [10, 2]
    skills: jax.Array     # [n_sub] int32 skill ids; sequences = n_sub x 10 layouts


class Losses(NamedTuple):
    number: jax.Array     # reduced over the batch
    gesture: jax.Array


def sequences(batch: Batch) -> network.Sequences:
    """The batch's sequences, sub-batch by sub-batch: [n_sub * 10]."""
    n_layouts = batch.layouts.columns.shape[0]
    n_sub = batch.skills.shape[0]
    layout = jnp.tile(jnp.arange(n_layouts, dtype=jnp.int32), n_sub)
    skill = jnp.repeat(batch.skills, n_layouts)
    return network.Sequences(layout, targets(batch.layouts.columns[layout], skill))


def ball_images(scene: render.Scene, layouts: Layouts) -> jax.Array:
    """[L, H, W] the noisy ball image of each layout (materialized: each hand's crop would
    otherwise draw its pixels' noise again, ``encoders.conv.materialize``)."""
    return materialize(
        jax.vmap(render.render_balls, (None, 0, 0))(scene, layouts.columns, layouts.keys))


def sequence_losses(out: network.Outputs, tg: Targets, scene: render.Scene):
    """Per-sequence (number CE, gesture SSE), each summed over steps: ([B], [B])."""
    logp = jax.nn.log_softmax(out.logits, axis=-1)                        # [B, 15, 11]
    ce = -jnp.take_along_axis(logp, tg.number[..., None], axis=-1)[..., 0]
    sse = jnp.sum((out.gesture - scene.gestures[tg.gesture]) ** 2, axis=-1)
    return ce.sum(axis=1), sse.sum(axis=1)


def losses(params, net: NetworkConfig, scene: render.Scene, batch: Batch,
           reduction: str = "sum", encoder: str = "local", feedback: str = "closed",
           closed: jax.Array | None = None, puppet_hand: jax.Array | None = None
           ) -> tuple[Losses, network.Outputs]:
    """The batch's reduced losses and outputs; ``closed`` [n_sub * 10]: a mix's closed-loop
    sequences (``network.hands_of``); ``puppet_hand`` [n_sub * 10, 15]: the puppet's
    hands in place of the correct puppet's (``puppet.training_hands``)."""
    seqs = sequences(batch)
    if puppet_hand is not None:
        seqs = seqs._replace(targets=seqs.targets._replace(puppet_hand=puppet_hand))
    out = encoders.unroll(params, net, scene, ball_images(scene, batch.layouts), seqs,
                          encoder=encoder, feedback=feedback, closed=closed)
    ce, sse = sequence_losses(out, seqs.targets, scene)
    reduce = jnp.sum if reduction == "sum" else jnp.mean
    return Losses(reduce(ce), reduce(sse)), out


# The optimizers (design.md "Learning"), written by hand. A state is a dict of parameter-
# shaped trees (and Adam's step count), empty for plain SGD; each stage starts from a
# fresh one.
# - sgd: params -= eta_num * g_num + eta_gest * g_gest (one backward pass of the rates'
#   weighted sum); with momentum mu, that step is the velocity v = mu * v + step.
# - adam: one Adam per loss, Keras' defaults and form (alpha_t = eta sqrt(1 - b2^t) /
#   (1 - b1^t), step m / (sqrt(v) + eps)): params -= eta_num * adam_num(g_num) + eta_gest *
#   adam_gest(g_gest), so each rate scales a step of its own loss's size, whatever the
#   other loss's gradient scale.
ADAM = (0.9, 0.999, 1e-7)   # Keras: beta_1, beta_2, epsilon


def init_opt_state(params, optimizer: str = "sgd", momentum: float = 0.0) -> dict:
    """A fresh optimizer state for one run's ``params`` (``jax.vmap`` it for many)."""
    zeros = lambda: jax.tree.map(jnp.zeros_like, params)
    if optimizer == "adam":
        return {"number": {"m": zeros(), "v": zeros()},
                "gesture": {"m": zeros(), "v": zeros()},
                "step": jnp.zeros((), jnp.int32)}
    if momentum:
        return {"velocity": zeros()}
    return {}


def _adam_direction(state: dict, g, t):
    """One Adam moment update of ``state`` ({"m", "v"}) by gradient ``g`` at step t (1, 2,
    ...): (the direction alpha_t / eta, the new state)."""
    b1, b2, eps = ADAM
    m = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, state["m"], g)
    v = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, state["v"], g)
    t = t.astype(jnp.float32)
    scale = jnp.sqrt(1 - b2 ** t) / (1 - b1 ** t)
    step = jax.tree.map(lambda m, v: scale * m / (jnp.sqrt(v) + eps), m, v)
    return step, {"m": m, "v": v}


def train_step(params, opt_state: dict, net: NetworkConfig, scene: render.Scene,
               batch: Batch, etas: jax.Array, *, train_number: bool = True,
               reduction: str = "sum", encoder: str = "local", grad_mask: dict | None = None,
               optimizer: str = "sgd", momentum: float = 0.0, feedback: str = "closed",
               closed: jax.Array | None = None, puppet_hand: jax.Array | None = None):
    """One update. ``etas`` = (eta_num, eta_gest), traced. Returns (params, opt_state,
    losses).

    With ``train_number`` False (gesture pre-training) only the gesture loss trains, and
    the Number output layer is not touched at all, so it stays bitwise unchanged (such a
    stage has no number rate: config checks eta_num = 0). ``grad_mask`` ({layer: {leaf:
    0/1}}, ``padding.width_mask``): a padded network's padding is not updated. ``closed``:
    a mix's closed-loop sequences (``feedback = "mix"``). ``puppet_hand``: an erring
    puppet's hands (``losses``)."""
    loss = lambda p: losses(p, net, scene, batch, reduction, encoder, feedback, closed,
                            puppet_hand)[0]
    if optimizer == "adam":
        t = opt_state["step"] + 1
        if train_number:
            ls, pull = jax.vjp(loss, params)
            one = jnp.ones((), ls.number.dtype)
            g_num, = pull(Losses(one, jnp.zeros_like(one)))
            g_ges, = pull(Losses(jnp.zeros_like(one), one))
            d_num, s_num = _adam_direction(opt_state["number"], g_num, t)
        else:
            def gesture(p):
                ls = loss(p)
                return ls.gesture, ls
            g_ges, ls = jax.grad(gesture, has_aux=True)(params)
            s_num = opt_state["number"]
        d_ges, s_ges = _adam_direction(opt_state["gesture"], g_ges, t)
        step = (jax.tree.map(lambda a, b: etas[0] * a + etas[1] * b, d_num, d_ges)
                if train_number else jax.tree.map(lambda b: etas[1] * b, d_ges))
        new_state = {"number": s_num, "gesture": s_ges, "step": t}
    else:
        def objective(p):
            ls = loss(p)
            total = etas[1] * ls.gesture
            return (total + etas[0] * ls.number if train_number else total), ls
        step, ls = jax.grad(objective, has_aux=True)(params)
        new_state = {}
        if momentum:
            step = jax.tree.map(lambda v, g: momentum * v + g, opt_state["velocity"], step)
            new_state = {"velocity": step}
    new = {}
    for layer, leaves in params.items():
        if not train_number and layer in NUMBER_LAYERS:
            new[layer] = leaves
        else:
            d = step[layer]
            if grad_mask is not None and layer in grad_mask:
                d = {k: v * grad_mask[layer][k] if k in grad_mask[layer] else v
                     for k, v in d.items()}
            new[layer] = jax.tree.map(lambda p, d: p - d, leaves, d)
    return new, new_state, ls


def sgd_step(params, net: NetworkConfig, scene: render.Scene, batch: Batch, etas: jax.Array,
             **kwargs):
    """One plain SGD update (``train_step`` with no state): (params, losses)."""
    new, _, ls = train_step(params, {}, net, scene, batch, etas, **kwargs)
    return new, ls
