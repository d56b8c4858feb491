"""``jcount beyond``'s figures (decisions.md "Beyond the paper"): the puppet-incorrect
condition, the anatomy of the errors, Hidden 4's trajectories."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from jcount import beyond
from jcount.beyond import anatomy
from jcount.findings import analysis
from jcount.findings.plotting import pyplot
from jcount.io import atomic_path
from jcount.model import puppet
from jcount.scene import skills
from jcount.scene.skills import COUNTING

COLORS = skills.field_of("colour", COUNTING + ("recitation",))
SHORT = skills.field_of("short", COUNTING + ("recitation",))


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    pyplot().close(fig)


def puppet_figure(r: dict, ax=None) -> None:
    """Number accuracy, final answers right and final answers on the puppet's points,
    per puppet (correct, skip, double)."""
    plt = pyplot()
    ax = ax or plt.gca()
    whats = (("right", "number accuracy"), ("final", "final answer n"),
             ("follows", "final = puppet's points"))
    x = np.arange(len(puppet.ERRORS))
    for j, (what, label) in enumerate(whats):
        vals = [beyond.rate(r[f"puppet_{what}"][:, e], r["puppet_n"][:, e])
                for e in range(len(puppet.ERRORS))]
        ms, hs = zip(*(analysis.mean_ci(v[np.isfinite(v)]) for v in vals))
        ax.bar(x + (j - 1) * 0.27, ms, 0.27, yerr=hs, capsize=3, label=label)
    ax.set_xticks(x, ["correct puppet", "skips a ball", "points twice"])
    ax.set(ylim=(0, 1.05), ylabel="share of sequences (mean over seeds)",
           title="Counting with a puppet that errs")
    ax.legend(fontsize=8)


def anatomy_figure(r: dict, axes) -> None:
    """(a) the wrong sequences' word errors per condition; (b) in counting with pointing,
    the first pointing error by the words' error; (c) the lag between them."""
    ax = axes[0]
    rows = [r["word_errors"][:, i].sum(0) for i in range(len(COUNTING))]
    rows += [r["puppet_word_errors"][:, e].sum(0) for e in (1, 2)]
    names = [SHORT[s] for s in COUNTING] + ["puppet\nskips", "puppet\ntwice"]
    bottom = np.zeros(len(rows))
    shares = np.array([row / max(row.sum(), 1) for row in rows])
    for k, kind in enumerate(anatomy.WORD_ERRORS):
        ax.bar(names, shares[:, k], bottom=bottom, label=kind.replace("_", " "))
        bottom += shares[:, k]
    ax.set(ylabel="share of wrong sequences", title="What the words did")
    ax.tick_params(axis="x", labelsize=7)
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.15))
    ax = axes[1]
    cross = r["cross"].sum(0).astype(float)
    share = cross / np.maximum(cross.sum(1, keepdims=True), 1)
    ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(share.shape[1]), ["right"] + [k.replace("_", "\n")
                                                     for k in anatomy.WORD_ERRORS],
                  fontsize=6)
    ax.set_yticks(range(share.shape[0]), ["none"] + [k.replace("_", " ")
                                                    for k in anatomy.POINT_ERRORS],
                  fontsize=7)
    for (i, j), c in np.ndenumerate(cross):
        if c:
            ax.text(j, i, int(c), ha="center", va="center", fontsize=6,
                    color="white" if share[i, j] > 0.5 else "black")
    ax.set(title="First pointing error by words (with pointing)", xlabel="words")
    ax = axes[2]
    lags = r["lags"].sum(0)
    ax.bar(beyond.LAGS, lags / max(lags.sum(), 1), color="tab:blue")
    ax.set(xlabel="first wrong word - first pointing error (steps)",
           ylabel="share of sequences", title="When the words go wrong", xlim=(-3, 14.5))


def hidden4_figure(r: dict, axes, seed: int = 0) -> None:
    """(a) one seed's mean Hidden 4 state at each word, per skill, on components 1-2;
    (b) rho (word, component 1) per skill over seeds."""
    ax = axes[0]
    m = r["h4_means"][seed]
    for i, s in enumerate(beyond.PCA_SKILLS):
        ax.plot(m[i, :, 0], m[i, :, 1], "-o", ms=3, color=COLORS[s], label=SHORT[s])
        for w in (0, 4, 9):
            ax.annotate(str(w + 1), m[i, w, :2], fontsize=7, color=COLORS[s])
    ax.set(xlabel="component 1", ylabel="component 2",
           title=f"Hidden 4 at each word (seed index {seed})")
    ax.legend(fontsize=7)
    ax = axes[1]
    rho = r["h4_rho"]
    for i, s in enumerate(beyond.PCA_SKILLS):
        jitter = np.linspace(-0.15, 0.15, rho.shape[0])
        ax.plot(i + jitter, rho[:, i], "o", ms=3, color=COLORS[s], alpha=0.7)
    ax.set_xticks(range(len(beyond.PCA_SKILLS)), [SHORT[s] for s in beyond.PCA_SKILLS])
    ax.set(ylim=(-1.05, 1.05), ylabel="Spearman rho (word, component 1)",
           title="An ordered number line? (each seed)")
    ax.axhline(0, color="black", lw=0.5)


def figures(r: dict, st: dict, out: Path) -> list[str]:
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    puppet_figure(r, ax)
    _save(fig, out / "puppet_incorrect.png")
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), layout="constrained")
    anatomy_figure(r, axes)
    _save(fig, out / "error_anatomy.png")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    hidden4_figure(r, axes)
    _save(fig, out / "hidden4.png")
    return ["puppet_incorrect.png", "error_anatomy.png", "hidden4.png"]
