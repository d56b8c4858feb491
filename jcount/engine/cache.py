"""The network cache (architecture.md "The run"): the two pre-trainings are shared by every
study, so each seed's pre-trained network is saved once in ``$JCOUNT_CACHE`` (default
``~/.cache/jcount``), keyed by the config that made it, and reused. Each seed's final
network of a study's main training (one length per seed: not a length search) is kept
there too, keyed by the study's config, so analyses of a run's networks never retrain."""
from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError
from jcount import config as config_mod
from jcount.config import Config
from jcount.engine.checkpoints import (flatten_params, param_shapes, read_checkpoint,
                                       unflatten_params)
from jcount.engine.data import init_params, seed_keys
from jcount.engine.training import run_stages
from jcount.io import exclusive, load_npz, save_npz
from jcount.runfolder.metrics import run_lengths


def cache_dir() -> Path:
    return Path(os.environ.get("JCOUNT_CACHE") or Path.home() / ".cache" / "jcount")


def _pretrained_dir(cfg: Config) -> Path:
    return cache_dir() / "pretrained" / cfg.pretraining_key()


def seed_file(cfg: Config, seed: int) -> Path:
    return _pretrained_dir(cfg) / f"seed-{seed}.npz"


def digest_of(*parts) -> str:
    """A short digest of ``parts`` (their str), for cache file and folder names."""
    return config_mod.hash_of([str(p) for p in parts])


def pretrain(cfg: Config, seeds, *, progress: bool = True, stop_after: int | None = None,
             on_chunk=None, clock: dict | None = None):
    """The pre-trained networks of ``seeds`` (params with a seed axis, and the metrics of
    the pre-training stages), from the cache, training the seeds it lacks
    (``on_chunk(iterations)`` after each of their chunks; ``clock``: ``training.timed``)."""
    seeds = [int(s) for s in seeds]
    missing = [s for s in seeds if not seed_file(cfg, s).exists()]
    if missing:
        digest = digest_of(cfg.pretraining_key(), missing)
        # one process trains a set of seeds at a time (a cluster's shards, other sets,
        # train beside each other); the other is refused, naming it
        with exclusive(_pretrained_dir(cfg) / f"checkpoint-{digest}.lock",
                       f"the cache's pre-training of seeds {_ranges(missing)} "
                       f"({_pretrained_dir(cfg)})"):
            _pretrain_missing(cfg, missing, digest, progress, stop_after, on_chunk, clock)
    return load_pretrained(cfg, seeds)


def _pretrain_missing(cfg: Config, missing, digest: str, progress, stop_after, on_chunk,
                      clock) -> None:
    # all made meanwhile by the process that held the lock, or none
    if any(not seed_file(cfg, s).exists() for s in missing):
        stages = cfg.pretraining
        ckpt_path = _pretrained_dir(cfg) / f"checkpoint-{digest}.npz"
        resume = (read_checkpoint(ckpt_path, digest, missing, cfg, stages)
                  if ckpt_path.exists() else None)
        params = init_params(cfg, seed_keys(missing))
        params, metrics = run_stages(cfg, stages, 0, missing, params, ckpt_path=ckpt_path,
                                     digest=digest, resume=resume, progress=progress,
                                     stop_after=stop_after, on_chunk=on_chunk, clock=clock)
        for i, s in enumerate(missing):
            arrays = flatten_params(jax.tree.map(lambda a, i=i: a[i], params))
            for stage, m in metrics.items():
                arrays.update({f"metrics/{stage}/{k}": (v[i] if k != "iterations" else v)
                               for k, v in m.items()})
            save_npz(seed_file(cfg, s), arrays)
        ckpt_path.unlink(missing_ok=True)


def _one_seed_shapes(cfg: Config):
    one = param_shapes(cfg, 1)
    return jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape[1:], s.dtype), one)


def final_file(cfg: Config, seed: int) -> Path:
    """Where seed ``seed``'s final network of ``cfg``'s main training is kept."""
    return cache_dir() / "final" / cfg.digest() / f"seed-{seed}.npz"


def keep_final(cfg: Config, seeds, params) -> None:
    """Keep each seed's final main-training network (``params`` with a seed axis)."""
    for i, s in enumerate(seeds):
        save_npz(final_file(cfg, int(s)),
                 flatten_params(jax.tree.map(lambda a, i=i: np.asarray(a[i]), params)))


# A run folder may keep a few of its seeds' final networks itself (``networks/``,
# ``experiments/keep_networks.py``), so that a fresh clone can watch them count.
KEPT = "networks"


def kept_file(run_dir: str | Path, seed: int) -> Path:
    return Path(run_dir) / KEPT / f"seed-{seed}.npz"


def final_path(cfg: Config, seed: int, run_dir: str | Path | None) -> Path:
    """Where seed ``seed``'s final network is: the cache, else the run folder's own."""
    path = final_file(cfg, seed)
    if not path.exists() and run_dir is not None and kept_file(run_dir, seed).exists():
        return kept_file(run_dir, seed)
    return path


def missing_final(cfg: Config, seeds, run_dir: str | Path | None = None) -> list[int]:
    return [int(s) for s in seeds if not final_path(cfg, int(s), run_dir).exists()]


def load_final(cfg: Config, seeds, rerun: str = "", run_dir: str | Path | None = None):
    """The final main-training networks of ``seeds`` (params with a seed axis), kept by
    the run that trained them in the cache, or in ``run_dir/networks/``; ``rerun``: the
    command that makes the missing ones, named in the error."""
    missing = missing_final(cfg, seeds, run_dir)
    if missing:
        where = cache_dir() / "final" / cfg.digest()
        kept = f" nor in {Path(run_dir) / KEPT}" if run_dir is not None else ""
        raise JcountError(
            f"the final networks of seeds {_ranges(missing)} are not in {where}{kept}"
            + (f"; make them with: {rerun}" if rerun else ""))
    one = _one_seed_shapes(cfg)
    paths = [final_path(cfg, int(s), run_dir) for s in seeds]
    per_seed = [unflatten_params(
        load_npz(p, "final network", "delete it and rerun the study to make it again"),
        one, where=f"final network {p}") for p in paths]
    return jax.tree.map(lambda *a: jnp.stack(a), *per_seed)


def _ranges(seeds) -> str:
    seeds = sorted(seeds)
    return (f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1))
            and len(seeds) > 1 else ", ".join(map(str, seeds)))


def load_pretrained(cfg: Config, seeds):
    one = _one_seed_shapes(cfg)
    per_seed, metrics = [], {s.name: {} for s in cfg.pretraining}
    for s in seeds:
        path = seed_file(cfg, s)
        z = load_npz(path, "pre-trained network",
                     "delete it and that seed is pre-trained again")
        per_seed.append(unflatten_params(z, one, where=f"pre-trained network {path}"))
        for stage in cfg.pretraining:
            for k in ("accuracy", "loss", "skills", "iterations"):
                metrics[stage.name].setdefault(k, []).append(z[f"metrics/{stage.name}/{k}"])
    params = jax.tree.map(lambda *a: jnp.stack(a), *per_seed)
    for stage, m in zip(cfg.pretraining, metrics.values()):
        m["iterations"] = m["iterations"][0]
        for k in ("accuracy", "loss", "skills"):
            m[k] = np.stack(m[k])
        m["lengths"] = run_lengths(stage, len(seeds))
    return params, metrics
