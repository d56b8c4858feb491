"""A run folder's files: ``config.toml`` (the config and its seeds), ``metrics.npz``
(every stage's metrics, ``runfolder.metrics``) and ``summary.json``; the one place that
writes each of them (``jcount report`` adds ``statistics.json``, ``report.md`` and
``figures/``)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jcount import JcountError
from jcount import config as config_mod
from jcount.config import Config
from jcount.io import atomic_path, json_safe, read_toml, save_npz
from jcount.scene.skills import SKILLS
from jcount.runfolder.metrics import METRICS, TEST_SETS


RUN_FILES = ("config.toml", "metrics.npz", "summary.json")


def run_config_toml(cfg: Config, seeds) -> str:
    return config_mod.to_toml(cfg) + f"\n[run]\nseeds = {list(seeds)}\n"


def read_run_config(path: Path) -> tuple[Config, list[int]]:
    """A run's ``config.toml``: its config and seeds."""
    if not path.exists():
        raise JcountError(f"{path} does not exist: nothing to resume")
    data = read_toml(path)
    run = data.pop("run", {})
    return config_mod.from_dict(data), list(run.get("seeds", []))


def write_metrics(path: Path, cfg: Config, seeds, metrics) -> None:
    arrays = {f"{stage}/{k}": v for stage, m in metrics.items() for k, v in m.items()}
    # what made them, so that a report refuses another run's config beside them
    arrays.update(seeds=np.asarray(seeds, np.int64), sets=np.array(TEST_SETS),
                  skills=np.array(SKILLS), metrics=np.array(METRICS),
                  stages=np.array([s.name for s in cfg.stages]),
                  config_digest=np.array(cfg.digest()))
    save_npz(path, arrays, compress=True)   # most of a length search's is NaN padding


def write_summary(path: Path, summary: dict) -> None:
    """``summary.json``: the run's (``run.run_study``, ``run.write_pretraining``) with the
    statistics ``jcount report`` refreshes in it."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(json_safe(summary), indent=2) + "\n")
