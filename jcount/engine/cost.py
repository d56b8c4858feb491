"""The cost model (architecture.md "Sweeps"): the FLOPs and the bytes of one training
iteration on each path, from the shapes of what it computes, and this project's measured
throughput and compile times. ``jcount bench`` reports both beside what it times, and each
program's distance to the roofline they set (``roofline``); a sweep decides by the FLOPs
whether padding Hidden 3 / Hidden 4 widths pays.

XLA's own cost analysis cannot stand in for these: it counts a loop's body once, whatever
its trip count (a 10-step ``lax.scan`` of a matmul reports one matmul's FLOPs), and every
program here is loops: the chunk's iterations, a sequence's 15 steps."""
from __future__ import annotations

import jax

from jcount.engine import optim
from jcount.model import network
from jcount.model.encoders import local
from jcount.scene import camera

# The cost model that decides whether padding pays: the local
# path's throughput (``jcount bench``: 17 GFLOP/s at 30 seeds on this project's 2-core
# machine) and the compile times of a group's programs, measured there with
# jax_log_compiles: about 12 s per stage's training chunk (trace and compile) and 5 s for
# the evaluation.
FLOPS_PER_S = 17e9
COMPILE_S_PER_STAGE = 12.0
COMPILE_S_EVAL = 5.0


def _encoder_macs(net, h: int, w: int) -> int:
    """Multiply-adds of conv + Hidden 3 for an h x w image region."""
    ch, cw = h - net.kernel + 1, w - net.kernel + 1
    cells = (ch // net.pool) * (cw // net.pool)
    return ch * cw * net.filters * net.kernel ** 2 + cells * net.filters * net.hidden3


def flops_per_iteration(cfg, n_sequences: int, path: str) -> float:
    """FLOPs (2 x multiply-adds; backward counted as 2x forward) of one SGD iteration, from
    the shapes of what each path computes: the encoder and the recurrent part."""
    net = cfg.network
    k, p, f, h3, h4 = net.kernel, net.pool, net.filters, net.hidden3, net.hidden4
    steps = n_sequences * 15
    full = _encoder_macs(net, camera.HEIGHT, camera.WIDTH)
    heads = steps * h4 * (network.N_WORDS + network.N_JOINTS)
    if path == "plain":  # every step's frame encoded; Hidden 4 from [Hidden 3, triggers]
        return 6.0 * (steps * full + steps * h4 * (h3 + 2 + h4) + heads)
    frames = 10 * network.N_VARIANTS
    table = frames * h3 * h4 + steps * h4 * h4 + heads          # G, the recurrence, heads
    if path == "variants":
        return 6.0 * (frames * full + table)
    line_box, hand_boxes, joint = local.variant_boxes(net)
    hands, nr, nc, _ = local.hand_windows(net)

    def conv(rows, cols):  # conv over an overlay's crop (its window of cells)
        return (rows * p) * (cols * p) * f * k * k

    def dot(box):  # the matmul over the overlay's own box of cells
        return (box[1] - box[0]) * (box[3] - box[2]) * f * h3
    corr = sum(conv(nr, nc) + dot(hand_boxes[h]) for h in hands)
    for box in [line_box] + [b for _, b in joint]:
        if box is not None:
            corr += conv(box[1] - box[0], box[3] - box[2]) + dot(box)
    return 6.0 * (10 * (full + corr) + table)


FLOAT_BYTES = 4
STEPS = 15            # the steps of a sequence (``flops_per_iteration`` counts them alike)


def n_params(net) -> int:
    """The network's parameter count (its shapes, nothing computed)."""
    shapes = jax.eval_shape(lambda k: network.init_params(k, net), jax.random.key(0))
    return sum(int(a.size) for a in jax.tree.leaves(shapes))


def pulls(cfg, train_number: bool = True) -> int:
    """Backward passes per iteration: one per loss for Adam (each loss's gradient apart,
    ``learning.gradients``), else one (the rates' weighted sum's); one where the number
    loss does not train."""
    return 2 if optim.of(cfg.optimizer, cfg.momentum).per_loss and train_number else 1


def _state_arrays(cfg) -> int:
    """Parameter-shaped optimizer arrays per gradient: Adam's m and v, SGD's velocity."""
    return 2 if cfg.optimizer == "adam" else (1 if cfg.momentum else 0)


def bytes_per_iteration(cfg, n_sequences: int, path: str, train_number: bool = True) -> float:
    """The bytes one iteration must move between memory and the cores, a lower bound
    from the shapes (float32): every array it makes written once and read once by its
    consumer, the backward pass moving twice the forward's activations (as
    ``flops_per_iteration`` counts its FLOPs), arrays that stay in a core's cache between
    uses not counted again.

    - The parameters and the optimizer: the weights read by the forward pass and by each
      backward pull (``pulls``), each pull's gradient written and read by the update, the
      optimizer's parameter-shaped state read and written per gradient, the parameters
      read and written by the update.
    - The activations: each encoded frame's image, its pooled cells and its Hidden 3 (the
      convolution's map is never stored: ``encoders/conv.py`` pools it in the same loop);
      each step's Hidden 4 and output layers; on the local path the overlays' corrections
      (their crops, as frames) and the table of Hidden 4's inputs per variant in place of
      every step's own frame; on the variants path the 24 encodings per layout."""
    net = cfg.network
    n = n_params(net)
    k = pulls(cfg, train_number)
    weights = n * (1 + k) + n * k * (2 + 2 * _state_arrays(cfg)) + 2 * n
    ph, pw = net.pooled_shape()
    h3, h4, f, p = net.hidden3, net.hidden4, net.filters, net.pool

    def frame(h, w, cells):  # an image read, its pooled cells and Hidden 3 written and read
        return h * w + 2 * cells * f + 2 * h3
    full = frame(camera.HEIGHT, camera.WIDTH, ph * pw)
    steps = n_sequences * STEPS
    recurrent = steps * 2 * (h4 + network.N_WORDS + network.N_JOINTS)
    if path == "plain":
        forward = steps * full + recurrent
    else:
        frames = 10 * network.N_VARIANTS
        table = 2 * frames * h4 + recurrent          # G written, read per step; the rest
        if path == "variants":
            forward = frames * full + table
        else:
            line_box, hand_boxes, joint = local.variant_boxes(net)
            hands, nr, nc, _ = local.hand_windows(net)

            def crop(rows, cols):  # an overlay's crop of cells: as a frame
                return frame(rows * p, cols * p, rows * cols)
            corr = sum(crop(nr, nc) for _ in hands)
            for box in [line_box] + [b for _, b in joint]:
                if box is not None:
                    corr += crop(box[1] - box[0], box[3] - box[2])
            forward = 10 * (full + corr) + table
    return FLOAT_BYTES * (weights + 3 * forward)


def roofline(flops: float, bytes_: float, peak_flop_per_s: float,
             bytes_per_s: float) -> dict:
    """The roofline of one iteration: the most iterations a second the machine's peak
    and its memory bandwidth allow (the lower of the two), which of them bounds it, and the
    iteration's arithmetic intensity (FLOP per byte)."""
    by_flops, by_bytes = peak_flop_per_s / flops, bytes_per_s / bytes_
    return {"it_per_s": min(by_flops, by_bytes),
            "bound": "compute" if by_flops <= by_bytes else "memory",
            "flop_per_byte": flops / bytes_}
