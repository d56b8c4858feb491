"""Keep a few seeds' final networks in a run folder (``RUN/networks/seed-N.npz``), so that
``jcount show RUN`` and ``jcount beyond``'s loaders find them on a fresh clone, whose
cache is empty.

    python experiments/keep_networks.py results/study2 --seeds 0

A seed whose final network is not in the cache is trained again, alone, from the run's
own config (its pre-training too, if the cache lacks it) into a scratch folder. Either
way the network is kept only if, evaluated on the main training's standard test set, it
gives the run's recorded final accuracies bit for bit (``beyond.final_networks``): it is
that run's network, or the script stops."""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

import jcount
from jcount import JcountError, beyond
from jcount.engine import cache
from jcount.engine.checkpoints import flatten_params
from jcount.findings import analysis
from jcount.io import save_npz
from jcount.studies import run


def keep(run_dir: str, seeds: list[int]) -> list[Path]:
    r = analysis.load_run(run_dir)
    beyond.check_run(r)
    unknown = sorted(set(seeds) - set(r.seeds))
    if unknown:
        raise JcountError(f"{run_dir} has no seed(s) {unknown}; its seeds: {r.seeds}")
    missing = cache.missing_final(r.config, seeds)
    if missing:
        with tempfile.TemporaryDirectory() as scratch:
            run.run_study(r.config, missing, Path(scratch) / "run", progress=True)
    params = beyond.final_networks(r, "", seeds=seeds)       # checked to be the run's
    written = []
    for i, s in enumerate(seeds):
        path = cache.kept_file(run_dir, s)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_npz(path, flatten_params(jax.tree.map(lambda a, i=i: np.asarray(a[i]), params)),
                 compress=True)
        written.append(path)
    return written


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = p.parse_args()
    jcount.configure()
    try:
        for path in keep(args.run_dir, args.seeds):
            print(f"wrote {path} ({path.stat().st_size / 2**20:.1f} MB)")
    except JcountError as e:
        print(f"keep_networks: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
