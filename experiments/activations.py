"""Which activations let the paper's rates learn at the paper's pace (the paper tuned the
"type of activation function" but does not say which it chose). Both pre-trainings at the
paper's lengths and rates (the paper: after them the network points and recites "almost
perfectly"), for each choice:

    python experiments/activations.py [--seeds 1]

writes ``results/evidence/activations.json``: pointing's gesture accuracy and
recitation's number accuracy at the end of each pre-training, per activation choice."""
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

CHOICES = {  # (conv, hidden 3, hidden 4)
    "relu/relu/sigmoid": ("relu", "relu", "sigmoid"),
    "relu/sigmoid/sigmoid": ("relu", "sigmoid", "sigmoid"),
    "relu/tanh/tanh": ("relu", "tanh", "tanh"),
    "relu/tanh/sigmoid": ("relu", "tanh", "sigmoid"),
}


def compare(names, seeds) -> dict:
    out = {"seeds": list(seeds), "protocol": "both pre-trainings, paper scale"}
    for name in names:
        conv, h3, h4 = CHOICES[name]
        net = dataclasses.replace(UNCALIBRATED["network"], conv_activation=conv,
                                  hidden3_activation=h3, hidden4_activation=h4)
        cfg = before_phase5(studies.pretraining_config(
            "paper", **{**UNCALIBRATED, "network": net}))
        t = time.time()
        params = data.init_params(cfg, data.seed_keys(seeds))
        _, m = training.train(cfg, seeds, params, stages=cfg.pretraining, progress=True)
        res = {"wall_s": None}
        for stage in cfg.pretraining:
            acc = m[stage.name]["accuracy"]
            curve = lambda skill, metric, acc=acc: np.round(  # noqa: E731
                select(acc, skill=skill, metric=metric).mean(axis=(0, 2)), 4).tolist()
            res[stage.name] = {
                "evaluated_at": m[stage.name]["iterations"].tolist(),
                "pointing_gesture": curve("pointing", "gesture"),
                "do_nothing_gesture": curve("do_nothing", "gesture"),
                "recitation_number": curve("recitation", "number"),
                "loss_last_100": np.round(
                    np.mean(m[stage.name]["loss"][:, -100:], axis=(0, 1)), 3).tolist(),
            }
        res["wall_s"] = round(time.time() - t, 1)
        out[name] = res
        final = {k: (v["pointing_gesture"][-1], v["recitation_number"][-1])
                 for k, v in res.items() if isinstance(v, dict)}
        print(name, json.dumps(final), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--choices", nargs="*", default=list(CHOICES), choices=list(CHOICES))
    ap.add_argument("--out", default="results/evidence/activations.json")
    args = ap.parse_args()
    jcount.configure()
    result = compare(args.choices, range(args.seeds))
    write_result(args.out, result)


if __name__ == "__main__":
    main()
