"""``jcount scene``: a PNG sheet of example camera frames, like the paper's Fig. 2c-e."""
from __future__ import annotations

import jax
import numpy as np

from jcount.io import atomic_path, writable_path
from jcount.scene import layouts, render
from jcount.scene.postures import BASE

# (title, numerosity, row set, trigger line, hand: None, or the k-th ball (0-based))
PANELS = (
    ("3 balls", 3, "all", False, None),
    ("3 balls, trigger line", 3, "all", True, None),
    ("3 balls, pointing at ball 1", 3, "all", True, 0),
    ("5 balls, pointing at ball 3", 5, "all", True, 2),
    ("7 balls, pointing at ball 7", 7, "all", True, 6),
    ("10 balls, pointing at ball 5", 10, "all", True, 4),
    ("1 ball", 1, "all", False, None),
    ("10 balls", 10, "all", False, None),
    ("close rows, 6 balls, ball 2", 6, "close", True, 1),
    ("far rows, 6 balls, ball 6", 6, "far", True, 5),
    ("0 balls, trigger line", 0, "all", True, None),
    ("8 balls, no line, ball 8", 8, "all", False, 7),
)


def sheet_images(seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """The sheet's frames, (title, image [40, 134]) each, from one seed."""
    scene = render.make_scene()
    keys = jax.random.split(jax.random.PRNGKey(seed), len(PANELS))
    out = []
    for key, (title, n, rows, line, ball) in zip(keys, PANELS):
        lay = layouts.sample_layouts(key, np.array([n]), rows)
        cols = np.asarray(layouts.ball_columns(lay.columns))[0]
        hand = BASE if ball is None else int(cols[ball])
        img = render.render(scene, lay.columns[0], lay.keys[0], float(line), hand)
        out.append((title, np.asarray(img)))
    return out


def write_sheet(path, seed: int = 0) -> None:
    """Write the example sheet PNG to ``path`` atomically (checked before rendering)."""
    path = writable_path(path, "--out")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = sheet_images(seed)
    fig, axes = plt.subplots(6, 2, figsize=(11, 9.5))
    for ax, (title, img) in zip(axes.flat, frames):
        ax.imshow(img, cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"jcount synthetic iCub camera (40 x 134), seed {seed}", fontsize=11)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
