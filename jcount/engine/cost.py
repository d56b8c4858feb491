"""The cost model (architecture.md "Sweeps"): the FLOPs of one training iteration on each path,
from the shapes of what it computes, and this project's measured throughput and compile
times. ``jcount bench`` reports the FLOPs beside what it times; a sweep decides by them
whether padding Hidden 3 / Hidden 4 widths pays."""
from __future__ import annotations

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
