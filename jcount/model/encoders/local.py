"""The local and variants encoders (architecture.md "Performance"): a layout's frame at any
step is one of 24 variants (trigger line off/on x 12 hand states), or, with the puppet,
one of the two-hand ``PAIRS``, so Hidden 3's pre-activation of every frame is computed
once per layout, outside the scan. "variants" encodes every frame in full; "local"
encodes the plain ball image once and adds, per overlay (the line, each hand), the
change on the few pooled cells the overlay can reach."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jcount.config import NetworkConfig
from jcount.model.encoders.conv import _materialize, encode, fast_pooled
from jcount.model.network import N_HANDS
from jcount.scene import postures, render


def variants(scene: render.Scene, balls: jax.Array) -> jax.Array:
    """All frames of each layout: [L, H, W] -> [L, 2 (line), 12 (hand), H, W]."""
    line = jnp.array([0.0, 1.0])[:, None, None, None] * scene.line         # [2, 1, H, W]
    frames = balls[:, None, None] + line[None] + scene.hands[None, None]
    return jnp.minimum(frames, 1.0)


def _pool_box(support: np.ndarray, net: NetworkConfig) -> tuple[int, int, int, int] | None:
    """Pooled cells (r0, r1, c0, c1) whose receptive field touches ``support`` [H, W]."""
    k, p = net.kernel, net.pool
    ph, pw = net.pooled_shape()
    ch, cw = net.conv_shape()
    touched = np.zeros((ch, cw), bool)                 # conv outputs that see the overlay
    for i in range(k):
        for j in range(k):
            touched |= support[i:i + ch, j:j + cw]
    cells = touched[:ph * p, :pw * p].reshape(ph, p, pw, p).any(axis=(1, 3))
    if not cells.any():
        return None
    rows, cols = np.nonzero(cells.any(axis=1))[0], np.nonzero(cells.any(axis=0))[0]
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _overlaps(a, b) -> bool:
    return (a is not None and b is not None and a[0] < b[1] and b[0] < a[1]
            and a[2] < b[3] and b[2] < a[3])


def variant_boxes(net: NetworkConfig):
    """Static plan of the local path: the pooled-cell box that the trigger line changes,
    the box each hand changes, and the (line, hand) pairs whose boxes overlap, for which
    the correction is computed jointly over the union box (so the sum stays exact)."""
    return _variant_boxes(net.kernel, net.pool)


@functools.cache
def _variant_boxes(kernel: int, pool: int):
    net = NetworkConfig(kernel=kernel, pool=pool)     # only the geometry matters
    _, hands, line, _ = render.scene_numpy()
    line_box = _pool_box(line > 0, net)
    hand_boxes = tuple(_pool_box(h > 0, net) for h in hands)
    joint = {}
    for h, box in enumerate(hand_boxes):
        if _overlaps(box, line_box):
            joint[h] = (min(box[0], line_box[0]), max(box[1], line_box[1]),
                        min(box[2], line_box[2]), max(box[3], line_box[3]))
    return line_box, hand_boxes, tuple(sorted(joint.items()))


def hand_windows(net: NetworkConfig):
    return _hand_windows_of(net.kernel, net.pool)


def _windows(boxes, grid) -> tuple[int, int, tuple]:
    """One window size (rows, columns of pooled cells) that holds each of ``boxes``, and
    each window's start, placed over its box inside the ``grid``: the overlays are then
    corrected in one batched computation. Cells of a window outside its overlay's box
    see no overlay, so their correction is exactly zero."""
    ph, pw = grid
    nr = max(b[1] - b[0] for b in boxes)
    nc = max(b[3] - b[2] for b in boxes)
    return nr, nc, tuple((min(b[0], ph - nr), min(b[2], pw - nc)) for b in boxes)


@functools.cache
def _hand_windows_of(kernel: int, pool: int):
    """The hands with a box, and their windows (``_windows``)."""
    net = NetworkConfig(kernel=kernel, pool=pool)
    _, hand_boxes, _ = variant_boxes(net)
    hands = tuple(h for h, box in enumerate(hand_boxes) if box is not None)
    if not hands:
        return (), 0, 0, ()
    return (hands, *_windows([hand_boxes[h] for h in hands], net.pooled_shape()))


# Two hands in one frame (decisions.md "Skills"): the puppet's hand is drawn in addition to the
# network's own. A puppet sequence always has the trigger line; its frame with own hand h
# and puppet hand p (both pointing postures) is one of the PAIRS, h <= p (the sum is
# symmetric; h = p is one hand drawn twice, summed and clipped like any overlay).
PAIRS = tuple((h, p) for h in range(postures.BASE) for p in range(h, postures.BASE))


PAIR_INDEX = np.zeros((N_HANDS, N_HANDS), np.int32)   # [own, puppet] -> index into PAIRS


for _i, (_h, _p) in enumerate(PAIRS):
    PAIR_INDEX[_h, _p] = PAIR_INDEX[_p, _h] = _i


def _union(a, b):
    return (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))


@functools.cache
def _pair_plan(kernel: int, pool: int):
    """The pairs whose two hands' boxes overlap, with the box their joint change needs (and
    whether the line's box joins it); every other pair's change is the sum of its hands'
    own, exactly (each pooled cell sees only the overlays whose box holds it)."""
    net = NetworkConfig(kernel=kernel, pool=pool)
    line_box, hand_boxes, _ = variant_boxes(net)
    joint = []
    for i, (h, p) in enumerate(PAIRS):
        a, b = hand_boxes[h], hand_boxes[p]
        if a is None or b is None or not _overlaps(a, b):
            continue
        box = _union(a, b)
        with_line = _overlaps(box, line_box)
        joint.append((i, _union(box, line_box) if with_line else box, with_line))
    return tuple(joint)


def _overlay_cells(params, net: NetworkConfig, balls, overlays, starts, nr, nc):
    """The pooled cells [L, F, nr, O, nc] of the ball images [L, H, W] with each of
    ``overlays`` [H, W] added (then clipped), on the nr x nc cells from its ``start``.

    The O crops lie side by side in one wide image per layout (each crop's width rounded
    up to a multiple of the pool, so its cells align), which keeps the arrays' minor
    dimension long; cells that straddle two crops are computed and dropped."""
    k, p = net.kernel, net.pool
    hc, wc = nr * p + k - 1, nc * p + k - 1
    stride = -(-wc // p)                                  # pooled columns per crop
    crops = [jnp.minimum(balls[:, r * p:r * p + hc, c * p:c * p + wc]
                         + ov[r * p:r * p + hc, c * p:c * p + wc], 1.0)
             for ov, (r, c) in zip(overlays, starts)]
    pad = [(0, 0), (0, 0), (0, stride * p - wc)]
    wide = jnp.concatenate([jnp.pad(cr, pad) for cr in crops], axis=2)     # [L, hc, O*s*p]
    cells = fast_pooled(params, net, wide)                               # [L, F, nr, ~O*s]
    n_layouts, n_over = balls.shape[0], len(overlays)
    cells = jnp.pad(cells, [(0, 0)] * 3 + [(0, n_over * stride - cells.shape[3])])
    return cells.reshape(n_layouts, net.filters, nr, n_over, stride)[..., :nc]


# Hidden 3's pre-activation of the plain images and of every overlay's change, as one
# function with its backward pass written out. An overlay's change is the difference of
# its box of cells (with the overlay) and the plain image's cells there, times that box's
# Hidden 3 weights (cells outside the box cannot change, so the box alone is exact).
# Backward, every box's weight gradient is added into the plain images' weight gradient in
# place, and every box's cotangent into the plain cells' cotangent in place
# (``dynamic_update_slice``), instead of one padded full-size copy per box.

@functools.partial(jax.custom_vjp, nondiff_argnums=(4, 5))
def local_hidden3(pooled, cells, w3, b3, boxes, grid):
    """pooled [L, F, ph, pw]; cells: per group [L, F, nr, O, nc] (O windows); ``boxes``:
    per group, per window, (r0, r1, c0, c1, dr, dc): the box of pooled cells the overlay
    changes, and where it starts inside the window. -> (base [L, h3], per group the
    changes [L, O, h3])."""
    return _local_hidden3_fwd(pooled, cells, w3, b3, boxes, grid)[0]


def _box_weights(w3, box, grid):
    r0, r1, c0, c1 = box[:4]
    w3v = w3.reshape(-1, *grid, w3.shape[-1])                              # [F, ph, pw, h3]
    return w3v[:, r0:r1, c0:c1].reshape(-1, w3.shape[-1])                  # [X, h3]


MATERIALIZE_DIFFS_FROM = 64     # layouts; see _box_diffs


def _box_diffs(pooled, c, group):
    """Each box's cells with the overlay minus without: per box [L, X].

    For many layouts (the evaluation's 250) the differences are computed as [L, F, rows,
    columns] and flattened after ``_materialize``: XLA:CPU fuses the flattening into the
    subtraction otherwise, and its loop over the flat [L, X] output (a short run of
    columns per row) is some 4x slower. For a training batch's 10 layouts the loop costs
    more than it saves (both measured)."""
    diffs = [c[:, :, dr:dr + r1 - r0, o, dc:dc + c1 - c0] - pooled[:, :, r0:r1, c0:c1]
             for o, (r0, r1, c0, c1, dr, dc) in enumerate(group)]
    if pooled.shape[0] >= MATERIALIZE_DIFFS_FROM:
        diffs = _materialize(diffs)
    return [d.reshape(pooled.shape[0], -1) for d in diffs]


def _local_hidden3_fwd(pooled, cells, w3, b3, boxes, grid):
    base = pooled.reshape(pooled.shape[0], -1) @ w3 + b3
    outs, res = [], []
    for c, group in zip(cells, boxes):
        diff = _box_diffs(pooled, c, group)                                # O x [L, X]
        # one 2-D matmul per box: XLA:CPU runs these faster than one batched einsum
        outs.append(jnp.stack([d @ _box_weights(w3, box, grid)
                               for d, box in zip(diff, group)], axis=1))   # [L, O, h3]
        res.append(diff)
    return (base, tuple(outs)), (pooled, w3, tuple(res), tuple(c.shape for c in cells))


def times_transposed(a, w):
    """``a @ w.T`` for a short ``a`` [L, h3] and Hidden 3's weights ``w`` [X, h3],
    computed as ``(w @ a.T).T``: XLA:CPU runs a dot that contracts both operands' last
    axes far slower than this layout (at the paper's size 0.5 against 0.2 ms per pull
    and seed-iteration, ``results/evidence/profile-main-cotangent.json``). The barriers
    keep XLA from folding the transposes back into the slow form; each element is the
    same sum of products."""
    bar = jax.lax.optimization_barrier
    return bar(w @ bar(a.T)).T


def _local_hidden3_bwd(boxes, grid, res, cts):
    pooled, w3, diffs, shapes = res
    ct_base, ct_outs = cts
    n_layouts, n_filters = pooled.shape[:2]
    flat = pooled.reshape(n_layouts, -1)
    d_pooled = times_transposed(ct_base, w3).reshape(pooled.shape)
    dw = (flat.T @ ct_base).reshape(n_filters, *grid, -1)                 # [F, ph, pw, h3]
    d_cells = []
    for diff, ct, group, shape in zip(diffs, ct_outs, boxes, shapes):
        nr, nc = shape[2], shape[4]
        per_window = []
        for o, box in enumerate(group):
            r0, r1, c0, c1, dr, dc = box
            gw = (diff[o].T @ ct[:, o]).reshape(n_filters, r1 - r0, c1 - c0, -1)
            at = (0, r0, c0, 0)
            dw = jax.lax.dynamic_update_slice(dw, jax.lax.dynamic_slice(dw, at, gw.shape) + gw,
                                              at)
            dd = (ct[:, o] @ _box_weights(w3, box, grid).T).reshape(
                n_layouts, n_filters, r1 - r0, c1 - c0)
            at = (0, 0, r0, c0)
            d_pooled = jax.lax.dynamic_update_slice(
                d_pooled, jax.lax.dynamic_slice(d_pooled, at, dd.shape) - dd, at)
            per_window.append(jnp.pad(dd, [(0, 0), (0, 0), (dr, nr - dr - (r1 - r0)),
                                           (dc, nc - dc - (c1 - c0))]))
        d_cells.append(jnp.stack(per_window, axis=3))                      # [L, F, nr, O, nc]
    return d_pooled, tuple(d_cells), dw.reshape(w3.shape), ct_base.sum(axis=0)


local_hidden3.defvjp(_local_hidden3_fwd, _local_hidden3_bwd)


def encode_variants(params, net: NetworkConfig, scene: render.Scene, balls: jax.Array,
                    encoder: str = "local", pairs: bool = False):
    """Hidden 3 pre-activations of every frame of each layout: [L, 2 (line), 12 (hand),
    hidden3], and with ``pairs`` those of the two-hand frames too: [L, len(PAIRS),
    hidden3] (line on, own and puppet hand, ``PAIRS``), else None. "variants" encodes
    the frames in full; ``local`` encodes the plain ball image once and adds, for the
    line and each hand (and each pair of hands whose boxes overlap), the change on the
    few pooled cells whose receptive field the overlay touches (convolution and pooling
    are local, Hidden 3 is linear before its activation: exact up to rounding)."""
    if encoder == "variants":
        frames = variants(scene, balls)
        table = encode(params, net, frames.reshape(-1, *balls.shape[1:]))
        table = table.reshape(*frames.shape[:3], -1)
        if not pairs:
            return table, None
        two = jnp.stack([jnp.minimum(balls + scene.line + scene.hands[h] + scene.hands[q],
                                     1.0) for h, q in PAIRS], axis=1)    # [L, P, H, W]
        pair = encode(params, net, two.reshape(-1, *balls.shape[1:]))
        return table, pair.reshape(balls.shape[0], len(PAIRS), -1)
    line_box, hand_boxes, joint = variant_boxes(net)
    hands, nr, nc, hand_starts = hand_windows(net)
    pooled = fast_pooled(params, net, balls)                              # [L, F, ph, pw]
    # the groups of windows: the hands (one window size, each hand's own box inside its
    # window), the line, each joint (line, hand) box, and the overlapping pairs of hands
    groups = []
    if hands:
        groups.append(([scene.hands[h] for h in hands], hand_starts, nr, nc,
                       tuple((*hand_boxes[h], hand_boxes[h][0] - r, hand_boxes[h][2] - c)
                             for h, (r, c) in zip(hands, hand_starts))))
    overlays = ([(scene.line, line_box)] if line_box is not None else []) + [
        (jnp.minimum(scene.line + scene.hands[h], 1.0), box) for h, box in joint]
    for overlay, (r0, r1, c0, c1) in overlays:
        groups.append(([overlay], ((r0, c0),), r1 - r0, c1 - c0, ((r0, r1, c0, c1, 0, 0),)))
    pair_plan = _pair_plan(net.kernel, net.pool) if pairs else ()
    if pair_plan:
        boxes = [box for _, box, _ in pair_plan]
        pr, pc, starts = _windows(boxes, net.pooled_shape())
        ovs = [jnp.minimum(scene.hands[PAIRS[i][0]] + scene.hands[PAIRS[i][1]]
                           + (scene.line if with_line else 0.0), 1.0)
               for i, _, with_line in pair_plan]
        groups.append((ovs, starts, pr, pc, tuple((*b, b[0] - r, b[2] - c)
                                                  for b, (r, c) in zip(boxes, starts))))
    cells = tuple(_overlay_cells(params, net, balls, ovs, st, rows, cols)
                  for ovs, st, rows, cols, _ in groups)
    base, changes = local_hidden3(pooled, cells, params["hidden3"]["w"],
                                  params["hidden3"]["b"], tuple(g[4] for g in groups),
                                  net.pooled_shape())
    changes = list(changes)
    d_pairs = changes.pop() if pair_plan else None
    zero = jnp.zeros_like(base)
    d_hand = [zero] * N_HANDS
    if hands:
        d = changes.pop(0)
        for i, h in enumerate(hands):
            d_hand[h] = d[:, i]
    off = base[:, None] + jnp.stack(d_hand, axis=1)                        # [L, 12, h3]
    d_line = changes.pop(0)[:, 0] if line_box is not None else zero
    on = off + d_line[:, None]
    for (h, _), d in zip(joint, changes):  # overlapping line and hand: the union's change
        on = on.at[:, h].set(base + d[:, 0])
    table = jnp.stack([off, on], axis=1)
    if not pairs:
        return table, None
    # a pair of disjoint boxes changes each box as its hand alone does
    none = on[:, render.NO_HAND]
    pair = [on[:, h] + on[:, q] - none for h, q in PAIRS]
    for j, (i, _, with_line) in enumerate(pair_plan):
        pair[i] = base + d_pairs[:, j] + (0.0 if with_line else d_line)
    return table, jnp.stack(pair, axis=1)                                  # [L, P, h3]
