"""The specification curve of a multiverse (Simonsohn, Simmons & Nelson 2020), one panel
per finding: the universes sorted by the effect that decides the finding
(``effects.judge``), each with its interval and coloured by its verdict; under it a dot
matrix of each universe's knob values, so a reader sees which choice flips which
finding."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from jcount.findings.effects import RULES
from jcount.findings.plotting import pyplot
from jcount.io import atomic_path

HOLDS, FAILS = "#2a9d8f", "#e76f51"


def order_of(verdicts: list[dict]) -> list[int]:
    """The universes by their effect, smallest first (ties by their order)."""
    return sorted(range(len(verdicts)), key=lambda i: (verdicts[i]["effect"], i))


def knob_rows(knobs: list[dict]) -> list[tuple[str, object]]:
    """The dot matrix's rows: each knob's values in the order the universes first show
    them, knobs in the order they are named."""
    rows = []
    for k in dict.fromkeys(k for u in knobs for k in u):
        for v in dict.fromkeys(repr(u.get(k)) for u in knobs):
            rows.append((k, v))
    return rows


def draw(verdicts: dict[str, list[dict]], knobs: list[dict], path: str | Path,
         default: int | None = None, rules: dict | None = None) -> Path:
    """``verdicts[finding]``: one ``effects.judge`` dict per universe, in the order of
    ``knobs`` (each universe's knob values); ``default``: the index of today's
    defaults' universe (ringed). Writes the PNG at ``path``."""
    rules = rules or RULES
    plt = pyplot()
    names = list(verdicts)
    rows = knob_rows(knobs)
    n_u = len(knobs)
    fig, axes = plt.subplots(2, len(names), squeeze=False, sharex="col",
                             figsize=(3.2 * len(names) + 1.5, 3 + 0.22 * len(rows)),
                             gridspec_kw={"height_ratios": [3, max(1.0, 0.22 * len(rows))]})
    for c, name in enumerate(names):
        v = verdicts[name]
        order = order_of(v)
        top, dots = axes[0, c], axes[1, c]
        x = np.arange(n_u)
        eff = np.array([100 * v[i]["effect"] for i in order])
        lo = np.array([100 * v[i]["low"] for i in order])
        hi = np.array([100 * v[i]["high"] for i in order])
        colors = [HOLDS if v[i]["holds"] else FAILS for i in order]
        top.vlines(x, lo, hi, colors=colors, lw=1.5)
        top.scatter(x, eff, c=colors, s=22, zorder=3)
        if default is not None:
            at = order.index(default)
            top.scatter([at], [eff[at]], s=90, facecolors="none", edgecolors="k", zorder=4)
        top.axhline(0, color="0.6", lw=0.8)
        rule = rules.get(name)
        if rule is not None and rule.test == "equivalent":
            for m in (-100 * rule.margin, 100 * rule.margin):
                top.axhline(m, color="0.6", lw=0.8, ls="--")
        k, n = sum(bool(u["holds"]) for u in v), len(v)
        top.set_title(f"{name}: holds in {k} of {n}", fontsize=9)
        if c == 0:
            top.set_ylabel("effect (points)")
        for r, (knob, val) in enumerate(rows):
            has = [i for i, u in enumerate(order) if repr(knobs[u].get(knob)) == val]
            dots.scatter(has, [r] * len(has), s=10, c="k")
        dots.set_yticks(range(len(rows)))
        dots.set_yticklabels([f"{k} = {v}" for k, v in rows] if c == 0 else [],
                             fontsize=7)
        dots.set_ylim(max(len(rows), 1) - 0.5, -0.5)
        dots.set_xticks(x)
        dots.set_xticklabels([])
        dots.set_xlabel("universes, by effect", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
