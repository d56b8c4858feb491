"""The run (paper, "Training description"; design.md "The run").

A run is a list of stages for a set of seeds. All seeds are one program: the per-seed
functions (a chunk of ``eval_every`` SGD iterations as one ``lax.scan``; an evaluation on
a test set) are written once and batched over the seed axis inside one ``jax.jit``
(``over_seeds``: ``lax.map`` or ``jax.vmap``, chosen by measurement). Between chunks the
host evaluates, updates the progress bar and writes an atomic checkpoint, so a killed run
resumes where it stopped and ends bit-identical to an uninterrupted one (every step is a
pure function of the parameters, the iteration number and the seed's data).

The two pre-trainings are shared by every study: each seed's pre-trained network is saved
once in the cache (``$JCOUNT_CACHE``, default ``~/.cache/jcount``), keyed by the config
that made it, and reused.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError, evaluation, learning, network
from jcount import config as config_mod
from jcount.config import Config, StageConfig
from jcount.io import atomic_path, code_commit, read_toml
from jcount.scene import layouts, render
from jcount.scene.layouts import Layouts
from jcount.skills import COUNTING, SKILLS, skill_id

TEST_SETS = tuple(layouts.ROW_SETS)          # ("all", "close", "far")
CHECKPOINT_FORMAT = 2   # 2: the optimizer's state


class RunInterrupted(Exception):
    """Raised by ``stop_after`` (a test seam that stands for a kill after a checkpoint)."""


# ---------------------------------------------------------------------------------------
# Seeds and their data

class SeedKeys(NamedTuple):
    init: jax.Array       # [S, 2] network initialisation
    train: jax.Array      # [S, 2] training set
    test: jax.Array       # [S, 2] test sets (folded with the stage)
    schedule: jax.Array   # [S, 2] Study 3's skill draws (folded with the iteration)


def seed_keys(seeds) -> SeedKeys:
    """Each seed's keys, from ``PRNGKey(seed)`` alone: seed i is the same run whichever
    other seeds share its program."""
    roots = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, jnp.uint32))
    k = jax.vmap(lambda r: jax.random.split(r, 4))(roots)                 # [S, 4, 2]
    return SeedKeys(*(k[:, i] for i in range(4)))


def training_sets(cfg: Config, keys: SeedKeys) -> Layouts:
    """[S, train_batches, 10, 11]."""
    return _training_sets_fn(cfg.train_batches)(keys.train)


@functools.lru_cache(maxsize=8)
def _training_sets_fn(n: int):
    return jax.jit(jax.vmap(lambda k: layouts.dataset(k, n, "all")))


def test_sets(cfg: Config, keys: SeedKeys, stage_index: int) -> dict[str, Layouts]:
    """Fresh test sets of a stage (paper: "in each training session, we also produce a
    test set"): name -> [S, test_batches, 10, 11]."""
    return _test_sets_fn(cfg.test_batches)(keys.test, jnp.uint32(stage_index))


@functools.lru_cache(maxsize=8)
def _test_sets_fn(n: int):
    def one(k, stage_index):
        k = jax.random.fold_in(k, stage_index)
        ks = jax.random.split(k, len(TEST_SETS))
        return {name: layouts.dataset(ks[i], n, name) for i, name in enumerate(TEST_SETS)}
    return jax.jit(jax.vmap(one, (0, None)))


def init_params(cfg: Config, keys: SeedKeys):
    return _init_fn(network.shape_only(cfg.network))(keys.init)


@functools.lru_cache(maxsize=64)
def _init_fn(net):
    """One compiled initialisation per network shape (a sweep initialises many points)."""
    return jax.jit(jax.vmap(lambda k: network.init_params(k, net)))


# ---------------------------------------------------------------------------------------
# The jitted programs

def schedule_probs(schedule: jax.Array, iteration, length) -> jax.Array:
    """Study 3: (count_point, count_nopoint, puppet) probabilities at ``iteration`` of a
    training of ``length`` iterations; progress s = iteration / (length - 1) in [0, 1], so
    the first iteration draws from ``schedule[0]`` and the last from ``schedule[1]``."""
    s = iteration / jnp.maximum(length - 1, 1)
    return (1.0 - s) * schedule[0] + s * schedule[1]


def draw_counting_skill(key, schedule, iteration, length):
    """Study 3: the counting sub-batch's skill id at ``iteration`` of a training of
    ``length`` iterations, drawn from ``schedule_probs`` with the run's key."""
    counting = jnp.asarray([skill_id(s) for s in COUNTING], jnp.int32)
    p = schedule_probs(schedule, iteration, length)
    return counting[jax.random.choice(jax.random.fold_in(key, iteration), 3, p=p)]


class Knobs(NamedTuple):
    """Per-run network settings that a sweep traces, so that grid points differing in
    them share one program (leading run axis). A study passes its config's own."""
    acts: jax.Array      # [R, 3] int32 activations (conv, Hidden 3, Hidden 4), indices
                         # into config.ACTIVATIONS
    widths: jax.Array    # [R, 2] int32 Hidden 3 and Hidden 4 widths inside padded arrays


def config_knobs(cfg: Config, n_runs: int) -> Knobs:
    net = cfg.network
    acts = [config_mod.ACTIVATIONS.index(a) for a in
            (net.conv_activation, net.hidden3_activation, net.hidden4_activation)]
    return Knobs(jnp.tile(jnp.asarray(acts, jnp.int32), (n_runs, 1)),
                 jnp.tile(jnp.asarray([net.hidden3, net.hidden4], jnp.int32), (n_runs, 1)))


# What a sweep group may trace per run (``make_chunk``'s ``traced``).
TRACED = ("activations", "widths", "lengths")


def _run_network(net, knobs: Knobs, traced):
    """The network a run computes, and its update mask (a padded network)."""
    run_net = network.with_activations(net, knobs.acts) if "activations" in traced else net
    mask = network.width_mask(net, knobs.widths) if "widths" in traced else None
    return run_net, mask


def _program_network(net, traced):
    return network.shape_only(net) if "activations" in traced else net


def make_chunk(cfg: Config, stage: StageConfig, path: str = "local",
               batch: int | None = None, traced: frozenset = frozenset()):
    """The training program of ``stage`` (``_make_chunk``), keyed by what decides it: the
    rates are data, so configs that differ only in them (two studies, a sweep's points)
    share one compiled program."""
    if stage.lengths:
        traced = traced | {"lengths"}
    cfg = Config(network=_program_network(cfg.network, traced), reduction=cfg.reduction,
                 eval_every=cfg.eval_every, train_batches=cfg.train_batches,
                 feedback=cfg.feedback, optimizer=cfg.optimizer, momentum=cfg.momentum)
    stage = dataclasses.replace(stage, name="", iterations=cfg.eval_every, eta_num=0.0,
                                eta_gest=0.0, lengths=())
    return _make_chunk(cfg, stage, path, batch, frozenset(traced))


@functools.lru_cache(maxsize=32)
def _make_chunk(cfg: Config, stage: StageConfig, path: str, batch: int | None,
                traced: frozenset):
    """A jitted program: ``eval_every`` training iterations of ``stage`` for all runs (a
    run is a seed, or a seed and a length in a length search, or a sweep's grid point and
    seed; ``batch``: how the run axis is batched, see ``over_seeds``). ``traced``: which
    of ``TRACED`` the runs' ``Knobs`` and lengths set (a sweep group); else the config's.

    Returns ``chunk(params, opt_state, scene, train, start, etas, schedule_keys,
    schedule, lengths, knobs)`` -> ``(params, opt_state, losses [R, n, 2], skills [R, n,
    n_sub])``. A run past its own length (with ``stage.lengths`` or traced lengths) stays
    as it is (losses NaN, skills -1); with ``lax.map`` over the runs its iterations are
    skipped, not computed."""
    net, n_train = cfg.network, cfg.train_batches
    fixed = jnp.asarray([skill_id(s) for s in stage.skills], jnp.int32)
    per_run_lengths = "lengths" in traced

    def one_run(state, scene, train, start, etas, key, schedule, length, knobs):
        run_net, mask = _run_network(net, knobs, traced)

        def step(state, it):
            params, opt_state = state
            b = it % n_train
            lay = Layouts(train.columns[b], train.keys[b])
            skills = fixed
            if stage.schedule is not None:
                drawn = draw_counting_skill(key, schedule, it, length)
                skills = jnp.concatenate([fixed, drawn[None]])
            params, opt_state, ls = learning.train_step(
                params, opt_state, run_net, scene, learning.Batch(lay, skills), etas,
                train_number=stage.train_number, reduction=cfg.reduction, path=path,
                grad_mask=mask, optimizer=cfg.optimizer, momentum=cfg.momentum,
                feedback=cfg.feedback)
            return (params, opt_state), (jnp.stack([ls.number, ls.gesture]), skills)

        def frozen(state, it):
            return state, (jnp.full((2,), jnp.nan, jnp.float32),
                           jnp.full((stage.n_sub_batches,), -1, jnp.int32))

        def body(state, i):
            it = start + i
            if not per_run_lengths:
                return step(state, it)
            return jax.lax.cond(it < length, step, frozen, state, it)
        return jax.lax.scan(body, state, jnp.arange(cfg.eval_every))

    def chunk(params, opt_state, scene, train, start, etas, keys, schedule, lengths, knobs):
        def per_run(xs, shared):
            p, o, tr, eta, key, length, kn = xs
            scene, start, schedule = shared
            return one_run((p, o), scene, tr, start, eta, key, schedule, length, kn)
        (params, opt_state), (ls, skills) = over_seeds(
            per_run, (params, opt_state, train, etas, keys, lengths, knobs),
            (scene, start, schedule), batch)
        return params, opt_state, ls, skills
    return jax.jit(chunk)


def init_opt_state(cfg: Config, params):
    """A fresh optimizer state for every run of ``params`` (leading run axis)."""
    return jax.vmap(lambda p: learning.init_opt_state(p, cfg.optimizer, cfg.momentum))(params)


def make_evaluate(cfg: Config, batch: int | None = None, traced: frozenset = frozenset()):
    """The evaluation program (``_make_evaluate``); it depends on the network alone."""
    traced = frozenset(traced) & {"activations", "widths"}
    return _make_evaluate(_program_network(cfg.network, traced), batch, traced)


@functools.lru_cache(maxsize=32)
def _make_evaluate(net, batch: int | None, traced: frozenset):
    """A jitted program: accuracies [R, 6, 10, 5] of all runs on a test set, from its
    layouts and its rendered images (``render_tests``); a run whose ``mask`` is False is
    not evaluated (NaN)."""

    def one(params, scene, test, images, on, knobs):
        run_net, _ = _run_network(net, knobs, traced)
        nan = jnp.full((len(SKILLS), 10, len(evaluation.METRICS)), jnp.nan, jnp.float32)
        return jax.lax.cond(
            on, lambda: evaluation.evaluate(params, run_net, scene, test, images),
            lambda: nan)

    def evaluate(params, scene, test, images, mask, knobs):
        return over_seeds(lambda xs, sc: one(xs[0], sc, *xs[1:]),
                          (params, test, images, mask, knobs), scene, batch)
    return jax.jit(evaluate)


@functools.cache
def render_tests():
    """A jitted program: the ball images [R, n, 10, H, W] of every run's test set, drawn
    once per stage and reused at each of its evaluation points."""
    return jax.jit(lambda scene, test: over_seeds(
        lambda t, sc: evaluation.render_test(sc, t), test, scene))


# one contiguous shard per device (``jcount`` makes one CPU device per core, see
# ``jcount/__init__.py``), and each device maps over its seeds: ``lax.map`` one at a time
# (None), or ``jax.vmap`` over groups of this many. Measured on 2 CPU cores
# (docs/design.md): one device per core running one seed at a time is fastest; XLA's
# small matmuls gain little from its own threads, and vmap's batched temporaries do not
# fit the caches. Results agree either way (tested).
SEED_BATCH: int | None = None


def _map_seeds(f, xs, shared, batch):
    n = jax.tree.leaves(xs)[0].shape[0]
    g = lambda x: f(x, shared)
    if batch is None or batch <= 1:
        return jax.lax.map(g, xs)
    if batch >= n:
        return jax.vmap(g)(xs)
    return jax.lax.map(g, xs, batch_size=batch)


def _seed_mesh(n: int):
    devices = jax.devices()
    n_dev = min(len(devices), n)
    return jax.sharding.Mesh(np.asarray(devices[:n_dev]), ("seeds",)), n_dev


def place_runs(tree):
    """Put arrays with a leading run axis where ``over_seeds`` leaves its outputs (one
    contiguous shard per device), so that a program's first call sees the same input
    layout as the later ones and compiles once, not twice."""
    if not jax.tree.leaves(tree):            # e.g. plain SGD's empty state
        return tree
    n = jax.tree.leaves(tree)[0].shape[0]
    mesh, n_dev = _seed_mesh(n)
    if n_dev <= 1 or n % n_dev:
        return tree
    return jax.device_put(tree, jax.sharding.NamedSharding(
        mesh, jax.sharding.PartitionSpec("seeds")))


def over_seeds(f, xs, shared=(), batch: int | None = None):
    """``f(x, shared)`` for every seed's slice ``x`` of ``xs`` (leading seed axis), in one
    program: seeds sharded over the devices, ``shared`` replicated. A seed count that the
    devices do not divide is padded with copies of the last seed, dropped afterwards."""
    batch = SEED_BATCH if batch is None else batch
    n = jax.tree.leaves(xs)[0].shape[0]
    mesh, n_dev = _seed_mesh(n)
    if n_dev <= 1:
        return _map_seeds(f, xs, shared, batch)
    pad = -n % n_dev
    if pad:
        xs = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)]), xs)
    spec = jax.sharding.PartitionSpec("seeds")
    out = jax.shard_map(lambda x, s: _map_seeds(f, x, s, batch), mesh=mesh,
                        in_specs=(spec, jax.sharding.PartitionSpec()), out_specs=spec,
                        check_vma=False)(xs, shared)
    return jax.tree.map(lambda a: a[:n], out) if pad else out


