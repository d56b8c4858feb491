"""A study run's figures (decisions.md "Studies"): the accuracy curves with their 95 % CI
bands, the skills 1-3 through the main training, the children, close vs far rows, set
size, Study 3's schedule and its length search; ``jcount report`` writes them beside
``report.md``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from jcount import reference
from jcount.findings import analysis
from jcount.findings.analysis import LABELS, Run
from jcount.findings.plotting import pyplot
from jcount.io import atomic_path
from jcount.runfolder.metrics import select
from jcount.scene import skills
from jcount.scene.skills import COUNTING, SKILLS

SHORT = skills.field_of("short", COUNTING)
COLORS = skills.field_of("colour", COUNTING)


def _band(ax, its, values, label, color, **kw):
    """Mean and 95 % CI band over seeds of ``values`` [seeds, points] (NaN skipped)."""
    ok = ~np.isnan(values).any(0)
    m, h = analysis.mean_ci(values[:, ok])
    if ok.sum() == 1:                  # evaluated at one point only (close/far at the end)
        ax.errorbar(its[ok], m, yerr=h, color=color, marker="o" if "ls" not in kw else "s",
                    capsize=4, ls="none", label=label)
        return
    ax.plot(its[ok], m, label=label, color=color, **kw)
    ax.fill_between(its[ok], m - h, m + h, color=color, alpha=0.2, lw=0)


def _curves(run: Run, length: int, metric: str, test_set: str = "all", ax=None, title=""):
    its, acc = run.curve(length, test_set, metric)
    for s in COUNTING:
        _band(ax, its, acc[:, :, SKILLS.index(s)], LABELS[s], COLORS[s])
    ax.set(xlabel="iteration", ylabel=f"{metric.replace('_', ' ')} accuracy", ylim=(0, 1.02),
           title=title)
    ax.grid(alpha=0.3)


def _bars(ax, values: dict[str, np.ndarray], title: str, extra: dict | None = None):
    names = list(values)
    ms, hs = zip(*(analysis.mean_ci(values[k]) for k in names))
    x = np.arange(len(names))
    width = 0.4 if extra else 0.7
    ax.bar(x - (width / 2 if extra else 0), ms, width, yerr=hs, capsize=4,
           color=[COLORS.get(k, "grey") for k in names], label="model")
    if extra:
        ax.bar(x + width / 2, [extra[k][0] for k in names], width,
               yerr=[extra[k][1] for k in names], capsize=4, color="lightgrey",
               edgecolor="black", label="children")
        ax.legend()
    ax.set_xticks(x, [SHORT.get(k, k).replace(" ", "\n") for k in names], fontsize=8)
    ax.set(ylim=(0, 1.05), ylabel="number accuracy", title=title)


def figures(run: Run, st: dict, out: Path) -> list[str]:
    """Write the study's figures to ``out``; returns their file names."""
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    names = []

    def save(fig, name):
        path = out / name
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
        plt.close(fig)
        names.append(name)

    for L in st["lengths"]:
        at = st["by_length"][str(L)]
        if "middle" not in at:         # evaluated at its end only (``search.curves``)
            continue
        fig, axes = plt.subplots(1, 4, figsize=(17, 3.8),
                                 gridspec_kw={"width_ratios": [2.2, 1, 1, 2.2]})
        _curves(run, L, "number", ax=axes[0], title="(a) number accuracy")
        axes[0].legend(fontsize=8)
        mid = at["middle_iteration"]
        _bars(axes[1], analysis._by_skill(run.accuracy(L, mid)), f"(b) at {mid}")
        _bars(axes[2], analysis._by_skill(run.accuracy(L)), f"(c) at {L}")
        _curves(run, L, "gesture", ax=axes[3], title="(d) gesture accuracy")
        fig.suptitle(f"Study {run.config.study}, L = {L}, {st['seeds']} seeds "
                     f"(mean, 95 % CI)")
        save(fig, f"accuracy_L{L}.png")

    L = st["chosen_length"]
    at = st["by_length"][str(L)]
    groups = analysis._by_skill(run.accuracy(L))
    kids = {s: (p, 1.96 * analysis.children_sd(p) / np.sqrt(reference.CHILDREN_N))
            for s, p in reference.CHILDREN.items()}
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    _bars(ax, groups, f"model (L = {L}) vs children (Alibali & DiRusso 1999)", kids)
    save(fig, "children.png")

    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    its, close = run.curve(L, "close")
    _, far = run.curve(L, "far")
    for s in ("count_point", "puppet"):
        i = SKILLS.index(s)
        _band(axes[0], its, close[:, :, i], f"{SHORT[s]}, close", COLORS[s])
        _band(axes[0], its, far[:, :, i], f"{SHORT[s]}, far", COLORS[s], ls="--")
    axes[0].set(xlabel="iteration", ylabel="number accuracy", ylim=(0, 1.02),
                title="(a) close (2 lowest rows) vs far (2 highest)")
    axes[0].legend(fontsize=8)
    for ax, s, tag in ((axes[1], "count_point", "(b)"), (axes[2], "puppet", "(c)")):
        i = SKILLS.index(s)
        vals = {"close": run.accuracy(L, test_set="close")[:, i],
                "far": run.accuracy(L, test_set="far")[:, i]}
        _bars(ax, vals, f"{tag} {SHORT[s]} at {L}")
    save(fig, "distance.png")

    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
    point = run.point_of(L)
    acc = select(run.main["accuracy"][run.runs_of(L), point])          # [S, 6, 10]
    for s in COUNTING:
        m, h = analysis.mean_ci(acc[:, SKILLS.index(s)])
        axes[0].errorbar(np.arange(1, 11), m, yerr=h, marker="o", capsize=3,
                         label=LABELS[s], color=COLORS[s])
    axes[0].set(xlabel="numerosity", ylabel="number accuracy", ylim=(0, 1.05),
                title=f"(a) by set size, at {L}")
    axes[0].legend(fontsize=8)
    width = 0.4
    for j, (part, sl) in enumerate((("small (1-5)", analysis.SMALL),
                                    ("large (6-10)", analysis.LARGE))):
        vals = acc[:, :, sl].mean(-1)
        ms, hs = zip(*(analysis.mean_ci(vals[:, SKILLS.index(s)]) for s in COUNTING))
        axes[1].bar(np.arange(3) + (j - 0.5) * width, ms, width, yerr=hs, capsize=4,
                    label=part, color=["lightsteelblue", "steelblue"][j])
    axes[1].set_xticks(np.arange(3), [SHORT[s] for s in COUNTING])
    axes[1].set(ylim=(0, 1.05), ylabel="number accuracy", title="(b) small vs large sets")
    axes[1].legend()
    save(fig, "set_size.png")

    fig, axes = plt.subplots(1, len(run.config.pretraining), figsize=(12, 3.5))
    for ax, stage in zip(np.atleast_1d(axes), run.config.pretraining):
        m = run.metrics[stage.name]
        its = m["iterations"]
        for skill, metric, color in (("do_nothing", "gesture", "grey"),
                                     ("pointing", "gesture", "tab:blue"),
                                     ("recitation", "number", "tab:red")):
            if skill in stage.skills:
                vals = select(m["accuracy"], skill=skill, metric=metric).mean(-1)
                _band(ax, its, vals, f"{skill} ({metric})", color)
        ax.set(xlabel="iteration", ylabel="accuracy", ylim=(0, 1.02), title=stage.name)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    save(fig, "pretraining.png")

    main = run.config.main
    if main.schedule is not None:
        fig, ax = plt.subplots(figsize=(5.5, 3.5))
        s = np.linspace(0, 1, 101)
        p = (1 - s)[:, None] * np.asarray(main.schedule[0]) + s[:, None] * np.asarray(
            main.schedule[1])
        for k, skill in enumerate(COUNTING):
            ax.plot(s, p[:, k], label=LABELS[skill], color=COLORS[skill])
        ax.set(xlabel="training progress s (iteration / (L - 1))", ylabel="probability",
               ylim=(0, 1), title="Study 3 schedule (paper Fig. 8)")
        ax.legend(fontsize=8)
        save(fig, "schedule.png")
    if len(st["lengths"]) > 1:
        fig, ax = plt.subplots(figsize=(5.5, 3.5))
        Ls = st["lengths"]
        ax.plot(Ls, [st["mean_counting_by_length"][str(x)] for x in Ls], "o-",
                label="model: mean of skills 4-6")
        ax.axhline(reference.CHILDREN_MEAN, color="black", ls=":", label="children: 70 %")
        ax.set(xlabel="training length L", ylabel="mean number accuracy", ylim=(0, 1),
               title=f"length search: chosen L = {L}")
        ax.legend(fontsize=8)
        save(fig, "length_search.png")
    return names
