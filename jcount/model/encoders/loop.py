"""The fast encoders' recurrence (architecture.md "Performance"): the closed loop over a table
of every frame's input to Hidden 4, with its backward pass written out; and
``closed_steps``, the evaluation's loop."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jcount.config import NetworkConfig
from jcount.model import network
from jcount.model.encoders.conv import _act_grad
from jcount.model.encoders.local import PAIR_INDEX, PAIRS, encode_variants
from jcount.model.network import (ACTIVATION_FNS, N_HANDS, N_VARIANTS, Hands, Outputs,
                                  Params, Sequences, activate, by_activation, hands_of)
from jcount.scene import render

# The fast paths' recurrence. Hidden 3 is a function of the frame alone, so its
# contribution to Hidden 4, act3(pre3) @ W4[:hidden3], is one matmul over the table of
# frames (G), and a step only gathers its row. The scan carries the closed loop; its
# backward pass is written out so that each step does one matmul (the cotangent through
# the recurrence) and every weight gradient is one matmul over all steps afterwards,
# instead of fifteen small accumulations. The Number and Gesture outputs are computed
# from all steps' Hidden 4 at once, outside the scan.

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


def scan_loop(G, c, U, wg, bg, gestures, row0, pair0, hands: Hands, act, emit):
    """``network.gesture_loop`` on the frame table: a step's frame is a row of ``G``
    (``_frame_rows``); each step outputs ``emit(h, own, rows, seen)``: its Hidden 4, its
    own hand, its frame's row, and the posture nearest its gesture output (the next own
    hand)."""
    def advance(h, own, puppet):
        rows = _frame_rows(row0, pair0, own, puppet)
        h = network.elman_cell(act, G[rows] + c, h, U)
        return h, network.gesture_output({"w": wg, "b": bg}, h), rows

    return network.gesture_loop(advance, jnp.zeros(c.shape, c.dtype), hands, gestures, emit)


def _closed_loop_fwd(G, c, U, wg, bg, gestures, row0, pair0, hands, activation):
    hs, own, rows = scan_loop(G, c, U, wg, bg, gestures, row0, pair0, hands,
                              ACTIVATION_FNS[activation],
                              lambda h, own, rows, seen: (h, own, rows))
    return (hs, own), (G, U, hs, rows)


def _closed_loop_bwd(activation, res, cts):
    """The backward pass of ``network.elman_cell``'s 15 steps: each step's cotangent
    through the activation and the context (one matmul), then every weight gradient one
    operation over all steps."""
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


def loop_inputs(params, net, scene, balls, seqs, encoder, pairs: bool):
    """The fast paths' frame table and per-sequence inputs of the closed loop: (G [L*24
    (+ L*P), h4], c [B, h4], row0 [B], pair0 [B] or None). ``pairs``: the two-hand frames
    too (a closed loop's puppet sequences may show both hands)."""
    tg = seqs.targets
    n_layouts, h3 = balls.shape[0], net.hidden3
    table, pair = encode_variants(params, net, scene, balls, encoder, pairs)
    pre3 = table.reshape(n_layouts * N_VARIANTS, h3)
    if pairs:
        pre3 = jnp.concatenate([pre3, pair.reshape(-1, h3)])
    a3 = activate(net.hidden3_activation, pre3)
    w4 = params["hidden4"]["w"]
    G = a3 @ w4[:h3]                                                       # [rows, h4]
    c = network.trigger_input(net, tg.trigger) @ w4[h3:] + params["hidden4"]["b"]  # [B, h4]
    row0 = seqs.layout * N_VARIANTS + tg.visual.astype(jnp.int32) * N_HANDS
    pair0 = n_layouts * N_VARIANTS + seqs.layout * len(PAIRS) if pairs else None
    return G, c, row0, pair0


def fast_unroll(params, net, scene, balls, seqs, encoder, hands: Hands, pairs: bool):
    """``network.unroll`` by the frame table of ``encoder`` ("local" or "variants")."""
    G, c, row0, pair0 = loop_inputs(params, net, scene, balls, seqs, encoder, pairs)
    g = params["gesture"]
    loop = by_activation(net.hidden4_activation,
                         lambda a: lambda *args: closed_loop(*args, a))
    hs, own = loop(G, c, params["hidden4"]["u"], g["w"], g["b"], scene.gestures, row0,
                   pair0, hands)
    hs = jnp.swapaxes(hs, 0, 1)                                            # [B, 15, h4]
    return Outputs(network.number_logits(params["number"], hs),
                   network.gesture_output(g, hs), own.T)


def closed_steps(params: Params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
                 seqs: Sequences, hidden4: bool = False):
    """The evaluation's closed loop (the local path, no gradients), per step of each
    sequence [B, 15]: the argmax number word, the posture nearest the gesture output
    (the loop already finds it: it draws that hand next), the own hand drawn in the
    step's image, and, if ``hidden4``, Hidden 4 [B, 15, h4] (else None: no [15, B, h4]
    history is kept)."""
    tg = seqs.targets
    G, c, row0, pair0 = loop_inputs(params, net, scene, balls, seqs, "local", pairs=True)
    g, nw = params["gesture"], params["number"]
    act = by_activation(net.hidden4_activation, lambda a: ACTIVATION_FNS[a])

    def emit(h, own, rows, seen):
        said = jnp.argmax(network.number_logits(nw, h), axis=-1).astype(jnp.int32)
        return (said, seen, own) + ((h,) if hidden4 else ())

    out = scan_loop(G, c, params["hidden4"]["u"], g["w"], g["b"], scene.gestures, row0,
                    pair0, hands_of(tg), act, emit)
    said, pointed, own = (a.T for a in out[:3])
    return said, pointed, own, (jnp.swapaxes(out[3], 0, 1) if hidden4 else None)


def decisions(params: Params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
              seqs: Sequences) -> tuple[jax.Array, jax.Array]:
    """What the network says and where it points at each step, for evaluation:
    (argmax number word [B, 15], posture nearest the gesture output [B, 15]), of
    ``closed_steps``."""
    said, pointed, _, _ = closed_steps(params, net, scene, balls, seqs)
    return said, pointed