# ---------------------------------------------------------------------------------------
# Metrics and checkpoints (plain numpy arrays, saved as .npz)

def eval_points(stage: StageConfig, eval_every: int) -> np.ndarray:
    return np.arange(0, stage.iterations + 1, eval_every)


def run_lengths(stage: StageConfig, n_runs: int) -> np.ndarray:
    """Each run's training length. Runs are seed-major (seed 0 at every length, then seed
    1, ...), so the contiguous shards of the devices get equal work when the shorter runs
    stop."""
    return np.tile(np.asarray(stage.run_lengths, np.int64), n_runs // len(stage.run_lengths))


def empty_metrics(cfg: Config, stage: StageConfig, n_seeds: int) -> dict[str, np.ndarray]:
    """A stage's metric arrays (``n_seeds``: runs), NaN where not (yet) evaluated."""
    points = eval_points(stage, cfg.eval_every)
    return {
        "iterations": points,
        "lengths": run_lengths(stage, n_seeds),
        # [seed, point, test set, skill, numerosity, metric]
        "accuracy": np.full((n_seeds, len(points), len(TEST_SETS), len(SKILLS), 10,
                             len(evaluation.METRICS)), np.nan, np.float32),
        "loss": np.full((n_seeds, stage.iterations, 2), np.nan, np.float32),
        "skills": np.full((n_seeds, stage.iterations, stage.n_sub_batches), -1, np.int8),
    }


def flatten_params(params, prefix: str = "params") -> dict[str, np.ndarray]:
    return {f"{prefix}/{layer}/{name}": np.asarray(a)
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


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def load_npz(path: Path, what: str, advice: str = "delete it to start over"
             ) -> dict[str, np.ndarray]:
    """The arrays of the .npz file at ``path``; a missing, truncated or foreign file is a
    ``JcountError`` naming it, with ``advice`` (what the user can do about it)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise ValueError("a single array, not an .npz archive")
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise JcountError(f"{what} {path} does not exist") from None
    except Exception as e:  # noqa: BLE001  (BadZipFile, ValueError, OSError, EOFError...)
        # numpy's own text may advise loading the file with pickles allowed: not ours
        raise JcountError(f"{what} {path} is corrupt, cut short or not a jcount .npz file "
                          f"({type(e).__name__}); {advice}") from None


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
    arrays = flatten_params(ckpt.params)
    arrays.update({_tree_key("opt", p): np.asarray(a)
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


# ---------------------------------------------------------------------------------------
# Running stages

def _progress(total: int, desc: str, enabled: bool, initial: int = 0):
    """A bar that starts at ``initial`` iterations (a resumed run's): they count toward
    the total, not toward the rate."""
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, desc=desc, unit="it", disable=not enabled,
                dynamic_ncols=True, smoothing=0.3)


def _accuracy_note(acc: np.ndarray, stage: StageConfig) -> str:
    """The bar's note: current accuracies (standard test set, mean over seeds) of the
    skills the stage is learning: pointing's gesture, recitation's and counting's number."""
    mean = lambda skill, metric: float(np.nanmean(acc[:, 0, SKILLS.index(skill), :, metric]))
    parts = [f"point {mean('pointing', 2):.2f}"]
    if stage.train_number:
        if "recitation" in stage.skills:
            parts.append(f"recite {mean('recitation', 0):.2f}")
        counting = [s for s in COUNTING if s in stage.skills or stage.schedule is not None]
        if counting:
            value = np.mean([mean(s, 0) for s in counting])
            parts.append(f"count {value:.2f}")
    return " ".join(parts)


def _evaluate_point(evaluate, params, scene, tests, images: dict, m: dict, point: int,
                    stage: StageConfig, eval_every: int, knobs: Knobs) -> None:
    """Fill ``m["accuracy"][:, point]`` for the runs still training at ``point`` (its
    iteration is at most their length): the standard test set always; close and far at
    every point if the stage asks, else at each run's last point. ``images``: the
    stage's rendered test sets, filled as each is first needed."""
    it = point * eval_every
    active = it <= m["lengths"]
    last = it == m["lengths"]
    for ti, name in enumerate(TEST_SETS):
        mask = active if (ti == 0 or stage.extra_sets_every_point) else last
        if mask.any():
            if name not in images:
                images[name] = render_tests()(scene, tests[name])
            m["accuracy"][:, point, ti] = np.asarray(
                evaluate(params, scene, tests[name], images[name], jnp.asarray(mask), knobs))


class RunPlan(NamedTuple):
    """A sweep group's per-run values (leading run axis), in place of its stages' own."""
    etas: dict[str, np.ndarray]      # stage name -> [R, 2] (eta_num, eta_gest)
    lengths: dict[str, np.ndarray]   # stage name -> [R] iterations of each run
    knobs: Knobs
    traced: frozenset                # which of TRACED vary


def stage_etas(cfg: Config, stage: StageConfig) -> tuple[float, float]:
    """The stage's (eta_num, eta_gest), times the config's one multiplier of all rates."""
    return stage.eta_num * cfg.rate_scale, stage.eta_gest * cfg.rate_scale


def run_stages(cfg: Config, stages, stage_offset: int, seeds, params, *,
               ckpt_path: Path, digest: str, resume: Checkpoint | None = None,
               progress: bool = True, stop_after: int | None = None, path: str = "local",
               seed_batch: int | None = None, plan: RunPlan | None = None,
               on_chunk=None, scene: render.Scene | None = None):
    """Train ``stages`` (indices ``stage_offset``.. into ``cfg.stages``, for the test-set
    keys) for ``seeds`` (one per run) from ``params``; checkpoint after every chunk.
    ``plan``: per-run rates, lengths and network settings (a sweep group).
    ``on_chunk(iterations_done)``: called after every chunk. ``scene``: in place of
    ``render.make_scene(cfg.targets)`` (an experiment's other gesture targets). Each
    stage starts with a fresh optimizer state. Returns ``(params, metrics)``, metrics per
    stage name."""
    keys = seed_keys(seeds)
    n = len(seeds)
    scene = render.make_scene(cfg.targets) if scene is None else scene
    train = training_sets(cfg, keys)
    seed_batch = SEED_BATCH if seed_batch is None else seed_batch
    traced = plan.traced if plan else frozenset()
    knobs = plan.knobs if plan else config_knobs(cfg, n)
    evaluate = make_evaluate(cfg, seed_batch, traced)
    metrics = dict(resume.metrics) if resume else {}
    first_stage, first_chunk = (resume.stage, resume.chunks) if resume else (0, 0)
    if resume:
        params = resume.params
    params = place_runs(params)
    total = sum(s.iterations for s in stages)
    done = sum(s.iterations for s in stages[:first_stage]) + first_chunk * cfg.eval_every
    chunks_run = 0
    bar = _progress(total, stages[first_stage].name, progress, initial=done)
    try:
        for si in range(first_stage, len(stages)):
            stage = stages[si]
            bar.set_description(stage.name)
            n_chunks = stage.iterations // cfg.eval_every
            tests = test_sets(cfg, keys, stage_offset + si)
            images = {}
            chunk = make_chunk(cfg, stage, path, seed_batch, traced)
            if plan:
                etas = jnp.asarray(plan.etas[stage.name], jnp.float32)
                lengths = np.asarray(plan.lengths[stage.name], np.int64)
            else:
                etas = jnp.broadcast_to(jnp.asarray(stage_etas(cfg, stage), jnp.float32),
                                        (n, 2))
                lengths = run_lengths(stage, n)
            schedule = jnp.asarray(stage.schedule if stage.schedule is not None
                                   else ((0.0, 0.0, 1.0),) * 2, jnp.float32)
            start_chunk = first_chunk if si == first_stage else 0
            opt_state = place_runs(resume.opt_state if resume and si == first_stage
                                   and start_chunk else init_opt_state(cfg, params))
            m = metrics.get(stage.name)
            if m is None or start_chunk == 0:
                m = empty_metrics(cfg, stage, n)
                m["lengths"] = lengths
                _evaluate_point(evaluate, params, scene, tests, images, m, 0, stage,
                                cfg.eval_every, knobs)
            metrics[stage.name] = m
            for c in range(start_chunk, n_chunks):
                start = c * cfg.eval_every
                params, opt_state, ls, skills = chunk(
                    params, opt_state, scene, train, jnp.int32(start), etas, keys.schedule,
                    schedule, jnp.asarray(lengths, jnp.int32), knobs)
                sl = slice(start, start + cfg.eval_every)
                m["loss"][:, sl] = np.asarray(ls)
                m["skills"][:, sl] = np.asarray(skills)
                _evaluate_point(evaluate, params, scene, tests, images, m, c + 1, stage,
                                cfg.eval_every, knobs)
                write_checkpoint(ckpt_path, digest, seeds,
                                 Checkpoint(si, c + 1, params, metrics, opt_state))
                bar.update(cfg.eval_every)
                bar.set_postfix_str(_accuracy_note(m["accuracy"][:, c + 1], stage))
                if on_chunk is not None:
                    on_chunk(cfg.eval_every)
                chunks_run += 1
                if stop_after is not None and chunks_run >= stop_after:
                    raise RunInterrupted(f"stopped after {chunks_run} chunks")
    finally:
        bar.close()
    return params, metrics


# ---------------------------------------------------------------------------------------
# The pre-training cache and studies

def cache_dir() -> Path:
    return Path(os.environ.get("JCOUNT_CACHE") or Path.home() / ".cache" / "jcount")


def _pretrained_dir(cfg: Config) -> Path:
    return cache_dir() / "pretrained" / cfg.pretraining_key()


def _seed_file(cfg: Config, seed: int) -> Path:
    return _pretrained_dir(cfg) / f"seed-{seed}.npz"


def _digest_of(*parts) -> str:
    return config_mod._digest([str(p) for p in parts])


def pretrain(cfg: Config, seeds, *, progress: bool = True, stop_after: int | None = None):
    """The pre-trained networks of ``seeds`` (params with a seed axis, and the metrics of
    the pre-training stages), from the cache, training the seeds it lacks."""
    seeds = [int(s) for s in seeds]
    missing = [s for s in seeds if not _seed_file(cfg, s).exists()]
    if missing:
        stages = cfg.pretraining
        digest = _digest_of(cfg.pretraining_key(), missing)
        ckpt_path = _pretrained_dir(cfg) / f"checkpoint-{digest}.npz"
        resume = (read_checkpoint(ckpt_path, digest, missing, cfg, stages)
                  if ckpt_path.exists() else None)
        params = init_params(cfg, seed_keys(missing))
        params, metrics = run_stages(cfg, stages, 0, missing, params, ckpt_path=ckpt_path,
                                     digest=digest, resume=resume, progress=progress,
                                     stop_after=stop_after)
        for i, s in enumerate(missing):
            arrays = flatten_params(jax.tree.map(lambda a, i=i: a[i], params))
            for stage, m in metrics.items():
                arrays.update({f"metrics/{stage}/{k}": (v[i] if k != "iterations" else v)
                               for k, v in m.items()})
            save_npz(_seed_file(cfg, s), arrays)
        ckpt_path.unlink(missing_ok=True)
    return load_pretrained(cfg, seeds)


def load_pretrained(cfg: Config, seeds):
    one = param_shapes(cfg, 1)
    one = jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape[1:], s.dtype), one)
    per_seed, metrics = [], {s.name: {} for s in cfg.pretraining}
    for s in seeds:
        path = _seed_file(cfg, s)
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


def study_runs(stage: StageConfig, seeds) -> list[int]:
    """The seed of every run of ``stage``: each seed once per length (seed-major)."""
    return [s for s in seeds for _ in stage.run_lengths]


def _run_dir_checkpoint(out: Path, cfg: Config, seeds) -> tuple[Path, str]:
    digest = _digest_of(out.resolve(), cfg.digest(), list(seeds))
    return cache_dir() / "runs" / digest / "checkpoint.npz", digest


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


def check_out_dir(out: Path, cfg: Config, seeds, resume: bool) -> None:
    """Before any compile: may this run write to ``out``, or resume the run there? A
    ``config.toml`` alone, left by a run that failed before its first checkpoint, holds
    nothing trained: a new run replaces it."""
    if out.exists() and not out.is_dir():
        raise JcountError(f"--out {out} is a file, not a folder")
    if (out / "summary.json").exists():
        advice = ("choose another --out, or delete the folder to run it again" if resume
                  else "choose another --out (or delete the folder to run it again)")
        raise JcountError(f"--out {out} already holds a complete run (summary.json); "
                          f"{advice}")
    if not resume:
        held = [f for f in RUN_FILES if (out / f).exists()]
        if held == ["config.toml"] and not _run_in_progress(out):
            return
        if held:
            raise JcountError(f"--out {out} holds a run in progress ({', '.join(held)}); "
                              f"pass --resume to continue it, or choose another --out")
        return
    old_cfg, old_seeds = read_run_config(out / "config.toml")
    if old_cfg != cfg or old_seeds != list(seeds):
        diff = [k for k, v in cfg.to_dict().items() if old_cfg.to_dict().get(k) != v]
        if old_seeds != list(seeds):
            diff.append(f"seeds {old_seeds} -> {list(seeds)}")
        raise JcountError(f"--resume: {out}/config.toml is a different run "
                          f"(differs in: {', '.join(diff)})")


def _run_in_progress(out: Path) -> bool:
    """Whether the run whose ``config.toml`` is in ``out`` has a checkpoint to resume (an
    unreadable config.toml counts as one: it is not ours to replace)."""
    try:
        cfg, seeds = read_run_config(out / "config.toml")
    except JcountError:
        return True
    return any(f.exists() for f in _search_files(_run_dir_checkpoint(out, cfg, seeds)[0]))


def run_study(cfg: Config, seeds, out: str | Path, *, resume: bool = False,
              progress: bool = True, stop_after: int | None = None) -> dict:
    """Pre-train (or load) ``seeds``, train the study's main stage, and write
    ``out/{config.toml, metrics.npz, summary.json}``. Returns the summary.
    ``stop_after`` chunks of the main training, raise ``RunInterrupted`` (a test seam)."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise JcountError("a run needs at least one seed")
    if cfg.main is None:
        raise JcountError("the config has no main training stage")
    out = Path(out)
    check_out_dir(out, cfg, seeds, resume)
    ckpt_path, digest = _run_dir_checkpoint(out, cfg, seeds)
    # a length search in programs keeps one checkpoint per program (``_train_lengths``)
    in_programs = bool(cfg.main.refine or cfg.main.lengths_per_program)
    ckpt = (read_checkpoint(ckpt_path, digest, study_runs(cfg.main, seeds), cfg, (cfg.main,))
            if resume and not in_programs and ckpt_path.exists() else None)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JcountError(f"--out {out} cannot be made: {e.strerror}") from None
    if not resume:
        with atomic_path(out / "config.toml") as tmp:
            tmp.write_text(run_config_toml(cfg, seeds))
    t0 = time.time()
    params, pre_metrics = pretrain(cfg, seeds, progress=progress)
    if in_programs:
        main = _length_search(cfg, seeds, params, ckpt_path, digest, resume=resume,
                              progress=progress, stop_after=stop_after)
    else:
        main = _train_main(cfg, cfg.main, seeds, params, ckpt_path, digest, ckpt,
                           progress=progress, stop_after=stop_after)
    metrics = {**pre_metrics, cfg.main.name: main}
    write_metrics(out / "metrics.npz", cfg, seeds, metrics)
    summary = summarize(cfg, seeds, metrics, wall_s=time.time() - t0)
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    for f in _search_files(ckpt_path):
        f.unlink(missing_ok=True)
    return summary


def _train_main(cfg: Config, stage: StageConfig, seeds, params, ckpt_path: Path,
                digest: str, ckpt: Checkpoint | None, **kw) -> dict[str, np.ndarray]:
    """The main training ``stage`` of every seed (every length of a length search, each
    from the same pre-trained network of its seed): the stage's metrics."""
    runs = study_runs(stage, seeds)
    k = len(runs) // len(seeds)
    if k > 1:
        params = jax.tree.map(lambda a: jnp.repeat(a, k, axis=0), params)
    _, metrics = run_stages(cfg, (stage,), len(cfg.pretraining), runs, params,
                            ckpt_path=ckpt_path, digest=digest, resume=ckpt, **kw)
    return metrics[stage.name]


def _search_files(ckpt_path: Path) -> list[Path]:
    """A run's files in its cache folder: the checkpoint, and a length search's programs'
    checkpoints and kept metrics (``checkpoint-*.npz``, ``part-*.npz``)."""
    folder = ckpt_path.parent
    return [ckpt_path] + (sorted(folder.glob("checkpoint-*.npz")) +
                          sorted(folder.glob("part-*.npz")) if folder.is_dir() else [])


def _programs(lengths, per_program: int) -> list[tuple[int, ...]]:
    """The lengths in programs of ``per_program`` each (0: all in one), in order."""
    k = per_program or len(lengths)
    return [tuple(lengths[i:i + k]) for i in range(0, len(lengths), k)]


def _train_lengths(cfg: Config, seeds, params, ckpt_path: Path, digest: str, phase: str,
                   lengths, *, resume: bool, progress: bool, stop_after: int | None,
                   done: list) -> dict[str, np.ndarray]:
    """The main training's runs of ``lengths`` (every seed at each), as programs of
    ``main.lengths_per_program`` lengths run one after another (memory: a program holds
    its runs' networks, optimizer states and test images). Each program's metrics are
    kept (``part-PHASE<i>.npz`` beside the checkpoint) when it ends, so a kill loses at
    most the program it was in; a resume skips the kept ones. ``done[0]``: chunks run so
    far in this call (``stop_after`` counts over all programs)."""
    stage = cfg.main
    folder = ckpt_path.parent
    count = lambda n: done.__setitem__(0, done[0] + 1)
    parts = []
    for i, group in enumerate(_programs(list(lengths), stage.lengths_per_program)):
        part = folder / f"part-{phase}{i}.npz"
        if resume and part.exists():
            parts.append(load_npz(part, "kept length-search metrics",
                                  "delete the run's cache folder to search again"))
            continue
        sub = dataclasses.replace(stage, lengths=group, iterations=group[-1], refine=0,
                                  lengths_per_program=0)
        sub_digest = _digest_of(digest, phase, group)
        sub_ckpt = folder / f"checkpoint-{phase}{i}.npz"
        ckpt = (read_checkpoint(sub_ckpt, sub_digest, study_runs(sub, seeds), cfg, (sub,))
                if resume and sub_ckpt.exists() else None)
        left = None if stop_after is None else stop_after - done[0]
        if left is not None and left <= 0:
            raise RunInterrupted(f"stopped after {done[0]} chunks")
        m = _train_main(cfg, sub, seeds, params, sub_ckpt, sub_digest, ckpt,
                        progress=progress, stop_after=left, on_chunk=count)
        save_npz(part, m)
        sub_ckpt.unlink(missing_ok=True)
        parts.append(m)
    return merge_parts(parts)


def _length_search(cfg: Config, seeds, params, ckpt_path: Path, digest: str, *,
                   resume: bool, progress: bool, stop_after: int | None):
    """A length search in programs of ``lengths_per_program`` lengths, coarse then fine
    where ``refine`` is set (``analysis.refine_lengths`` picks the fine lengths from the
    coarse means; they train from the same pre-trained networks, on the same training and
    test sets, as they would inside one program). Returns the main stage's metrics of
    every run (``merge_parts``)."""
    from jcount import analysis
    stage = cfg.main
    if not resume:
        for f in _search_files(ckpt_path):
            f.unlink(missing_ok=True)
    done = [0]
    kw = dict(resume=resume, progress=progress, stop_after=stop_after, done=done)
    coarse = _train_lengths(cfg, seeds, params, ckpt_path, digest, "coarse", stage.lengths,
                            **kw)
    if not stage.refine:
        return coarse
    run = analysis.Run(Path("."), cfg, list(seeds), {stage.name: coarse}, {})
    fine = analysis.refine_lengths({L: analysis.mean_counting(run, L) for L in run.lengths},
                                   stage.refine)
    if progress:
        what = fine if fine else "none (no neighbour of the closest brackets 70 %)"
        print(f"length search: coarse {list(stage.lengths)}, fine {what}", file=sys.stderr)
    if not fine:
        return coarse
    return merge_parts([coarse, _train_lengths(cfg, seeds, params, ckpt_path, digest,
                                               "fine", fine, **kw)])


def merge_parts(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The metrics of one stage's runs in several parts as one: the part with the most
    evaluation points first (the others are padded to it), then the others in order."""
    longest = max(range(len(parts)), key=lambda i: (len(parts[i]["iterations"]), -i))
    out = parts[longest]
    for i, p in enumerate(parts):
        if i != longest:
            out = merge_runs(out, p)
    return out


def merge_runs(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The metrics of one stage's runs ``a`` and, after them, ``b``'s (no longer than
    ``a``'s longest: padded to its evaluation points and iterations with NaN, -1)."""
    def pad(x, n, fill):
        width = [(0, 0)] * x.ndim
        width[1] = (0, n - x.shape[1])
        return np.pad(x, width, constant_values=fill)
    n_points, n_its = a["accuracy"].shape[1], a["loss"].shape[1]
    if b["accuracy"].shape[1] > n_points or not np.array_equal(
            a["iterations"][:len(b["iterations"])], b["iterations"]):
        raise ValueError("merge_runs: b's evaluation points are not a prefix of a's")
    return {"iterations": a["iterations"],
            "lengths": np.concatenate([a["lengths"], b["lengths"]]),
            "accuracy": np.concatenate([a["accuracy"], pad(b["accuracy"], n_points, np.nan)]),
            "loss": np.concatenate([a["loss"], pad(b["loss"], n_its, np.nan)]),
            "skills": np.concatenate([a["skills"], pad(b["skills"], n_its, -1)])}


def write_metrics(path: Path, cfg: Config, seeds, metrics) -> None:
    arrays = {f"{stage}/{k}": v for stage, m in metrics.items() for k, v in m.items()}
    arrays.update(seeds=np.asarray(seeds, np.int64), sets=np.array(TEST_SETS),
                  skills=np.array(SKILLS), metrics=np.array(evaluation.METRICS),
                  stages=np.array([s.name for s in cfg.stages]))
    save_npz(path, arrays)


def write_pretraining(out: str | Path, cfg: Config, seeds, metrics) -> dict:
    """Write the pre-training's ``config.toml``, ``metrics.npz`` and ``summary.json``
    (final accuracies of every skill after each pre-training, mean over seeds, and per
    seed) to ``out``, replacing an earlier pre-training summary there."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"seeds": len(seeds), "seed_list": list(seeds), "scale": cfg.scale,
               "pretraining_key": cfg.pretraining_key(), "commit": code_commit()}
    for s in cfg.pretraining:
        acc = metrics[s.name]["accuracy"]
        summary[s.name] = {
            "iterations": s.iterations,
            "number": final_accuracy(acc, 0), "gesture": final_accuracy(acc, 2),
            "number_by_seed": {k: np.round(acc[:, -1, 0, i, :, 0].mean(-1), 4).tolist()
                               for i, k in enumerate(SKILLS)},
            "gesture_by_seed": {k: np.round(acc[:, -1, 0, i, :, 2].mean(-1), 4).tolist()
                                for i, k in enumerate(SKILLS)},
        }
    with atomic_path(out / "config.toml") as tmp:
        tmp.write_text(run_config_toml(cfg, seeds))
    write_metrics(out / "metrics.npz", cfg, seeds, metrics)
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def final_accuracy(acc: np.ndarray, metric: int) -> dict[str, float]:
    """Mean over runs and numerosities at the last point, standard test set."""
    return _skill_means(acc[:, -1], metric)


def _skill_means(end: np.ndarray, metric: int) -> dict[str, float]:
    """``end``: [runs, sets, skills, numerosities, metrics] -> mean per skill (standard
    set)."""
    last = end[:, 0, :, :, metric]                                         # [R, 6, 10]
    return {s: round(float(np.mean(last[:, i])), 4) for i, s in enumerate(SKILLS)}


def peak_rss_bytes() -> int:
    """This process's peak resident memory so far."""
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux


def json_safe(x):
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def summarize(cfg: Config, seeds, metrics, wall_s: float | None = None) -> dict:
    """The run's summary: final accuracies (mean over seeds) at the end of the training,
    or, in a length search, of the chosen length (Study 3: the one closest to the
    children's 70 %), with the study's statistics (``jcount.analysis``)."""
    from jcount import analysis
    run = analysis.Run(Path("."), cfg, list(seeds), metrics, {})
    stats = analysis.study_statistics(run)
    length = stats["chosen_length"]
    end = run.main["accuracy"][run.runs_of(length), run.point_of(length)]
    summary = {
        "study": cfg.study, "seeds": len(seeds), "seed_list": list(seeds),
        "scale": cfg.scale, "iterations": cfg.main.iterations, "length": length,
        "config_digest": cfg.digest(), "commit": code_commit(),
        "final_number_accuracy": _skill_means(end, 0),
        "final_answer_accuracy": _skill_means(end, 1),
        "final_gesture_accuracy": _skill_means(end, 2),
        "pretraining": {
            s.name: {"number": final_accuracy(metrics[s.name]["accuracy"], 0),
                     "gesture": final_accuracy(metrics[s.name]["accuracy"], 2)}
            for s in cfg.pretraining},
    }
    for skill in COUNTING:
        summary[skill] = summary["final_number_accuracy"][skill]
    summary["statistics"] = analysis.headline(stats)
    if wall_s is not None:
        summary["wall_s"] = round(wall_s, 1)
        summary["peak_rss_gb"] = round(peak_rss_bytes() / 2 ** 30, 2)
        summary["devices"] = len(jax.devices())
    if any(math.isnan(v) for v in summary["final_number_accuracy"].values()):
        raise AssertionError("a final metric is NaN")
    return json_safe(summary)
