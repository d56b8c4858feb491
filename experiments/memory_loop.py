"""The host loop's peak memory (issue 34's "peak memory under 4 GB"), as a study's run
holds it: ``training.run_stages`` at the paper's shapes (30 seeds, Adam per loss, the
paper's test sets), a checkpoint after every chunk, short stages (chunks of 2
iterations). Three cases, each in a fresh process: a program of Study 3's search with
two lengths (60 runs; the shorter ends after one chunk, so the other runs train alone
after it), one length alone (30 runs), and Study 1's main training with its curves (30
runs). With ``--before DIR`` (a checkout of an earlier commit: ``git worktree add DIR
COMMIT``) each case runs again with that code, and each pair's networks and metrics are
compared bit for bit. The runs of the longer length in the two-length program are also
compared with the same length alone (one length per program, ``search.per_program =
1``, would give Study 3's runs bit for bit). The networks are given as ``train_main``
gives them to each code: one row per seed and each run's row in ``rows`` where
``run_stages`` takes it (a6b863a on), else each seed's row repeated for its runs.

    python experiments/memory_loop.py [--before DIR]

writes ``results/evidence/memory-loop.json``: per case and code, the peak resident
memory (VmHWM, in GB of 10^9 bytes) and the wall time."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from _common import write_result

CHILD = r"""
import dataclasses, inspect, json, sys, time
from pathlib import Path
import jcount; jcount.configure()
JCOUNT = str(Path(jcount.__file__).parent)
import jax, numpy as np
from jcount import studies
from jcount.engine import data, training
from jcount.studies import run, search

study, lengths, out = int(sys.argv[1]), tuple(map(int, sys.argv[2].split(","))), sys.argv[3]
cfg = dataclasses.replace(studies.study_config(study, "paper"), eval_every=2)
seeds = list(range(30))
if cfg.main.search:
    stage = search.program_stage(cfg.main, lengths)
else:
    stage = dataclasses.replace(cfg.main, iterations=lengths[-1])
runs = run.study_runs(stage, seeds)
params = data.init_params(cfg, data.seed_keys(seeds))
k = len(runs) // len(seeds)
kw = {}
if "rows" in inspect.signature(training.run_stages).parameters:
    kw["rows"] = np.repeat(np.arange(len(seeds)), k)       # as train_main gives them
else:                                                     # as train_main gave them
    params = jax.tree.map(lambda a: np.repeat(np.asarray(a), k, axis=0), params)
t = time.perf_counter()
p, m = training.run_stages(cfg, (stage,), len(cfg.pretraining), runs, params,
                           ckpt_path=Path(out + ".checkpoint.npz"), digest="memory",
                           progress=False, every_s=0.0, **kw)
wall = time.perf_counter() - t
arrays = {f"params/{a}/{b}": np.asarray(v) for a, leaves in p.items()
          for b, v in leaves.items()}
arrays.update({f"metrics/{k}": v for k, v in m[stage.name].items()})
np.savez(out, **arrays)
status = open("/proc/self/status").read()
print(json.dumps({"runs": len(runs), "wall_s": round(wall, 1), "jcount": JCOUNT,
                  "peak_gb": round(int(status.split("VmHWM:")[1].split()[0]) * 1024 / 1e9, 2)}))
"""

CASES = {"study3 program of two lengths": (3, "2,4"),
         "study3 one length": (3, "4"),
         "study1 main with curves": (1, "4")}


def _run(code: Path | None, study: int, lengths: str, out: str) -> dict:
    code = code or Path.cwd()          # ``python -c`` imports from its working folder
    env = dict(os.environ, PYTHONPATH=str(code))
    done = subprocess.run([sys.executable, "-c", CHILD, str(study), lengths, out],
                          check=True, capture_output=True, text=True, env=env, cwd=code)
    row = json.loads(done.stdout.strip().splitlines()[-1])
    if Path(row.pop("jcount")).resolve() != (code / "jcount").resolve():
        raise SystemExit(f"the child imported another jcount than {code}'s")
    return row


def _same(a: Path, b: Path, rows_a=None) -> bool:
    x, y = np.load(a), np.load(b)
    if sorted(x.files) != sorted(y.files):
        return False
    for k in x.files:
        u, v = x[k], y[k]
        if rows_a is not None:
            if k == "metrics/iterations":
                continue
            u = u[rows_a]
            if k.startswith("metrics/") and u.ndim > 1:      # the longer length's points
                u = u[:, :v.shape[1]]
        if not np.array_equal(u, v, equal_nan=u.dtype.kind == "f"):
            return False
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, help="a checkout of the code to compare with")
    ap.add_argument("--out", default="results/evidence/memory-loop.json")
    a = ap.parse_args()
    codes = {"this code": None} | ({"before": a.before.resolve()} if a.before else {})
    result = {"scale": "paper", "seeds": 30, "chunk_iterations": 2,
              "checkpoint": "after every chunk", "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        files = {}
        for name, (study, lengths) in CASES.items():
            row = {}
            for code_name, code in codes.items():
                out = f"{tmp}/{len(files)}.npz"
                row[code_name] = _run(code, study, lengths, out)
                files[name, code_name] = out
                print(name, code_name, row[code_name], flush=True)
            if a.before:
                row["bit_identical_to_before"] = _same(Path(files[name, "this code"]),
                                                       Path(files[name, "before"]))
            result["cases"][name] = row
        two = Path(files["study3 program of two lengths", "this code"])
        one = Path(files["study3 one length", "this code"])
        result["longer_length_in_two_equals_it_alone"] = _same(two, one,
                                                               rows_a=np.arange(1, 60, 2))
    print(json.dumps(result, indent=1))
    write_result(a.out, result)


if __name__ == "__main__":
    main()
