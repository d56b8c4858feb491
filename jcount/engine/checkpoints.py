"""Checkpoints (architecture.md "The run"): a run's parameters, optimizer state and metrics
so far, saved atomically after a chunk (every ``training.CHECKPOINT_EVERY_S``) and
checked, on resume, against the run that wants them (format, config digest, seeds,
position, every shape)."""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError
from jcount.config import Config
from jcount.engine.programs import init_opt_state
from jcount.io import load_npz, save_npz
from jcount.model import network
from jcount.runfolder.metrics import empty_metrics


CHECKPOINT_FORMAT = 2   # 2: the optimizer's state


def flatten_params(params, prefix: str = "params") -> dict:
    """The leaves of ``params`` by their names in a file, as they are (arrays, or
    functions that make them: ``io.save_npz`` writes them one at a time)."""
    return {f"{prefix}/{layer}/{name}": a
            for layer, leaves in params.items() for name, a in leaves.items()}


def unflatten_params(arrays: dict, like, prefix: str = "params", where: str = "file"):
    out = {}
    for layer, leaves in like.items():
        out[layer] = {}
        for name, ref in leaves.items():
            key = f"{prefix}/{layer}/{name}"
            if key not in arrays:
                raise JcountError(f"{where} lacks {key}")
            a = arrays[key]
            if a.shape != ref.shape or a.dtype != ref.dtype:
                raise JcountError(f"{where}: {key} has shape {a.shape} {a.dtype}, "
                                  f"expected {ref.shape} {ref.dtype} (another config?)")
            out[layer][name] = jnp.asarray(a)
    return out


def param_shapes(cfg: Config, n_seeds: int):
    """The parameter pytree's shapes for ``n_seeds`` seeds, without computing it."""
    keys = jax.ShapeDtypeStruct((n_seeds, 2), jnp.uint32)
    return jax.eval_shape(jax.vmap(lambda k: network.init_params(k, cfg.network)), keys)


def opt_state_shapes(cfg: Config, n_seeds: int):
    """The optimizer state's shapes for ``n_seeds`` runs, without computing it."""
    return jax.eval_shape(lambda p: init_opt_state(cfg, p), param_shapes(cfg, n_seeds))


def _tree_key(prefix: str, path) -> str:
    return "/".join([prefix] + [str(getattr(k, "key", k)) for k in path])


class Checkpoint(NamedTuple):
    stage: int                          # index into the job's stages
    chunks: int                         # chunks of that stage done
    params: dict
    metrics: dict[str, dict[str, np.ndarray]]
    opt_state: dict = {}                # the optimizer's state within the stage


def write_checkpoint(path: Path, digest: str, seeds, ckpt: Checkpoint) -> None:
    """Write ``ckpt`` atomically, one array at a time (a leaf of its params or optimizer
    state may be a function that makes it: the host loop's runs in parts), so the
    write never holds a second copy of every run's state (0.7 GB at 30 runs)."""
    arrays = flatten_params(ckpt.params)
    arrays.update({_tree_key("opt", p): a
                   for p, a in jax.tree_util.tree_flatten_with_path(ckpt.opt_state)[0]})
    for stage, m in ckpt.metrics.items():
        arrays.update({f"metrics/{stage}/{k}": v for k, v in m.items()})
    arrays.update(format=np.int64(CHECKPOINT_FORMAT), digest=np.str_(digest),
                  seeds=np.asarray(seeds, np.int64), stage=np.int64(ckpt.stage),
                  chunks=np.int64(ckpt.chunks))
    save_npz(path, arrays)


def read_checkpoint(path: Path, digest: str, seeds, cfg: Config, stages) -> Checkpoint:
    """Load and check a checkpoint against the run that wants to resume from it."""
    z = load_npz(path, "checkpoint")
    where = f"checkpoint {path}"
    for k in ("format", "digest", "seeds", "stage", "chunks"):
        if k not in z:
            raise JcountError(f"{where} is not a jcount checkpoint (no {k!r})")
    if int(z["format"]) != CHECKPOINT_FORMAT:
        raise JcountError(f"{where} has format {int(z['format'])}, expected "
                          f"{CHECKPOINT_FORMAT}")
    if str(z["digest"]) != digest:
        raise JcountError(f"{where} belongs to another config (digest {z['digest']}, "
                          f"this run {digest})")
    if z["seeds"].tolist() != list(seeds):
        raise JcountError(f"{where} holds seeds {z['seeds'].tolist()}, this run asks for "
                          f"{list(seeds)}")
    stage, chunks = int(z["stage"]), int(z["chunks"])
    if not (0 <= stage < len(stages) and
            0 <= chunks <= stages[stage].iterations // cfg.eval_every):
        raise JcountError(f"{where} is at an impossible position (stage {stage}, "
                          f"chunk {chunks})")
    params = unflatten_params(z, param_shapes(cfg, len(seeds)), where=where)

    def opt_leaf(p, ref):
        key = _tree_key("opt", p)
        if key not in z:
            raise JcountError(f"{where} lacks {key} (the {cfg.optimizer} optimizer's "
                              f"state)")
        if z[key].shape != ref.shape or z[key].dtype != ref.dtype:
            raise JcountError(f"{where}: {key} has shape {z[key].shape} {z[key].dtype}, "
                              f"expected {ref.shape} {ref.dtype}")
        return jnp.asarray(z[key])
    opt_state = jax.tree_util.tree_map_with_path(opt_leaf, opt_state_shapes(cfg, len(seeds)))
    metrics = {}
    for s in stages:
        ref = empty_metrics(cfg, s, len(seeds))
        got = {k: z.get(f"metrics/{s.name}/{k}") for k in ref}
        if any(v is None for v in got.values()):
            continue
        for k, v in got.items():
            if v.shape != ref[k].shape:
                raise JcountError(f"{where}: metrics/{s.name}/{k} has shape {v.shape}, "
                                  f"expected {ref[k].shape}")
        metrics[s.name] = got
    return Checkpoint(stage, chunks, params, metrics, opt_state)
