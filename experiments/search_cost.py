"""What a run of Study 3's length search costs beside the same run alone:
the main training's chunk per run-iteration and the evaluation per run, for 30 seeds
alone (no traced lengths) and for a program of two lengths (60 runs, each run's
length traced, as ``search.per_program = 2`` runs them), measured in one process,
interleaved, so the ratio holds on a busy machine; and a checkpoint's write.

    python experiments/search_cost.py [--seeds 30] [--iterations 4] [--repeats 3]

writes ``results/evidence/search-cost.json``. Since the host drops finished runs (no
conditional in the program, ``training._shrink``), the search's case runs the
program of "alone, twice the runs" with other lengths; at 2a666c8 it ran the program
with a conditional around each step (2.0x a run alone per run-iteration, there)."""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import jcount
from jcount import studies
from jcount.config import LengthSearch
from jcount.engine import data, programs
from jcount.engine.checkpoints import Checkpoint, write_checkpoint
from jcount.scene import render

from _common import write_result


def _programs(cfg, stage, runs):
    keys = data.seed_keys(runs)
    params = data.init_params(cfg, keys)
    train = data.training_sets(cfg, keys)
    scene = render.scene_of(cfg)
    chunk = programs.make_chunk(programs.program(cfg, stage))
    opt = programs.init_opt_state(cfg, params)
    values = programs.run_values(cfg, stage, len(runs))
    knobs = values.network
    tests = data.test_sets(cfg, keys, len(cfg.pretraining))["all"]
    images = programs.render_tests()(scene, tests)
    evaluate = programs.make_evaluate(cfg)
    mask = jnp.ones((len(runs),), bool)

    def train_chunk(state, start):
        out = chunk(state[0], state[1], values, scene, train, keys.schedule,
                    jnp.int32(start))
        jax.block_until_ready(out)
        return out[:2]

    def evaluate_once(state):
        jax.block_until_ready(evaluate(state[0], scene, tests, images, mask, knobs))
    return (params, opt), train_chunk, evaluate_once


def measure(n_seeds: int, iterations: int, repeats: int) -> dict:
    paper = studies.study_config(3, "paper")
    seeds = list(range(n_seeds))
    big = 10 * iterations * (repeats + 2)         # no run stops inside the timed chunks
    alone = dataclasses.replace(paper.main, iterations=big, search=None)
    search = dataclasses.replace(paper.main, iterations=2 * big,
                                 search=LengthSearch((big, 2 * big)))
    cfg = dataclasses.replace(paper, eval_every=iterations, main=alone)
    cases = {"alone": (alone, seeds), "search of two lengths":
             (search, [s for s in seeds for _ in range(2)]),
             "alone, twice the runs": (alone, list(range(2 * n_seeds)))}
    built, first = {}, {}
    for name, (stage, runs) in cases.items():
        t = time.perf_counter()
        state, train_chunk, evaluate_once = _programs(cfg, stage, runs)
        state = train_chunk(state, 0)
        state = train_chunk(state, iterations)        # (sharded params: compiles again)
        evaluate_once(state)
        first[name] = time.perf_counter() - t
        built[name] = [state, train_chunk, evaluate_once, len(runs), 0.0, 0.0]
    for r in range(repeats):                          # interleaved
        for name, b in built.items():
            t = time.perf_counter()
            b[0] = b[1](b[0], (r + 2) * iterations)
            b[4] += time.perf_counter() - t
            t = time.perf_counter()
            b[2](b[0])
            b[5] += time.perf_counter() - t
    out = {"seeds": n_seeds, "iterations_per_chunk": iterations, "repeats": repeats,
           "cases": {}}
    for name, (state, _, _, runs, train_s, eval_s) in built.items():
        per_run_it = train_s / repeats / iterations / runs
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            write_checkpoint(Path(tmp) / "c.npz", "x", list(range(runs)),
                             Checkpoint(0, 1, state[0], {}, state[1]))
            ckpt = time.perf_counter() - t
        out["cases"][name] = {"runs": runs, "first_calls_s": round(first[name], 1),
                              "ms_per_run_iteration": round(1e3 * per_run_it, 2),
                              "seed_it_per_s": round(1 / per_run_it, 1),
                              "evaluation_s_per_run": round(eval_s / repeats / runs, 3),
                              "checkpoint_s": round(ckpt, 2)}
    a = out["cases"]["alone"]
    for name in ("search of two lengths", "alone, twice the runs"):
        s = out["cases"][name]
        out[f"{name} over alone"] = {
            "training": round(s["ms_per_run_iteration"] / a["ms_per_run_iteration"], 2),
            "evaluation": round(s["evaluation_s_per_run"] / a["evaluation_s_per_run"], 2)}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=30)
    p.add_argument("--iterations", type=int, default=4)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="results/evidence/search-cost.json")
    a = p.parse_args()
    jcount.configure()
    write_result(a.out, measure(a.seeds, a.iterations, a.repeats))


if __name__ == "__main__":
    main()
