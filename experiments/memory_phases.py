"""Where the whole paper's peak memory is reached (issue 34's "peak memory under 4 GB"):
``jcount paper``'s protocol in one process (``paper.run_paper``: the shared pre-training,
Studies 1, 2 and 3 with Study 3's length search in programs of two lengths and its
chosen length trained again), at the paper's shapes (30 seeds, the paper's test sets,
Adam per loss), with the iterations cut: each pre-training 200, Studies 1 and 2 300,
Study 3's coarse lengths 100, 150, ..., 450 (four programs of two), no fine lengths.
A thread reads the resident set every 3 ms and labels it with the phase the host is
in: the training function (``train_main``'s length, the pre-training, a study's
report) and, inside it, the step of ``training.run_stages`` (a chunk and its run
count, an evaluation, a shrink, the state's placing...). The shapes, not the lengths,
decide what is held: at b54309a this protocol peaked at 4.80 GB, at a length-search
program's start (``results/evidence/memory-phases.json``), and the whole paper at
c546290 (``results/bench/paper_e2e``'s run before a6b863a) at 4.94 GB (4.60 GiB).

    python experiments/memory_phases.py [--before DIR]

writes ``results/evidence/memory-phases.json``: per code, the peak resident memory
(VmHWM, in GB of 10^9 bytes), the wall time, the highest resident set of each phase,
and the phases at which the high-water mark rose last. With ``--before DIR`` (a
checkout of an earlier commit) the same protocol runs with that code too, and each
study's metrics are compared bit for bit."""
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
import dataclasses, json, sys, threading, time
from pathlib import Path
import jcount; jcount.configure()
JCOUNT = str(Path(jcount.__file__).parent)
import jax
from jcount import studies
from jcount.engine import cache, training
from jcount.findings import report
from jcount.studies import paper, run

phase, outer = ["start"], ["-"]
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024 / 1e9
rises, peak = [], {}
def sample():
    last = 0.0
    while True:
        hwm, rss, label = status("VmHWM:"), status("VmRSS:"), outer[0] + "/" + phase[0]
        peak[label] = max(peak.get(label, 0.0), rss)
        if hwm > last + 0.05:
            rises.append([round(time.time() - T0, 1), round(hwm, 2), label])
            last = hwm
        time.sleep(0.003)
def label(mod, name, what, box=phase):
    f = getattr(mod, name)
    def g(*a, **k):
        old = box[0]
        box[0] = what(a) if callable(what) else what
        try:
            return f(*a, **k)
        finally:
            box[0] = old
    setattr(mod, name, g)
for name in ("_evaluate_point", "_shrink", "_all_runs", "write_checkpoint", "place_runs",
             "make_runs", "init_opt_state", "test_sets", "training_sets"):
    if hasattr(training, name):
        label(training, name, name)
make_chunk = training.make_chunk
def chunk_of(*a, **k):
    chunk = make_chunk(*a, **k)
    calls = [0]
    def timed(*a, **k):
        old = phase[0]
        phase[0] = f"chunk{min(calls[0], 2)}[{jax.tree.leaves(a[0])[0].shape[0]} runs]"
        calls[0] += 1
        try:
            return jax.block_until_ready(chunk(*a, **k))
        finally:
            phase[0] = old
    return timed
training.make_chunk = chunk_of
label(run, "train_main", lambda a: f"main L={a[1].iterations}", outer)
label(cache, "pretrain", "pretraining", outer)
label(run, "_finish", "finish", outer)
label(report, "write_report", "report", outer)

pre = studies.pretraining_config("paper")
pre = dataclasses.replace(pre, pretraining=tuple(
    dataclasses.replace(s, iterations=200) for s in pre.pretraining))
configs = {}
for n in (1, 2, 3):
    c = studies.study_config(n, "paper")
    main = dataclasses.replace(c.main, iterations=300)
    if c.main.search is not None:
        main = dataclasses.replace(main, iterations=450, search=dataclasses.replace(
            c.main.search, lengths=tuple(range(100, 451, 50)), refine=0))
    configs[n] = dataclasses.replace(c, pretraining=pre.pretraining, main=main)
T0 = time.time()
threading.Thread(target=sample, daemon=True).start()
paper.run_paper(list(range(30)), sys.argv[1], "paper", configs=configs, pretraining=pre,
                progress=False)
top = sorted(peak.items(), key=lambda kv: -kv[1])[:15]
print(json.dumps({"jcount": JCOUNT, "wall_s": round(time.time() - T0, 1),
                  "peak_gb": round(status("VmHWM:"), 2), "last_rises": rises[-6:],
                  "highest_by_phase": {k: round(v, 2) for k, v in top}}))
"""


def _run(code: Path | None, out: str) -> dict:
    code = code or Path.cwd()          # ``python -c`` imports from its working folder
    env = dict(os.environ, PYTHONPATH=str(code), JCOUNT_CACHE=f"{out}-cache")
    done = subprocess.run([sys.executable, "-c", CHILD, out], check=True,
                          capture_output=True, text=True, env=env, cwd=code)
    row = json.loads(done.stdout.strip().splitlines()[-1])
    if Path(row.pop("jcount")).resolve() != (code / "jcount").resolve():
        raise SystemExit(f"the child imported another jcount than {code}'s")
    return row


def _same(a: Path, b: Path) -> bool:
    for f in sorted(a.glob("*/metrics.npz")):
        x, y = np.load(f), np.load(b / f.relative_to(a))
        if sorted(x.files) != sorted(y.files) or not all(
                np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f")
                for k in x.files):
            return False
    return bool(list(a.glob("*/metrics.npz")))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, help="a checkout of the code to compare with")
    ap.add_argument("--out", default="results/evidence/memory-phases.json")
    a = ap.parse_args()
    codes = {"this code": None} | ({"before": a.before.resolve()} if a.before else {})
    result = {"scale": "paper shapes, iterations cut (the docstring)", "seeds": 30}
    with tempfile.TemporaryDirectory() as tmp:
        outs = {name: Path(tmp) / f"paper{i}" for i, name in enumerate(codes)}
        for name, code in codes.items():
            result[name] = _run(code, str(outs[name]))
            print(name, result[name]["peak_gb"], "GB", flush=True)
        if a.before:
            result["bit_identical_to_before"] = _same(outs["this code"], outs["before"])
    write_result(a.out, result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
