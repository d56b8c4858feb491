"""Ball layouts and the data sets of a seed (paper, "Training description"; design.md "The
scene", "The run").

A layout is stored compactly as ``[11]`` int8: per column the row of its ball (0 = nearest
the robot, 4 = farthest) or -1 for an empty column. At most one ball per column, so
pointing never repeats. Images are rendered from a layout and a render key on demand
(``render.render_balls``); no data set of images is ever held.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError
from jcount.scene import camera

EMPTY = -1
MAX_BALLS = camera.N_COLUMNS - 1  # 0..10 balls, as in the paper
NUMEROSITIES = tuple(range(1, 11))  # one layout of each in a batch
ROW_SETS = {"all": (0, 1, 2, 3, 4), "close": (0, 1), "far": (3, 4)}
TRAIN_BATCHES, TEST_BATCHES = 1000, 50


class Layouts(NamedTuple):
    """A batch of layouts and the keys their images are rendered from."""
    columns: jax.Array   # [..., 11] int8: row per column, -1 empty
    keys: jax.Array      # [..., 2] uint32 render keys (brightness, camera noise)


def check_rows(rows: Sequence[int] | str, n_max: int = MAX_BALLS) -> tuple[int, ...]:
    """Validate a row set (a name of ``ROW_SETS`` or row indices) for layouts of up to
    ``n_max`` balls; return it as a sorted tuple."""
    if isinstance(rows, str):
        if rows not in ROW_SETS:
            raise JcountError(f"unknown row set {rows!r}; known: {', '.join(ROW_SETS)}")
        rows = ROW_SETS[rows]
    rows = tuple(sorted(set(int(r) for r in rows)))
    bad = [r for r in rows if not 0 <= r < camera.N_ROWS]
    if bad:
        raise JcountError(f"row set {rows}: rows must be in 0..{camera.N_ROWS - 1}, got {bad}")
    if not rows and n_max > 0:
        raise JcountError(f"row set {rows} is empty and cannot hold {n_max} balls")
    return rows


def check_numerosities(numerosities) -> np.ndarray:
    """Validate concrete numerosities (0..10 balls)."""
    n = np.asarray(numerosities)
    if n.dtype.kind not in "iu":
        raise JcountError(f"numerosity must be an integer, got {n.dtype}")
    bad = n[(n < 0) | (n > MAX_BALLS)]
    if bad.size:
        raise JcountError(f"numerosity must be in 0..{MAX_BALLS}, got {bad.tolist()}")
    return n


def _sample_one(key: jax.Array, n: jax.Array, rows: jax.Array) -> jax.Array:
    k_cols, k_rows = jax.random.split(key)
    rank = jnp.argsort(jax.random.uniform(k_cols, (camera.N_COLUMNS,)))  # a random order
    occupied = rank < n                                                  # n random columns
    row = rows[jax.random.randint(k_rows, (camera.N_COLUMNS,), 0, rows.shape[0])]
    return jnp.where(occupied, row, EMPTY).astype(jnp.int8)


def sample_layouts(key: jax.Array, numerosities, rows: Sequence[int] | str = "all") -> Layouts:
    """Layouts with the given numerosities ``[...]`` (balls in distinct random columns,
    each in a random row of ``rows``), and their render keys. Jittable in ``key`` and
    (traced) ``numerosities``; concrete ones are validated."""
    if not isinstance(numerosities, jax.core.Tracer):
        n_max = int(np.max(check_numerosities(numerosities), initial=0))
    else:
        n_max = MAX_BALLS
    # An empty row set only holds empty layouts; row 0 stands in, never drawn.
    rows_arr = jnp.asarray(check_rows(rows, n_max) or (0,), jnp.int32)
    n = jnp.asarray(numerosities, jnp.int32)
    k_layout, k_render = jax.random.split(key)
    flat = n.reshape(-1)
    cols = jax.vmap(_sample_one, (0, 0, None))(
        jax.random.split(k_layout, flat.shape[0]), flat, rows_arr)
    keys = jax.random.split(k_render, flat.shape[0])
    keys = jax.random.key_data(keys) if jnp.issubdtype(keys.dtype, jax.dtypes.prng_key) else keys
    return Layouts(cols.reshape(n.shape + (camera.N_COLUMNS,)), keys.reshape(n.shape + (2,)))


def numerosity(columns: jax.Array) -> jax.Array:
    """Number of balls of layouts [..., 11] -> [...]."""
    return jnp.sum(columns >= 0, axis=-1)


def ball_columns(columns: jax.Array) -> jax.Array:
    """The occupied columns left to right, padded with 11: [..., 11] -> [..., 11]."""
    idx = jnp.arange(camera.N_COLUMNS)
    return jnp.sort(jnp.where(columns >= 0, idx, camera.N_COLUMNS), axis=-1)


def dataset(key: jax.Array, n_batches: int, rows: Sequence[int] | str = "all") -> Layouts:
    """``n_batches`` batches of one layout of each numerosity 1..10: [n_batches, 10, 11]."""
    n = np.broadcast_to(np.asarray(NUMEROSITIES), (n_batches, len(NUMEROSITIES)))
    return sample_layouts(key, np.asarray(n), rows)


def training_set(key: jax.Array) -> Layouts:
    """A seed's training set: 1000 batches x 10 layouts (numerosities 1..10)."""
    return dataset(key, TRAIN_BATCHES, "all")


def test_sets(key: jax.Array) -> dict[str, Layouts]:
    """A seed's test sets: 50 fresh batches each of the standard ("all" rows), "close"
    (2 lowest rows) and "far" (2 highest rows) kind; every skill is tested on each."""
    keys = jax.random.split(key, len(ROW_SETS))
    return {name: dataset(k, TEST_BATCHES, name) for name, k in zip(ROW_SETS, keys)}
