"""How the pace of gesture pre-training depends on its learning rate: pointing's gesture
accuracy after the paper's 2000 iterations at eta_gest = 0.004 x each factor, two seeds.
Evidence for the pace question (docs/decisions.md, "Pre-training at the paper's pace"); it
changes no default.

    python experiments/rate.py [--factors 1,2,4,8] [--seeds 2] [--iterations 2000]

writes ``results/evidence/rate.json``: per factor, pointing's gesture accuracy at every
evaluation (mean over the seeds), per seed at the end, and the share of single pointing
steps at the right posture."""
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


def measure(factors, seeds, iterations: int) -> dict:
    base = before_phase5(studies.pretraining_config("paper", **UNCALIBRATED))
    out = {"iterations": iterations, "seeds": list(seeds), "paper_eta_gest":
           base.pretraining[0].eta_gest, "batch": 20, "reduction": base.reduction}
    for f in factors:
        stage = dataclasses.replace(base.pretraining[0], iterations=iterations,
                                    eta_gest=base.pretraining[0].eta_gest * f)
        cfg = dataclasses.replace(base, pretraining=(stage,))
        t = time.time()
        params = data.init_params(cfg, data.seed_keys(seeds))
        _, m = training.train(cfg, seeds, params, stages=(stage,), progress=True)
        m = m[stage.name]
        point = select(m["accuracy"], skill="pointing", metric="gesture").mean(-1)  # [S, P]
        out[f"x{f:g}"] = {
            "eta_gest": stage.eta_gest,
            "evaluated_at": m["iterations"].tolist(),
            "pointing_gesture_accuracy": np.round(point.mean(0), 4).tolist(),
            "final_by_seed": np.round(point[:, -1], 4).tolist(),
            "gesture_loss_per_sequence_last_50": round(
                float(np.nanmean(m["loss"][:, -50:, 1]) / 20.0), 4),
            "wall_s": round(time.time() - t, 1),
        }
        print(f"x{f:g}: pointing {out[f'x{f:g}']['final_by_seed']}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--factors", default="1,2,4,8")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--out", default="results/evidence/rate.json")
    args = ap.parse_args()
    jcount.configure()
    factors = [float(x) for x in args.factors.split(",")]
    result = measure(factors, range(args.seeds), args.iterations)
    write_result(args.out, result)
    print(json.dumps({k: v for k, v in result.items() if not k.startswith("x")}))


if __name__ == "__main__":
    main()
