"""Calibration phase 5's table (sweeps/calibration5.toml; decisions.md "Calibration"): per
point of the knobs (trigger on-value x the recitation start's head-first length), the
mean over Studies 1 and 2's main trainings of its score ("kept") and the other
precondition scores, each seed's score the mean of its two studies; and the rule the
sweep file fixed before the run: the best of those on "kept" becomes the default if it
beats today's defaults (on-value 1.0, no head-first start) on it and its "precondition"
is no lower than theirs.

    python experiments/calibration5_table.py [--sweep sweeps/calibration5.toml]
        [--out results/sweeps/calibration5]

Writes ``OUT/combined.json`` and ``OUT/combined.md`` from the finished sweep's files."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from jcount import sweep as sweep_mod
from jcount.findings.analysis import mean_ci
from jcount.io import atomic_path, load_npz
from jcount.scene.skills import SKILLS
from jcount.runfolder.metrics import select

STUDY_AXIS = "main.skills"
SCORES = ("kept", "kept_lowest", "precondition", "pointing_first", "pointing_pre",
          "recitation_pre", "do_nothing_pre", "pointing_500")
DEFAULTS = {"network.trigger_value": 1.0, "recitation_pretraining.shared_warmup": 0}


def _at_end(z, stage: str, skill: str, metric: str) -> np.ndarray:
    """[runs] a stage's last evaluation, standard test set, mean over numerosities."""
    acc = np.asarray(z[f"{stage}/accuracy"])
    return select(acc[:, -1], metric=metric)[:, SKILLS.index(skill)].mean(-1)


def per_seed(out: Path, s) -> dict[int, dict[str, np.ndarray]]:
    """Each point's per-seed scores, from its group's file: the sweep's "kept" and
    "kept_lowest" (the main training's first 500 iterations), and the pre-training's
    precondition read where the pre-trainings end (the sweep's own "precondition" reads
    its last stage, here the main training's 500th iteration)."""
    rows = {}
    for gi, g in enumerate(s.groups):
        if not (out / "groups" / f"g{gi}.npz").exists():
            continue                               # not finished (yet): left out
        z = load_npz(out / "groups" / f"g{gi}.npz", "sweep group results")
        got = {name: np.asarray(z[f"score/{name}"]) for name in ("kept", "kept_lowest")}
        got["pointing_first"] = _at_end(z, "gesture_pretraining", "pointing", "gesture")
        got["pointing_pre"] = _at_end(z, "recitation_pretraining", "pointing", "gesture")
        got["recitation_pre"] = _at_end(z, "recitation_pretraining", "recitation", "number")
        got["do_nothing_pre"] = np.minimum(
            _at_end(z, "recitation_pretraining", "do_nothing", "number"),
            _at_end(z, "recitation_pretraining", "do_nothing", "gesture"))
        got["precondition"] = np.min([got[k] for k in ("pointing_first", "pointing_pre",
                                                       "recitation_pre", "do_nothing_pre")],
                                     axis=0)
        got["pointing_500"] = _at_end(z, "main", "pointing", "gesture")
        for name, a in got.items():
            a = a.reshape(len(g.points), len(s.seeds))
            for i, point in enumerate(g.points):
                rows.setdefault(point, {})[name] = a[i]
    return rows


def combined(s, rows) -> list[dict]:
    knobs = [a for a in s.axes if a != STUDY_AXIS]
    studies = {json.dumps(v): k for k, v in zip(("study1", "study2"), s.axes[STUDY_AXIS])}
    table = {}
    for point, values in enumerate(s.points):
        if point not in rows:
            continue
        key = tuple(values[a] for a in knobs)
        study = studies[json.dumps(list(values[STUDY_AXIS]))]
        table.setdefault(key, {})[study] = rows[point]
    out = []
    for key, by_study in table.items():
        if len(by_study) < 2:
            continue                               # a point with one study's runs alone
        row = dict(zip(knobs, key))
        for name in SCORES:
            both = np.mean([by_study[st][name] for st in ("study1", "study2")], axis=0)
            mean, half = mean_ci(both.astype(np.float64))
            row[name] = round(float(mean), 4)
            row[f"{name}_ci"] = round(float(half), 4)
            for st in ("study1", "study2"):
                row[f"{name}_{st}"] = round(float(np.mean(by_study[st][name])), 4)
        row["kept_per_seed"] = [round(float(x), 3) for x in np.mean(
            [by_study[st]["kept"] for st in ("study1", "study2")], axis=0)]
        pre = by_study["study1"]                   # one pre-training for both studies
        row["seeds_below_0.90"] = int(np.sum(np.minimum(pre["pointing_first"],
                                                        pre["pointing_pre"]) < 0.90))
        out.append(row)
    return sorted(out, key=lambda r: -r["kept"])


def decide(table: list[dict]) -> dict:
    today = next(r for r in table if all(r[k] == v for k, v in DEFAULTS.items()))
    best = table[0]
    adopt = best is not today and best["kept"] > today["kept"] \
        and best["precondition"] >= today["precondition"]
    return {"today": {k: today[k] for k in DEFAULTS}, "best": {k: best[k] for k in DEFAULTS},
            "adopt": bool(adopt),
            "why": ("the best point beats today's defaults on kept and keeps the "
                    "precondition" if adopt else
                    "today's defaults are the best point" if best is today else
                    "the best point's precondition is lower than today's")}


def markdown(table: list[dict], decision: dict) -> str:
    knobs = list(DEFAULTS)
    head = [*knobs, "kept (95 % CI)", "Study 1 / 2", "kept_lowest (Study 1 / 2)",
            "pointing at 500 (Study 1 / 2)", "precondition", "pointing after gesture / "
            "recitation pre-training", "seeds below 0.90 after either"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in table:
        lines.append("| " + " | ".join([
            *[str(r[k]) for k in knobs],
            f"{r['kept']:.3f} ± {r['kept_ci']:.3f}",
            f"{r['kept_study1']:.3f} / {r['kept_study2']:.3f}",
            f"{r['kept_lowest_study1']:.3f} / {r['kept_lowest_study2']:.3f}",
            f"{r['pointing_500_study1']:.3f} / {r['pointing_500_study2']:.3f}",
            f"{r['precondition']:.3f}",
            f"{r['pointing_first']:.3f} / {r['pointing_pre']:.3f}",
            str(r["seeds_below_0.90"])]) + " |")
    lines += ["", f"Decision: adopt = {decision['adopt']} ({decision['why']}); best "
                  f"{decision['best']}, today {decision['today']}."]
    return "\n".join(lines) + "\n"


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sweep", default="sweeps/calibration5.toml")
    p.add_argument("--out", default="results/sweeps/calibration5")
    args = p.parse_args()
    s = sweep_mod.load_sweep(args.sweep)
    out = Path(args.out)
    table = combined(s, per_seed(out, s))
    decision = decide(table)
    with atomic_path(out / "combined.json") as tmp:
        tmp.write_text(json.dumps({"table": table, "decision": decision}, indent=2) + "\n")
    with atomic_path(out / "combined.md") as tmp:
        tmp.write_text(markdown(table, decision))
    print(markdown(table, decision))


if __name__ == "__main__":
    main()
