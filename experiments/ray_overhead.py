"""What running through Ray costs (results/README.md "Speed"; jcount/cluster/): the quick
sweep (sweeps/quick.toml, one group) in this process, then through a local Ray cluster
of this machine's CPUs, with its one task holding every CPU (Ray's own overhead: worker
start, transfers, polling) and holding one (a local cluster of one-CPU workers, as the
tests use). Each from a fresh cache and output folder, one after another, in one run;
the ratios are the figures, the seconds belong to this machine.

    python experiments/ray_overhead.py [--sweep sweeps/quick.toml]

writes ``results/bench/ray.json``: wall seconds of each, their ratios to in-process, and
a projection of the paper's phase-1 grid (sweeps/phase1_pointing.toml) at 30 seeds on N
nodes of this kind, from this machine's in-process rate on that grid (its committed run,
results/sweeps/phase1_pointing/, where there is one)."""
from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import jcount
from jcount import sweep
from jcount.cluster import Cluster, connect
from jcount.sweep.runner import group_iterations

from _common import write_result


def timed(path, out, cluster=None) -> float:
    t = time.time()
    sweep.run_sweep(path, out, progress=False, cluster=cluster)
    return round(time.time() - t, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default="sweeps/quick.toml")
    ap.add_argument("--out", default="results/bench/ray.json")
    args = ap.parse_args()
    jcount.configure()
    import ray
    cpus = os.cpu_count()
    walls = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name, cluster in (("in_process", None),
                              (f"ray_1_task_of_{cpus}_cpus", Cluster(None, cpus, cpus)),
                              ("ray_1_task_of_1_cpu", Cluster(None, 1, cpus))):
            os.environ["JCOUNT_CACHE"] = str(tmp / name / "cache")
            if ray.is_initialized():
                ray.shutdown()
            if cluster is not None:
                connect(cluster)                  # the cluster's start is not timed
            walls[name] = timed(args.sweep, tmp / name / "out", cluster)
            print(name, walls[name], flush=True)
            shutil.rmtree(tmp / name)
    ray.shutdown()
    s = sweep.load_sweep(args.sweep)
    p1 = sweep.load_sweep("sweeps/phase1_pointing.toml")
    # one node's rate on the phase-1 grid: its committed run here (2 seeds), else the
    # quick sweep's (run-iterations per second, compiles included)
    done = Path("results/sweeps/phase1_pointing/summary.json")
    if done.exists():
        rate_from = str(done)
        rate = (sum(group_iterations(p1, g) for g in p1.groups)
                / json.loads(done.read_text())["wall_s"])
    else:
        rate_from = args.sweep
        rate = sum(group_iterations(s, g) for g in s.groups) / walls["in_process"]
    per_group = [len(g.points) * 30 * sum(st.iterations for st in g.config.stages)
                 for g in p1.groups]
    projection = {}
    for n in (1, 2, 3, 6):
        # one task per group, a node per task: the groups in rounds of n
        rounds = [per_group[i:i + n] for i in range(0, len(per_group), n)]
        projection[f"{n}_nodes_h"] = round(sum(max(r) for r in rounds) / rate / 3600, 1)
    result = {
        "sweep": args.sweep, "groups": len(s.groups), "cpus": cpus, "wall_s": walls,
        "ratio_to_in_process": {k: round(v / walls["in_process"], 2) for k, v in walls.items()},
        "phase1_at_30_seeds": {
            "groups": len(p1.groups), "run_iterations_per_group": per_group,
            "rate_run_it_per_s_of_one_node": round(rate, 1), "rate_from": rate_from,
            "note": "one Ray task per group, so more nodes than groups do not help",
            **projection},
    }
    write_result(args.out, result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
