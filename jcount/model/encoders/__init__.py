"""The fast encoders (architecture.md "Performance"): ``network.unroll``'s 15 steps computed
faster, equal to it up to rounding (``tests/test_fast.py``), behind one ``encoder=``:

- "plain": ``network.unroll`` itself, every step's image composed and encoded inside the
  scan (B x 15 encodings);
- "variants": each of the batch's layouts' 24 frames (line off/on x 12 hand states, and
  the two-hand frames) encoded once, outside the scan, each step gathering its row
  (``local.encode_variants``, ``loop``);
- "local" (default): each layout's plain ball image encoded once, plus each overlay's
  change on the few pooled cells it can reach (``local``), with the convolution and
  pooling's backward pass written out (``conv``).
"""
from __future__ import annotations

import jax

from jcount.config import NetworkConfig
from jcount.model import network
from jcount.model.encoders.loop import decisions, fast_unroll
from jcount.scene import render, skills

ENCODERS = ("local", "variants", "plain")

__all__ = ["ENCODERS", "decisions", "unroll"]


def unroll(params: network.Params, net: NetworkConfig, scene: render.Scene,
           balls: jax.Array, seqs: network.Sequences, *, encoder: str = "local",
           feedback: str = "closed", closed: jax.Array | None = None) -> network.Outputs:
    """``network.unroll`` by ``encoder``. With teacher forcing (``feedback``) the own
    hand of a puppet sequence is its target's, always none there, so only a closed loop
    (or a mix's closed sequences, ``closed``) needs the two-hand frames. A skill table
    in which a puppet sequence points (``skills.own_and_puppet_hands``) would make the
    teacher-forced path drop its own hand: refused, rather than computed wrong."""
    if encoder not in ENCODERS:
        raise ValueError(f"unknown encoder {encoder!r}; known: {ENCODERS}")
    both = skills.own_and_puppet_hands()
    if encoder != "plain" and feedback == "teacher" and both:
        raise ValueError(f"encoder {encoder!r} with teacher feedback has no frames that "
                         f"show the own hand beside the puppet's, but skill(s) "
                         f"{', '.join(both)} point while the puppet's hand shows: use "
                         f"encoder \"plain\", or add the two-hand frames to this path")
    if encoder == "plain":
        return network.unroll(params, net, scene, balls, seqs, feedback=feedback,
                              closed=closed)
    hands = network.hands_of(seqs.targets, feedback, closed)
    return fast_unroll(params, net, scene, balls, seqs, encoder, hands,
                       pairs=feedback != "teacher")
