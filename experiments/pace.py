"""How fast pointing is learned: gesture pre-training at the paper's rate, run past the
paper's 2000 iterations, one seed.

    python experiments/pace.py [--iterations 6000] [--seed 0]

writes ``results/evidence/pace.json``: pointing's gesture accuracy every 50 iterations, and
at the end the per-step gesture accuracy, the per-numerosity sequence accuracy and what
the wrong steps pointed at (a neighbouring column, a farther one, base)."""
from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

import jcount
from jcount import studies
from jcount.config import UNCALIBRATED, before_phase5
from jcount.engine import data, learning, training
from jcount.scene.skills import SKILLS, nearest_posture
from jcount.runfolder.metrics import select
from jcount.scene import render
from jcount.scene.postures import BASE

from _common import write_result


def measure(iterations: int, seed: int) -> dict:
    cfg = before_phase5(studies.pretraining_config("paper", **UNCALIBRATED))
    stage = dataclasses.replace(cfg.pretraining[0], iterations=iterations)
    cfg = dataclasses.replace(cfg, pretraining=(stage,))
    p0 = data.init_params(cfg, data.seed_keys([seed]))
    params, m = training.train(cfg, [seed], p0, stages=(stage,), progress=True)
    m = m[stage.name]
    point = select(m["accuracy"][0], skill="pointing", metric="gesture").mean(-1)
    params = jax.tree.map(lambda a: a[0], params)
    scene = render.make_scene()
    test = data.test_sets(cfg, data.seed_keys([seed]), 0)["all"]
    ok, pairs = [], []
    for b in range(test.columns.shape[1]):
        lay = jax.tree.map(lambda a, b=b: a[0, b], test)
        batch = learning.Batch(lay, jnp.asarray([SKILLS.index("pointing")], jnp.int32))
        _, out = learning.losses(params, cfg.network, scene, batch)
        goal = learning.sequences(batch).targets.gesture
        got = nearest_posture(out.gesture, scene.gestures)
        ok.append(np.asarray(got == goal))
        pairs.append(np.stack([np.asarray(goal), np.asarray(got)], -1).reshape(-1, 2))
    ok = np.stack(ok)                                          # [batch, numerosity, step]
    pairs = np.concatenate(pairs)                              # (target, pointed) per step
    wrong = pairs[pairs[:, 0] != pairs[:, 1]]
    columns = wrong[(wrong[:, 0] < BASE) & (wrong[:, 1] < BASE)]
    off = np.abs(columns[:, 0] - columns[:, 1])
    errors = {"steps": len(pairs), "wrong": len(wrong),
              "column_for_column": len(columns), "off_by_1": int((off == 1).sum()),
              "off_by_2": int((off == 2).sum()), "off_by_more": int((off > 2).sum()),
              "base_for_column": int(((wrong[:, 0] < BASE) & (wrong[:, 1] == BASE)).sum()),
              "column_for_base": int(((wrong[:, 0] == BASE) & (wrong[:, 1] < BASE)).sum())}
    return {"seed": seed, "iterations": iterations,
            "evaluated_at": m["iterations"].tolist(),
            "pointing_gesture_accuracy": np.round(point, 4).tolist(),
            "final_per_step_accuracy": np.round(ok.mean((0, 1)), 3).tolist(),
            "final_by_numerosity": np.round(ok.all(-1).mean(0), 3).tolist(),
            "final_step_errors": errors}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=6000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/evidence/pace.json")
    args = ap.parse_args()
    jcount.configure()
    result = measure(args.iterations, args.seed)
    write_result(args.out, result)
    print(json.dumps({k: result[k] for k in ("final_per_step_accuracy",
                                              "final_by_numerosity",
                                              "final_step_errors")}))


if __name__ == "__main__":
    main()
