"""Every step of a count (decisions.md "Beyond the paper"): what the network says, where it
points, the hands in its images and, if asked, Hidden 4, from a run's final networks.
The evaluation's closed loop (``encoders.loop``), the local path, keeping more per step;
the puppet's hand is whatever the sequences' targets say (``model.puppet``'s incorrect
puppet too)."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jcount.config import NetworkConfig
from jcount.model.encoders.loop import loop_inputs, scan_loop
from jcount.model.network import ACTIVATION_FNS, Params, Sequences, by_activation, hands_of
from jcount.scene import render


class Trace(NamedTuple):
    """Per step of each sequence, [B, 15] (Hidden 4: [B, 15, hidden4], or None)."""
    said: jax.Array       # int32 argmax number word (0..10)
    pointed: jax.Array    # int32 posture nearest the gesture output (0..10, 11 = base)
    own: jax.Array        # int32 the own hand drawn in the step's image (11 = none)
    puppet: jax.Array     # int32 the puppet's hand drawn in it (11 = none)
    hidden4: jax.Array | None


def trace(params: Params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
          seqs: Sequences, hidden4: bool = False) -> Trace:
    """The closed loop of ``seqs`` (the layouts' ball images ``balls`` [L, H, W]), as
    evaluation runs it (``encoders.decisions``), with the hands and Hidden 4 kept."""
    tg = seqs.targets
    G, c, row0, pair0 = loop_inputs(params, net, scene, balls, seqs, "local", pairs=True)
    g, nw = params["gesture"], params["number"]
    act = by_activation(net.hidden4_activation, lambda a: ACTIVATION_FNS[a])

    def emit(h, own, rows, seen):
        said = jnp.argmax(h @ nw["w"] + nw["b"], axis=-1).astype(jnp.int32)
        return (said, seen, own) + ((h,) if hidden4 else ())

    out = scan_loop(G, c, params["hidden4"]["u"], g["w"], g["b"], scene.gestures, row0,
                    pair0, hands_of(tg), act, emit)
    said, pointed, own = (a.T for a in out[:3])
    h = jnp.swapaxes(out[3], 0, 1) if hidden4 else None
    return Trace(said, pointed, own, tg.puppet_hand, h)
