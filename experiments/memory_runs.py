"""How a training program's memory grows with its runs (issue 34's "peak memory under 4
GB"): Study 3's main stage at the paper's scale (Adam per loss), R runs in one program as
a length search holds them (each run its network, Adam's moments and its own rendered
copy of the three test sets), a few short chunks and an evaluation on every test set,
each R in a fresh process. It changes no default.

    python experiments/memory_runs.py [--runs 30,60]

writes ``results/evidence/memory-runs.json``: per R, the resident memory after the
networks, states and test images are made, after the first chunk (its compile and first
call), and the process's peak."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

from _common import write_result

CHILD = r"""
import dataclasses, json, sys
import jcount; jcount.configure()
import jax, jax.numpy as jnp
from jcount import studies
from jcount.engine import data, programs
from jcount.engine.devices import place_runs
from jcount.scene import render

def status(field):
    text = open("/proc/self/status").read()
    return round(int(text.split(field + ":")[1].split()[0]) / 1e6, 2)   # kB -> GB

runs = int(sys.argv[1])
paper = studies.study_config(3, "paper")
cfg = dataclasses.replace(paper, eval_every=2)
stage = dataclasses.replace(cfg.main, search=None, iterations=100)
keys = data.seed_keys(range(runs))
params = place_runs(data.init_params(cfg, keys))
opt = place_runs(programs.init_opt_state(cfg, params))
train, scene = data.training_sets(cfg, keys), render.scene_of(cfg)
values = place_runs(programs.run_values(cfg, stage, runs))
tests = data.test_sets(cfg, keys, len(cfg.pretraining))
images = {k: programs.render_tests()(scene, t) for k, t in tests.items()}
jax.block_until_ready(images)
out = {"runs": runs, "states_and_images_gb": status("VmRSS"),
       "test_images_gb": round(sum(a.nbytes for a in images.values()) / 1e9, 2),
       "states_gb": round(sum(a.nbytes for a in jax.tree.leaves((params, opt))) / 1e9, 2)}
chunk = programs.make_chunk(programs.program(cfg, stage))
evaluate = programs.make_evaluate(cfg)
mask = jnp.ones((runs,), bool)
for c in range(3):
    params, opt, _, _ = chunk(params, opt, values, scene, train, keys.schedule,
                              jnp.int32(2 * c))
    jax.block_until_ready(params)
    if c == 0:
        out["after_first_chunk_gb"] = status("VmRSS")
    for k in tests:
        jax.block_until_ready(evaluate(params, scene, tests[k], images[k], mask,
                                       values.network))
out["peak_gb"] = status("VmHWM")
print(json.dumps(out))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="30,60")
    ap.add_argument("--out", default="results/evidence/memory-runs.json")
    a = ap.parse_args()
    rows = []
    for runs in (int(r) for r in a.runs.split(",")):
        done = subprocess.run([sys.executable, "-c", CHILD, str(runs)], check=True,
                              capture_output=True, text=True)
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print(rows[-1], flush=True)
    write_result(a.out, {"study": 3, "scale": "paper", "programs": rows})


if __name__ == "__main__":
    main()
