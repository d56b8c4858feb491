"""Every step of a count (decisions.md "Beyond the paper"): what the network says, where it
points, the hands in its images and, if asked, Hidden 4, from a run's final networks.
The evaluation's closed loop (``encoders.loop``), the local path, keeping more per step;
the puppet's hand is whatever the sequences' targets say (``model.puppet``'s incorrect
puppet too)."""
from __future__ import annotations

from typing import NamedTuple

import jax

from jcount.config import NetworkConfig
from jcount.model.encoders.loop import closed_steps
from jcount.model.network import Params, Sequences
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
    evaluation runs it (``encoders.loop.closed_steps``), with the hands and Hidden 4."""
    said, pointed, own, h = closed_steps(params, net, scene, balls, seqs, hidden4)
    return Trace(said, pointed, own, seqs.targets.puppet_hand, h)
