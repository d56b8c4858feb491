"""A universe's gate: the preconditions the paper states (SPEC 5a), read from its runs'
files, against the thresholds its file states (``spec.Gate``). Pointing after each
pre-training (the mean over seeds and every seed), recitation's and do-nothing's words
after the last, and calibration phase 5's "kept" over Studies 1 and 2 (the mean over the
main training's evaluations at 50..500 of the lowest of pointing's gesture and the two
skills' words, per seed, then over seeds). Nothing about skills 4-6 is read."""
from __future__ import annotations

import numpy as np

from jcount.runfolder.metrics import select
from jcount.sweep.results import point_scores


def readings(point, recite, idle) -> dict:
    """One pre-training's readings from its per-seed accuracies."""
    point, recite, idle = (np.asarray(x) for x in (point, recite, idle))
    return {"pointing": float(point.mean()), "pointing_lowest_seed": float(point.min()),
            "seeds_below_0_90": int((point < 0.9).sum()),
            "recitation": float(recite.mean()),
            "recitation_lowest_seed": float(recite.min()),
            "do_nothing": float(idle.mean()), "do_nothing_lowest_seed": float(idle.min())}


def pretraining_readings(run) -> dict:
    """Each pre-training stage's last evaluation of a study's run
    (``analysis.load_run``), standard test set, per seed: ``readings``."""
    out = {}
    for stage in run.config.pretraining:
        acc = run.metrics[stage.name]["accuracy"][:, -1]     # [seed, set, skill, n, metric]
        per = lambda skill, metric: select(acc, test_set="all", skill=skill,
                                           metric=metric).mean(-1)
        out[stage.name] = readings(per("pointing", "gesture"), per("recitation", "number"),
                                   per("do_nothing", "number"))
    return out


def kept(run) -> float:
    """Calibration phase 5's "kept" of a study's main training, mean over seeds."""
    stages = [s.name for s in run.config.stages]
    return float(np.mean(point_scores(run.metrics, stages, run.config.eval_every, "kept")))


def judge_gate(gate, pre: dict, kept_by_study: dict[int, float]) -> dict:
    """``{"admissible", "checks": [{"what", "value", "at_least", "ok"}]}`` of one
    universe: ``pre`` its ``pretraining_readings``, ``kept_by_study`` its Studies' kept."""
    checks = []
    for stage, r in pre.items():
        checks.append((f"{stage}: pointing (mean)", r["pointing"], gate.pointing))
        checks.append((f"{stage}: pointing (lowest seed)", r["pointing_lowest_seed"],
                       gate.pointing_seed))
    last = pre[list(pre)[-1]]
    checks.append(("recitation's words after the pre-training", last["recitation"],
                   gate.words))
    checks.append(("do-nothing's words after the pre-training", last["do_nothing"],
                   gate.words))
    checks.append(("kept: skills 1-3 through the first 500 main iterations, Studies "
                   + " and ".join(str(n) for n in sorted(kept_by_study)),
                   float(np.mean(list(kept_by_study.values()))), gate.kept))
    rows = [{"what": w, "value": v, "at_least": t, "ok": bool(v >= t)} for w, v, t in checks]
    return {"admissible": all(r["ok"] for r in rows), "checks": rows}
