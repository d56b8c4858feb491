"""A sweep's scores as tables: each run's score, each point's mean and 95 % CI over
seeds, the best point, each axis's marginal and importance; and the reading of a
finished sweep's files (the notebook, the README)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from jcount import JcountError
from jcount.findings.analysis import mean_ci
from jcount.io import read_json
from jcount.scene.skills import SKILLS
from jcount.runfolder.metrics import select
from jcount.sweep.spec import KEPT, SCORES, Sweep

def point_scores(metrics: dict, stages: list[str], eval_every: int, score: str
                 ) -> np.ndarray:
    """[runs] the score of every run at its own end of the stage it reads (``Score``;
    ``stages``: the names of the stages run, in order)."""
    sc = SCORES[score]
    if sc.lowest_of:
        return np.min([point_scores(metrics, stages, eval_every, name)
                       for name in sc.lowest_of], axis=0)
    stage = stages[sc.stage]
    lengths = np.asarray(metrics[stage]["lengths"])
    if sc.window:
        acc = metrics[stage]["accuracy"]                     # [R, P, set, skill, n, metric]
        n = min(sc.window // eval_every, acc.shape[1] - 1)
        at = acc[:, 1:n + 1]
        low = np.min([select(at, metric=m)[:, :, SKILLS.index(s)].mean(-1)
                      for s, m in KEPT], axis=0)             # [R, n]
        return low.mean(axis=1) if sc.over_window == "mean" else low.min(axis=1)
    if sc.loss is not None:
        loss = metrics[stage]["loss"][..., sc.loss]          # [R, iterations]
        return np.asarray([loss[r, L - eval_every:L].mean() for r, L in enumerate(lengths)])
    acc = metrics[stage]["accuracy"]                         # [R, P, set, skill, n, metric]
    at = acc[np.arange(acc.shape[0]), lengths // eval_every]
    idx = [SKILLS.index(s) for s in sc.skills]
    return select(at, metric=sc.metric)[:, idx].mean(axis=(1, 2))



def point_table(sweep: Sweep, scores: dict, groups: dict | None = None) -> list[dict]:
    """One row per point: its values, mean score, 95 % CI over seeds, per-seed scores;
    with ``groups`` (each group's saved arrays), every score's mean over seeds too."""
    rows = [None] * len(sweep.points)
    for gi, sc in scores.items():
        g = sweep.groups[gi]
        for i, point in enumerate(g.points):
            mean, half = mean_ci(np.asarray(sc[i], np.float64))
            rows[point] = {"point": point, "group": gi, **sweep.points[point],
                           "mean": round(float(mean), 4), "ci_low": _round(mean - half),
                           "ci_high": _round(mean + half),
                           "per_seed": [round(float(x), 4) for x in sc[i]]}
            if groups is not None:
                z, n = groups[gi], len(sweep.seeds)
                rows[point]["scores"] = {
                    name: _round(np.mean(z[f"score/{name}"].reshape(-1, n)[i]))
                    for name in SCORES if f"score/{name}" in z}
    return rows


def _round(x) -> float | None:
    x = float(x)
    return round(x, 4) if math.isfinite(x) else None


def best_point(table: list[dict], score: str) -> dict:
    """The point of best mean score (the first of equals)."""
    sign = 1 if SCORES[score].higher_is_better else -1
    return max(table, key=lambda r: (sign * r["mean"], -r["point"]))



def marginal(sweep: Sweep, table: list[dict], axis: str) -> dict[str, list[float]]:
    """Per value of ``axis``: the mean score over the points with it, and the best."""
    out = {"values": [], "mean": [], "best": []}
    for v in sweep.axes[axis]:
        rows = [r["mean"] for r in table if r[axis] == v]
        out["values"].append(v)
        out["mean"].append(round(float(np.mean(rows)), 4))
        out["best"].append(round(float(np.max(rows)), 4))
    return out


def importance(sweep: Sweep, table: list[dict]) -> dict[str, float]:
    """How much each axis moves the score: the range of its marginal means."""
    return {a: round(float(np.ptp(marginal(sweep, table, a)["mean"])), 4)
            for a in sweep.axes}


def load_results(out: str | Path) -> tuple[dict, list[dict]]:
    """(summary, table of points) of a finished sweep in ``out``."""
    out = Path(out)
    for name in ("summary.json", "points.json"):
        if not (out / name).exists():
            raise JcountError(f"{out} holds no finished sweep ({name} is missing)")
    summary = read_json(out / "summary.json", "sweep summary")
    table = read_json(out / "points.json", "sweep table")
    return summary, table


def table_markdown(table: list[dict], axes, top: int | None = None,
                   higher_is_better: bool = True) -> str:
    """The points as a Markdown table, best first (``top``: only that many)."""
    sign = -1 if higher_is_better else 1
    rows = sorted(table, key=lambda r: (sign * r["mean"], r["point"]))[:top]
    head = ["point", *axes, "mean", "95 % CI", "per seed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        ci = ("n/a" if r["ci_low"] is None else f"{r['ci_low']:.3f} to {r['ci_high']:.3f}")
        lines.append("| " + " | ".join([str(r["point"]), *[str(r[a]) for a in axes],
                                        f"{r['mean']:.3f}", ci,
                                        ", ".join(f"{x:.3f}" for x in r["per_seed"])]) + " |")
    return "\n".join(lines)
