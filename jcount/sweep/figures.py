"""A sweep's figures, from its table of points: the score along each axis, and a heatmap
over the two axes that move it most."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jcount.findings.plotting import pyplot
from jcount.sweep.results import importance, marginal
from jcount.sweep.spec import SCORES


def _label(v) -> str:
    return json.dumps(v) if isinstance(v, (list, dict)) else str(v)


def figures(sweep, table: list[dict], out: Path) -> list[str]:
    """Write ``axis_<name>.png`` per axis and ``heatmap.png``; returns the file names."""
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    score = SCORES[sweep.score]
    label = score.label
    lim = {"ylim": (0, 1.02)} if score.higher_is_better else {}
    names = []
    for axis in sweep.axes:
        m = marginal(sweep, table, axis)
        fig, ax = plt.subplots(figsize=(4.5, 3.2))
        x = np.arange(len(m["values"]))
        for r in table:  # every point, at its value of this axis
            i = [_label(v) for v in m["values"]].index(_label(r[axis]))
            ax.plot(i, r["mean"], ".", color="lightgrey", zorder=1)
        ax.plot(x, m["mean"], "o-", label="mean over the other axes", zorder=2)
        ax.plot(x, m["best"], "s--", label="best point", zorder=2)
        ax.set_xticks(x, [_label(v) for v in m["values"]], fontsize=8)
        ax.set(xlabel=axis, ylabel=label, **lim)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        name = f"axis_{axis.replace('.', '_')}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        names.append(name)
    ranked = sorted(importance(sweep, table).items(), key=lambda kv: -kv[1])
    if len(ranked) >= 2:
        a, b = ranked[0][0], ranked[1][0]
        va, vb = sweep.axes[a], sweep.axes[b]
        grid = np.full((len(va), len(vb)), np.nan)
        for i, x in enumerate(va):
            for j, y in enumerate(vb):
                rows = [r["mean"] for r in table if r[a] == x and r[b] == y]
                grid[i, j] = np.mean(rows)
        fig, ax = plt.subplots(figsize=(1.2 * len(vb) + 2.5, 0.8 * len(va) + 2))
        lo, hi = (0, 1) if score.higher_is_better else (np.nanmin(grid), np.nanmax(grid))
        im = ax.imshow(grid, vmin=lo, vmax=hi, aspect="auto",
                       cmap="viridis" if score.higher_is_better else "viridis_r")
        for i in range(len(va)):
            for j in range(len(vb)):
                dark = (grid[i, j] - lo) / ((hi - lo) or 1) < 0.6
                if not score.higher_is_better:
                    dark = not dark
                ax.text(j, i, f"{grid[i, j]:.3g}", ha="center", va="center",
                        color="white" if dark else "black", fontsize=8)
        ax.set_xticks(range(len(vb)), [_label(v) for v in vb], fontsize=8)
        ax.set_yticks(range(len(va)), [_label(v) for v in va], fontsize=8)
        ax.set(xlabel=b, ylabel=a, title="mean over the other axes")
        fig.colorbar(im, ax=ax, label=label)
        fig.tight_layout()
        fig.savefig(out / "heatmap.png", dpi=110)
        plt.close(fig)
        names.append("heatmap.png")
    return names
