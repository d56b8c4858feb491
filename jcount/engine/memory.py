"""How much memory a sweep's program needs, and the refusal, before any compile, of one
that would not fit."""
from __future__ import annotations

import os
from pathlib import Path

import jax
import numpy as np

from jcount import JcountError
from jcount.config import Config
from jcount.model import network
from jcount.runfolder.metrics import TEST_SETS, empty_metrics
from jcount.scene import camera


def available_bytes() -> int:
    """Memory this process may still use (MemAvailable), or all of it."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


# A process with JAX, the scene and compiled programs (measured: ~1 GB before training).
BASE_BYTES = 1 << 30


def run_metrics_bytes(cfg: Config, stage) -> int:
    """One run's metric arrays of ``stage``, as ``metrics.empty_metrics`` makes them
    (every test set, skill, numerosity and metric; losses and drawn skills per
    iteration), so the model counts what the metrics file holds."""
    one = empty_metrics(cfg, stage, 1)            # a run's row of each [run, ...] array
    return sum(a.itemsize * int(np.prod(a.shape[1:])) for k, a in one.items()
               if k != "iterations")


def estimated_bytes(cfg: Config, n_runs: int) -> int:
    """Peak memory of a program of ``n_runs`` runs of ``cfg``: per run the parameters
    about six times (params, gradients, update, mask, checkpoint copies), its training
    set, its rendered test sets (all three) and its metrics, plus each device's working
    set for one run's iteration."""
    net = cfg.network
    params = 4 * (net.kernel ** 2 * net.filters + net.filters
                  + net.flat_size() * net.hidden3 + net.hidden3
                  + (net.hidden3 + 2 + net.hidden4 + 1) * net.hidden4
                  + (net.hidden4 + 1) * (network.N_WORDS + network.N_JOINTS))
    train = cfg.train_batches * 10 * (11 + 2) * 4
    metrics = sum(run_metrics_bytes(cfg, s) for s in cfg.stages)
    tests = len(TEST_SETS) * cfg.test_batches * 10 * camera.HEIGHT * camera.WIDTH * 4
    per_run = 6 * params + train + tests + metrics
    longest = max(s.n_sub_batches for s in cfg.stages) * 10
    working = 2 * longest * 15 * network.N_VARIANTS * net.hidden3 * 4 * 4
    return BASE_BYTES + n_runs * per_run + len(jax.devices()) * working


def check_study_memory(cfg: Config, seeds, limit: int | None = None) -> None:
    """Refuse, before anything is written or compiled, a study whose seeds would not fit
    in memory as one program (``estimated_bytes`` of its largest program: the seeds, times
    the lengths a length search trains at once)."""
    limit = available_bytes() if limit is None else limit
    stage = cfg.main
    per_seed = 1
    if stage is not None and stage.search:
        per_seed = (1 if stage.search.strategy == "bisect"
                    else stage.search.per_program or len(stage.search.lengths))
    need = estimated_bytes(cfg, len(seeds) * per_seed)
    if need > limit:
        runs = f" x {per_seed} lengths" if per_seed > 1 else ""
        raise JcountError(f"{len(seeds)} seeds{runs} of this study need about "
                          f"{need / 2**30:.1f} GB as one program, more than the "
                          f"{limit / 2**30:.1f} GB available: use fewer seeds (--seeds), "
                          f"or run them in parts (--first-seed)")


def check_memory(sweep, limit: int | None = None) -> None:
    """Refuse, before compiling, a group whose program would not fit in memory."""
    limit = available_bytes() if limit is None else limit
    for gi, g in enumerate(sweep.groups):
        need = estimated_bytes(g.config, len(g.points) * len(sweep.seeds))
        if need > limit:
            points = f"{len(g.points)} point" + "s" * (len(g.points) != 1)
            net = g.config.network
            raise JcountError(f"sweep {sweep.name}: group {gi} ({points} x "
                              f"{len(sweep.seeds)} seeds, Hidden 3 {net.hidden3}, Hidden 4 "
                              f"{net.hidden4}) needs about {need / 2**30:.1f} GB, more than "
                              f"the {limit / 2**30:.1f} GB available: use fewer seeds, fewer "
                              f"points per shape, or smaller widths")


