"""Where the dip at the main training's start comes from (skills 1-3 "close to 100 %"
through the main trainings is a precondition, design.md "Calibration"): Study 2's main
training, its first 150 iterations, from the seeds' pre-trained networks (the calibrated
defaults; the pre-training cache is used or filled), with Adam or SGD at the paper's
rates and at twice them.

    python experiments/main_start.py [--seeds 4] [--iterations 150]

writes ``results/evidence/main-start.json``: per variant, the mean over seeds of
do-nothing's and recitation's number accuracy and pointing's gesture accuracy at every
evaluation (every 50 iterations; 100 test layouts per skill and seed)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import jcount
from jcount import run, studies
from jcount.skills import SKILLS

from _common import write_result

VARIANTS = {"adam x2 (the defaults)": {}, "adam x1": {"rate_scale": 1.0},
            "sgd x2": {"optimizer": "sgd"}, "sgd x1": {"optimizer": "sgd", "rate_scale": 1.0}}


def compare(n_seeds: int, iterations: int) -> dict:
    seeds = list(range(n_seeds))
    base = studies.study_config(2, "paper")
    params, _ = run.pretrain(base, seeds)
    out = {"seeds": seeds, "iterations": iterations, "variants": {}}
    for name, values in VARIANTS.items():
        cfg = dataclasses.replace(base, test_batches=10, **values)
        main = dataclasses.replace(cfg.main, iterations=iterations)
        cfg = dataclasses.replace(cfg, main=main)
        t = time.time()
        with tempfile.TemporaryDirectory() as tmp:
            _, m = run.run_stages(cfg, (main,), len(cfg.pretraining), seeds, params,
                                  ckpt_path=Path(tmp) / "ckpt.npz", digest="evidence",
                                  progress=False)
        acc = m[main.name]["accuracy"][:, :, 0]           # [seed, point, skill, n, metric]
        row = {s: [round(float(acc[:, p, SKILLS.index(s), :, 2 if s == "pointing" else 0]
                               .mean()), 3) for p in range(acc.shape[1])]
               for s in ("do_nothing", "pointing", "recitation")}
        out["variants"][name] = {"iterations": m[main.name]["iterations"].tolist(), **row,
                                 "wall_s": round(time.time() - t, 1)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--out", default="results/evidence/main-start.json")
    args = ap.parse_args()
    jcount.configure()
    result = compare(args.seeds, args.iterations)
    write_result(args.out, result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
