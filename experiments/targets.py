"""Does the precision the gesture targets demand set the pace of gesture pre-training? The
paper's 2000 iterations at its rate, with the gesture targets (the 12 postures' joint
angles) scaled three ways: by the joint limits (decisions.md "The scene", the default), and
by the postures' own range per joint onto [0, 1] or onto [0.1, 0.9] (a min-max
normalisation of the collected data, which the paper may have used: it does not say). The
images, the hands and everything else stay as they are; the nearest-posture choice (the
closed loop and the gesture accuracy) uses the same scaled table as the targets. Evidence
for the pace question (docs/decisions.md, "Pre-training at the paper's pace"); it changes no
default.

    python experiments/targets.py [--seeds 4] [--iterations 2000]

writes ``results/evidence/targets.json``: per scaling, the distance between neighbouring
column postures, pointing's gesture accuracy at every evaluation (mean over the seeds),
per seed at the end, do-nothing's at the end, and the gesture loss per sequence."""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax.numpy as jnp
import numpy as np

import jcount
from jcount import studies
from jcount.config import UNCALIBRATED, before_phase5
from jcount.engine import data, training
from jcount.scene.skills import SKILLS
from jcount.runfolder.metrics import select
from jcount.scene import kinematics, postures, render

from _common import write_result


def _onto(table: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Each joint's column of ``table`` [12, 7] mapped linearly onto [lo, hi]."""
    low, high = table.min(0), table.max(0)
    return lo + (hi - lo) * (table - low) / (high - low)


def scalings() -> dict[str, np.ndarray]:
    """The gesture-target tables [12, 7] compared."""
    deg = postures.posture_table()
    return {"joint_limits": kinematics.scale_to_unit(deg),
            "posture_range_0_1": _onto(deg, 0.0, 1.0),
            "posture_range_0.1_0.9": _onto(deg, 0.1, 0.9)}


def scene_with(table: np.ndarray) -> render.Scene:
    """jcount's scene with the gesture targets ``table`` [12, 7] (one of ``scalings``)."""
    return render.make_scene()._replace(gestures=jnp.asarray(table, jnp.float32))


def run_sgd(cfg, stage, seeds, scene: render.Scene):
    """``stage`` for ``seeds`` with jcount's SGD and ``scene``'s gesture targets: the
    gesture accuracy on the standard test set [seed, point, skill], and the metrics."""
    params = data.init_params(cfg, data.seed_keys(seeds))
    _, m = training.train(cfg, seeds, params, stages=(stage,), progress=True, scene=scene)
    m = m[stage.name]
    return select(m["accuracy"], metric="gesture").mean(-1), m


def gesture_summary(acc: np.ndarray) -> dict:
    """Pointing's curve (mean over seeds) and final value per seed, do-nothing's final
    value per seed, from gesture accuracies [seed, point, skill]."""
    point = acc[:, :, SKILLS.index("pointing")]
    return {"pointing_gesture_accuracy": np.round(point.mean(0), 4).tolist(),
            "pointing_final_by_seed": np.round(point[:, -1], 4).tolist(),
            "do_nothing_final_by_seed": np.round(
                acc[:, -1, SKILLS.index("do_nothing")], 4).tolist()}


def measure(seeds, iterations: int, names=None) -> dict:
    base = before_phase5(studies.pretraining_config("paper", **UNCALIBRATED))
    stage = dataclasses.replace(base.pretraining[0], iterations=iterations)
    cfg = dataclasses.replace(base, pretraining=(stage,))
    out = {"iterations": iterations, "seeds": list(seeds), "eta_gest": stage.eta_gest,
           "batch": 20, "reduction": base.reduction}
    for name, table in scalings().items():
        if names and name not in names:
            continue
        scene = scene_with(table)
        d = np.linalg.norm(np.diff(table[:postures.BASE], axis=0), axis=-1)
        t = time.time()
        acc, m = run_sgd(cfg, stage, seeds, scene)
        out[name] = {
            "neighbour_distance": {"min": round(float(d.min()), 3),
                                   "max": round(float(d.max()), 3)},
            "evaluated_at": m["iterations"].tolist(),
            **gesture_summary(acc),
            "gesture_loss_per_sequence_last_50": round(
                float(np.nanmean(m["loss"][:, -50:, 1]) / 20.0), 4),
            "wall_s": round(time.time() - t, 1),
        }
        print(f"{name}: pointing {out[name]['pointing_final_by_seed']}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--only", default="", help="comma-separated scaling names")
    ap.add_argument("--out", default="results/evidence/targets.json")
    args = ap.parse_args()
    jcount.configure()
    names = [n for n in args.only.split(",") if n]
    result = measure(range(args.seeds), args.iterations, names)
    write_result(args.out, result)
    print(json.dumps({k: v for k, v in result.items() if not isinstance(v, dict)}))


if __name__ == "__main__":
    main()
