"""Learning (paper, "Pre-training sessions"; decisions.md "Learning"): losses, the stage's
trainable mask and one update (grads, the optimizer's step, the mask; the optimizers are
``engine.optim``'s).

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

from jcount.config import NetworkConfig
from jcount.engine import optim
from jcount.model import encoders, network
from jcount.model.encoders.conv import materialize
from jcount.scene.skills import Targets, targets
from jcount.scene import render
from jcount.scene.layouts import Layouts

# Gesture pre-training trains everything but the Number output layer (paper, Fig. 6).
NUMBER_LAYERS = ("number",)
# The output layers (the heads); every other layer is shared by both losses. A stage's
# warm-up ramps the two groups' steps apart (``StageConfig.shared_warmup``,
# ``head_warmup``).
HEAD_LAYERS = ("number", "gesture")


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


class Step(NamedTuple):
    """Every static value a training step reads (a ``programs.Program`` holds one)."""
    train_number: bool = True     # False: gesture pre-training (the number loss is off)
    reduction: str = "sum"        # ``Config.reduction``
    encoder: str = "local"        # ``encoders.unroll``'s path
    feedback: str = "closed"      # ``Config.feedback``
    optimizer: str = "sgd"        # ``Config.optimizer`` (``optim.of``)
    momentum: float = 0.0         # ``Config.momentum``
    adam: tuple = optim.ADAM      # ``Config.adam``


def gradients(loss, params, etas: jax.Array, per_loss: bool, train_number: bool):
    """The gradients an optimizer takes (``optim.Optimizer.per_loss``), and the losses:
    each loss's apart, ``(g_num, g_gest)`` (``g_num`` None where the number loss does not
    train), from one forward pass; or the gradient of the rates' weighted sum."""
    if per_loss:
        if not train_number:
            def gesture(p):
                ls = loss(p)
                return ls.gesture, ls
            g_ges, ls = jax.grad(gesture, has_aux=True)(params)
            return (None, g_ges), ls
        ls, pull = jax.vjp(loss, params)
        one = jnp.ones((), ls.number.dtype)
        g_num, = pull(Losses(one, jnp.zeros_like(one)))
        g_ges, = pull(Losses(jnp.zeros_like(one), one))
        return (g_num, g_ges), ls

    def objective(p):
        ls = loss(p)
        total = etas[1] * ls.gesture
        return (total + etas[0] * ls.number if train_number else total), ls
    return jax.grad(objective, has_aux=True)(params)


def ramp(warmup: jax.Array, iteration) -> jax.Array:
    """A step factor at ``iteration`` (0, 1, ...) of a stage whose layers warm up over
    ``warmup`` iterations (``StageConfig.shared_warmup``, ``head_warmup``; any shape):
    (iteration + 1) / warmup while that is below 1, else exactly 1 (and 1 throughout
    where ``warmup`` is 0)."""
    warmup = jnp.asarray(warmup, jnp.float32)
    r = (jnp.asarray(iteration, jnp.float32) + 1) / jnp.maximum(warmup, 1)
    return jnp.where(warmup > 0, jnp.minimum(r, 1.0), 1.0)


def apply(params, step, grad_mask: dict | None, train_number: bool,
          scales: jax.Array | None = None):
    """``params - step`` on the trainable layers: with ``train_number`` False the Number
    output layer is not touched at all, so it stays bitwise unchanged; ``grad_mask``
    ({layer: {leaf: 0/1}}, ``padding.width_mask``): a padded network's padding is not
    updated; ``scales`` [2]: factors on the shared layers' steps and on the heads'
    (``HEAD_LAYERS``), a stage's warm-up (``ramp``)."""
    new = {}
    for layer, leaves in params.items():
        if not train_number and layer in NUMBER_LAYERS:
            new[layer] = leaves
        else:
            d = step[layer]
            if scales is not None:
                f = scales[1] if layer in HEAD_LAYERS else scales[0]
                d = jax.tree.map(lambda x: x * f, d)
            if grad_mask is not None and layer in grad_mask:
                d = {k: v * grad_mask[layer][k] if k in grad_mask[layer] else v
                     for k, v in d.items()}
            new[layer] = jax.tree.map(lambda p, d: p - d, leaves, d)
    return new


def init_opt_state(params, step: Step = Step()) -> dict:
    """A fresh optimizer state for one run's ``params`` (``jax.vmap`` it for many)."""
    return optim.of(step.optimizer, step.momentum).init(params)


def train_step(params, opt_state: dict, net: NetworkConfig, scene: render.Scene,
               batch: Batch, etas: jax.Array, step: Step = Step(), *,
               grad_mask: dict | None = None, closed: jax.Array | None = None,
               puppet_hand: jax.Array | None = None, scales: jax.Array | None = None):
    """One update: the gradients, the optimizer's step, the stage's mask. ``etas`` =
    (eta_num, eta_gest), traced (a stage whose number loss does not train has no number
    rate: config checks eta_num = 0). ``grad_mask``: ``apply``'s. ``closed``: a mix's
    closed-loop sequences (``feedback = "mix"``). ``puppet_hand``: an erring puppet's
    hands (``losses``). ``scales``: the shared layers' and the heads' step factors
    (``apply``).
    Returns (params, opt_state, losses)."""
    loss = lambda p: losses(p, net, scene, batch, step.reduction, step.encoder,
                            step.feedback, closed, puppet_hand)[0]
    opt = optim.of(step.optimizer, step.momentum, step.adam)
    grads, ls = gradients(loss, params, etas, opt.per_loss, step.train_number)
    delta, opt_state = opt.update(grads, opt_state, etas)
    return apply(params, delta, grad_mask, step.train_number, scales), opt_state, ls


def sgd_step(params, net: NetworkConfig, scene: render.Scene, batch: Batch, etas: jax.Array,
             step: Step = Step(), **kwargs):
    """One plain SGD update (``train_step`` with no state): (params, losses)."""
    new, _, ls = train_step(params, {}, net, scene, batch, etas, step, **kwargs)
    return new, ls
