"""Where the dip at the main training's start comes from (skills 1-3 "close to 100 %"
through the main trainings is a precondition, decisions.md "Calibration"): Study 2's main
training, its first 150 iterations, from the seeds' pre-trained networks (the calibrated
defaults; the pre-training cache is used or filled), with Adam or SGD at the paper's
rates and at twice them, with skills 1-3 and none or one of the counting skills (which
sub-batch does it), with scheduled sampling (a share of the training sequences closed
loop, in the pre-training too: its own pre-trained networks), and with the defaults'
rates ramped up in steps (x0.1 for the
first 50 iterations, x0.3 for the next 50; each step a stage of its own, so Adam's state
starts fresh at each, and its evaluations use that stage's own fresh test layouts: an
approximation of a warm-up that needs no new config value).

    python experiments/main_start.py [--seeds 4] [--iterations 150] [--conv-bias-init 0.0]

The conv biases start at 0.0 unless told otherwise: the value its committed file was made
with, before the calibration's fourth phase chose -0.2 (main_dip.py measures the dip at
-0.2).

writes ``results/evidence/main-start.json``: per variant, the mean over seeds of
do-nothing's, recitation's and counting with pointing's number accuracy and pointing's
gesture accuracy at every
evaluation (every 50 iterations; 100 test layouts per skill and seed)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

import jcount
from jcount import studies
from jcount.config import before_phase5
from jcount.engine import cache, training
from jcount.runfolder.metrics import select

from _common import write_result

VARIANTS = {"adam x2 (the defaults)": {}, "adam x1": {"rate_scale": 1.0},
            "sgd x2": {"optimizer": "sgd"}, "sgd x1": {"optimizer": "sgd", "rate_scale": 1.0},
            "adam x2, ramped (x0.1, x0.3, then x1 of it)": {"ramp": (0.1, 0.3)},
            # the ablation: skills 1-3 with none or one of the counting skills
            "adam x2, skills 1-3 only": {"skills": ()},
            "adam x2, skills 1-3 + count_point": {"skills": ("count_point",)},
            "adam x2, skills 1-3 + count_nopoint": {"skills": ("count_nopoint",)},
            "adam x2, skills 1-3 + puppet": {"skills": ("puppet",)},
            # scheduled sampling (calibration phase 3) in the pre-training and the main
            # training: a tenth of the sequences closed loop
            "adam x2, mixed feedback (closed share 0.1)": {
                "pretraining": {"feedback": "mix", "closed_share": 0.1}}}
KEPT = ("do_nothing", "pointing", "recitation")
STEP = 50   # iterations per ramp step (one evaluation interval)


def compare(n_seeds: int, iterations: int, conv_bias_init: float = 0.0) -> dict:
    seeds = list(range(n_seeds))
    base = before_phase5(studies.study_config(2, "paper"))    # what it measured
    base = dataclasses.replace(base, network=dataclasses.replace(
        base.network, conv_bias_init=conv_bias_init))
    out = {"seeds": seeds, "iterations": iterations, "variants": {}}
    for name, values in VARIANTS.items():
        values = dict(values)
        ramp = values.pop("ramp", ())
        counting = values.pop("skills", None)
        trained = dataclasses.replace(base, **values.pop("pretraining", {}))
        params, _ = cache.pretrain(trained, seeds)
        cfg = dataclasses.replace(trained, test_batches=10, **values)
        main = dataclasses.replace(cfg.main, iterations=iterations)
        if counting is not None:
            main = dataclasses.replace(main, skills=KEPT + counting)
        stages = [dataclasses.replace(main, name=f"{main.name}{i}", iterations=STEP,
                                      eta_num=main.eta_num * f, eta_gest=main.eta_gest * f)
                  for i, f in enumerate(ramp)]
        stages.append(dataclasses.replace(main, iterations=iterations - STEP * len(ramp)))
        cfg = dataclasses.replace(cfg, main=main)
        t = time.time()
        _, m = training.train(cfg, seeds, params, stages=tuple(stages),
                              stage_offset=len(cfg.pretraining))
        # every stage's evaluations after its first point (the previous stage's last)
        accs, its, offset = [], [], 0
        for k, st in enumerate(stages):
            a, i = m[st.name]["accuracy"], m[st.name]["iterations"]
            first = 0 if k == 0 else 1
            accs.append(a[:, first:])
            its += [int(x) + offset for x in i[first:]]
            offset += st.iterations
        acc = np.concatenate(accs, axis=1)                # [seed, point, set, skill, n, metric]
        row = {s: [round(float(select(acc[:, p], skill=s, metric="gesture" if s == "pointing"
                                      else "number").mean()), 3) for p in range(acc.shape[1])]
               for s in ("do_nothing", "pointing", "recitation", "count_point")}
        out["variants"][name] = {"iterations": its, **row, "wall_s": round(time.time() - t, 1)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--conv-bias-init", type=float, default=0.0)
    ap.add_argument("--out", default="results/evidence/main-start.json")
    args = ap.parse_args()
    jcount.configure()
    result = compare(args.seeds, args.iterations, args.conv_bias_init)
    write_result(args.out, result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
