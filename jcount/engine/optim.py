"""The optimizers (decisions.md "Learning"), written by hand, each an ``(init, update)`` pair
(stax's idiom): ``init(params) -> state`` for one run, ``update(grads, state, etas) ->
(step, state)``, and the update is ``params -= step``. A state is a dict of parameter-
shaped trees (and Adam's step count), empty for plain SGD; each stage starts from a
fresh one.

- sgd: step = eta_num * g_num + eta_gest * g_gest, the gradient of the rates' weighted
  sum (one backward pass: ``per_loss`` False, so ``grads`` is that gradient); with
  momentum mu the step is the velocity v = mu * v + step.
- adam: one Adam per loss, Keras' defaults and form (alpha_t = eta sqrt(1 - b2^t) /
  (1 - b1^t), direction m / (sqrt(v) + eps)): step = eta_num * adam_num(g_num) + eta_gest
  * adam_gest(g_gest), so each rate scales a step of its own loss's size, whatever the
  other loss's gradient scale. ``grads`` is ``(g_num, g_gest)``; ``g_num`` None where the
  number loss does not train (gesture pre-training), and its state stays as it is.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

ADAM = (0.9, 0.999, 1e-7)   # Keras: beta_1, beta_2, epsilon (``Config.adam``'s defaults)


class Optimizer(NamedTuple):
    per_loss: bool          # grads: each loss's apart (True) or the rates' weighted sum's
    init: Callable          # params -> state
    update: Callable        # (grads, state, etas [2]) -> (step, state)


def _zeros(params):
    return jax.tree.map(jnp.zeros_like, params)


def sgd(momentum: float = 0.0) -> Optimizer:
    def init(params):
        return {"velocity": _zeros(params)} if momentum else {}

    def update(grad, state, etas):
        if not momentum:
            return grad, {}
        step = jax.tree.map(lambda v, g: momentum * v + g, state["velocity"], grad)
        return step, {"velocity": step}
    return Optimizer(False, init, update)


def adam_direction(state: dict, g, t, constants=ADAM):
    """One Adam moment update of ``state`` ({"m", "v"}) by gradient ``g`` at step t (1, 2,
    ...) with ``constants`` (beta_1, beta_2, epsilon): (the direction alpha_t / eta, the
    new state)."""
    b1, b2, eps = constants
    m = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, state["m"], g)
    v = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, state["v"], g)
    t = t.astype(jnp.float32)
    scale = jnp.sqrt(1 - b2 ** t) / (1 - b1 ** t)
    step = jax.tree.map(lambda m, v: scale * m / (jnp.sqrt(v) + eps), m, v)
    return step, {"m": m, "v": v}


def adam(constants=ADAM) -> Optimizer:
    def init(params):
        return {"number": {"m": _zeros(params), "v": _zeros(params)},
                "gesture": {"m": _zeros(params), "v": _zeros(params)},
                "step": jnp.zeros((), jnp.int32)}

    def update(grads, state, etas):
        g_num, g_ges = grads
        t = state["step"] + 1
        d_ges, s_ges = adam_direction(state["gesture"], g_ges, t, constants)
        if g_num is None:
            s_num = state["number"]
            step = jax.tree.map(lambda b: etas[1] * b, d_ges)
        else:
            d_num, s_num = adam_direction(state["number"], g_num, t, constants)
            step = jax.tree.map(lambda a, b: etas[0] * a + etas[1] * b, d_num, d_ges)
        return step, {"number": s_num, "gesture": s_ges, "step": t}
    return Optimizer(True, init, update)


# The optimizers by the name a config gives (``Config.optimizer``; config.checks'
# OPTIMIZERS lists the same names, tested): each makes its pair from the momentum.
OPTIMIZERS = {"sgd": lambda momentum=0.0, constants=ADAM: sgd(momentum),
              "adam": lambda momentum=0.0, constants=ADAM: adam(constants)}


def of(name: str, momentum: float = 0.0, constants=ADAM) -> Optimizer:
    """The optimizer a config names (``Config.optimizer``, ``Config.momentum``,
    ``Config.adam``); an unknown name is refused, never read as another."""
    if name not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {name!r}; known: {', '.join(OPTIMIZERS)}")
    return OPTIMIZERS[name](momentum, tuple(constants))
