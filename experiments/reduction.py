"""Evidence for the batch reduction of the losses (decisions.md "Learning"): gesture
pre-training at the paper's rate (eta_gest 0.004), one seed, the batch's losses summed vs
averaged.

    python experiments/reduction.py [--iterations 2000] [--seed 0]

writes ``results/evidence/reduction.json``: pointing's gesture accuracy at every
evaluation and the per-sequence gesture loss over the first and last 50 iterations."""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

import jcount
from jcount import studies
from jcount.config import UNCALIBRATED, before_phase5
from jcount.engine import data, training
from jcount.runfolder.metrics import select

from _common import write_result


def compare(iterations: int, seed: int) -> dict:
    out = {"iterations": iterations, "seed": seed, "eta_gest": 0.004, "batch": 20}
    for reduction in ("sum", "mean"):
        cfg = before_phase5(studies.pretraining_config("paper", reduction=reduction,
                                                       **UNCALIBRATED))
        stage = dataclasses.replace(cfg.pretraining[0], iterations=iterations)
        cfg = dataclasses.replace(cfg, pretraining=(stage,))
        t = time.time()
        params = data.init_params(cfg, data.seed_keys([seed]))
        _, m = training.train(cfg, [seed], params, stages=(stage,), progress=True)
        m = m[stage.name]
        acc = m["accuracy"][0]                                     # [point, set, skill, n, metric]
        per_seq = m["loss"][0, :, 1] / (1.0 if reduction == "mean" else 20.0)
        out[reduction] = {
            "evaluated_at": m["iterations"].tolist(),
            "pointing_gesture_accuracy": np.round(
                select(acc, skill="pointing", metric="gesture").mean(-1), 4).tolist(),
            "do_nothing_gesture_accuracy": np.round(
                select(acc, skill="do_nothing", metric="gesture").mean(-1), 4).tolist(),
            "gesture_loss_per_sequence_first_50": round(float(per_seq[:50].mean()), 3),
            "gesture_loss_per_sequence_last_50": round(float(per_seq[-50:].mean()), 3),
            "wall_s": round(time.time() - t, 1),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/evidence/reduction.json")
    args = ap.parse_args()
    jcount.configure()
    result = compare(args.iterations, args.seed)
    write_result(args.out, result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
