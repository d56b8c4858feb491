"""The host loop (paper, "Training description"; architecture.md "The run"): stages trained
chunk by chunk for every run at once, evaluated between chunks, checkpointed after a
chunk every ``CHECKPOINT_EVERY_S`` seconds, with a progress bar; a killed run resumes
bit-identical to an uninterrupted one."""
from __future__ import annotations

import contextlib
import os
import time
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError
from jcount.config import Config, StageConfig
from jcount.engine.checkpoints import Checkpoint, write_checkpoint
from jcount.engine.data import init_params, seed_keys, test_sets, training_sets
from jcount.engine.devices import SEED_BATCH, make_runs, place_runs, take_runs
from jcount.engine.programs import (RunValues, init_opt_state, make_chunk,
                                    make_evaluate, program, render_tests, run_values)
from jcount.io import host_array
from jcount.platform import release_freed_memory
from jcount.runfolder.metrics import TEST_SETS, empty_metrics, select
from jcount.scene import render
from jcount.scene.skills import COUNTING


# The programs called so far in this process (``timed``: a first call compiles).
_CALLED: set[int] = set()


@contextlib.contextmanager
def timed(clock: dict | None, key: str, program=None):
    """Add the block's wall time to ``clock[key]`` (a run's time per kind of work:
    train, evaluate, render, checkpoint). A ``program``'s first call in this process
    goes to ``clock["first_calls"]`` instead: it compiles (or loads) the program, then
    runs it once. Callers block on the program's outputs inside the block."""
    t = time.perf_counter()
    yield
    first = program is not None and id(program) not in _CALLED
    if program is not None:
        _CALLED.add(id(program))
    if clock is not None:
        k = "first_calls" if first else key
        clock[k] = clock.get(k, 0.0) + time.perf_counter() - t


def clock_summary(clock: dict, wall_s: float) -> dict:
    """``clock`` for a summary: seconds per kind of work, "other" the rest of
    ``wall_s`` (the host's statistics and writing the run's files among it)."""
    out = {k: round(v, 1) for k, v in clock.items() if not k.startswith("_")}
    out["other"] = round(wall_s - sum(out.values()), 1)
    return out


# How often a run writes its checkpoint (after the first chunk that ends this long after
# the last write): each write of 30 runs' networks and Adam states is 0.7 GB, a few
# seconds, and a chunk of Study 3's search 30-60 s. A kill loses at most this much.
# ``$JCOUNT_CHECKPOINT_EVERY_S`` sets it (0: after every chunk; the tests, whose kills
# wait for a checkpoint, and Ray tasks started from them, inherit it).
CHECKPOINT_EVERY_S = 300.0


def checkpoint_every_s() -> float:
    text = os.environ.get("JCOUNT_CHECKPOINT_EVERY_S")
    if text is None:
        return CHECKPOINT_EVERY_S
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0:
        raise JcountError(f"$JCOUNT_CHECKPOINT_EVERY_S must be seconds >= 0, got {text!r}")
    return value


class RunInterrupted(Exception):
    """Raised by ``stop_after`` (a test seam that stands for a kill after a checkpoint)."""


def _progress(total: int, desc: str, enabled: bool, initial: int = 0):
    """A bar that starts at ``initial`` iterations (a resumed run's): they count toward
    the total, not toward the rate."""
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, desc=desc, unit="it", disable=not enabled,
                dynamic_ncols=True, smoothing=0.3)


def _accuracy_note(acc: np.ndarray, stage: StageConfig) -> str:
    """The bar's note: current accuracies (standard test set, mean over seeds) of the
    skills the stage is learning: pointing's gesture, recitation's and counting's number;
    none where no run was evaluated (a search's points between its lengths' ends)."""
    if np.isnan(acc[:, 0]).all():
        return ""
    mean = lambda skill, metric: float(np.nanmean(select(acc, skill=skill, metric=metric)))
    parts = [f"point {mean('pointing', 'gesture'):.2f}"]
    if stage.train_number:
        if "recitation" in stage.skills:
            parts.append(f"recite {mean('recitation', 'number'):.2f}")
        counting = [s for s in COUNTING if s in stage.skills or stage.schedule is not None]
        if counting:
            value = np.mean([mean(s, "number") for s in counting])
            parts.append(f"count {value:.2f}")
    return " ".join(parts)


def _evaluate_point(evaluate, live: _Live, scene, m: dict, point: int,
                    stage: StageConfig, eval_every: int, clock: dict | None = None) -> None:
    """Fill ``m["accuracy"][:, point]`` for the runs still training at ``point`` (its
    iteration is at most their length): the standard test set always; close and far at
    every point if the stage asks, else at each run's last point. A search that keeps
    the chosen length's curves alone (``search.curves = "chosen"``) evaluates each run
    at its last point only, every set. A set evaluated at every point is drawn when
    first needed and kept for the stage (``live.images``); one evaluated at its runs'
    last points alone is drawn for the runs ending there and dropped (a run's last
    point comes once), so a search's images are never all held."""
    it = point * eval_every
    lengths = m["lengths"][live.rows]
    active, last = it <= lengths, it == lengths
    ends_only = stage.search is not None and stage.search.curves == "chosen"
    if last.any() and not last.all():
        release_freed_memory()     # runs end here: their last sets and their leaving
    for ti, name in enumerate(TEST_SETS):
        every = not ends_only and (ti == 0 or stage.extra_sets_every_point)
        mask = active if every else last
        if not mask.any():
            continue
        rows, params, test, net = live.rows, live.params, live.tests[name], live.values.network
        if every:
            if name not in live.images:
                with timed(clock, "render", render_tests()):
                    live.images[name] = render_tests()(scene, test)
                    live.images[name].block_until_ready()
            drawn = live.images[name]
        else:
            if not mask.all():
                pick = np.flatnonzero(mask)
                rows, mask = rows[pick], mask[pick]
                params, test, net = (take_runs(t, pick) for t in (params, test, net))
            with timed(clock, "render", render_tests()):
                drawn = render_tests()(scene, test)
                drawn.block_until_ready()
        with timed(clock, "evaluate", evaluate):
            m["accuracy"][rows, point, ti] = np.asarray(
                evaluate(params, scene, test, drawn, jnp.asarray(mask), net))
        del drawn, params, test      # not held while the next set is drawn


class _Live(NamedTuple):
    """What a stage's host loop holds of the runs still training (``rows``: their
    positions among the stage's runs, in order): their networks, optimizer states,
    traced values, training sets, schedule keys, test sets and the images of the sets
    evaluated at every point (filled as each is first needed). A run that has reached
    its length (a search's shorter lengths) leaves it (``_shrink``, to ``_Ended``): the
    programs are given the others alone, with no conditional in them, and no copy of
    every run's state is made while they train. (Taking the live runs out of every
    run's arrays and putting them back after each chunk held four copies of the
    states at once: a two-length program of Study 3 at the paper's shapes peaked at
    8.6 GB, 5.2 now, ``results/evidence/memory-loop.json``. The conditional the program
    held before ran a run of the search at half the speed of a run alone:
    ``experiments/search_cost.py``.)"""
    rows: np.ndarray
    params: dict
    opt_state: dict
    values: RunValues
    train: object
    schedule_keys: jax.Array
    tests: dict
    images: dict

    def take(self, keep: np.ndarray) -> _Live:
        """These runs' ``keep`` (positions into ``rows``), placed on the devices."""
        return _Live(self.rows[keep], *(take_runs(t, keep) for t in self[1:]))


class _Ended(NamedTuple):
    """The final networks (numpy) of runs that left ``_Live``. Their optimizer states
    are not kept: nothing trains them again, so a checkpoint writes zeros in their
    rows (a resumed run drops them before its first chunk)."""
    rows: np.ndarray
    params: dict


def _split_in_place(tree: dict, keep: np.ndarray, gone: np.ndarray | None) -> dict:
    """Replace each array of the dict tree ``tree``, in place, one at a time, by its runs
    ``keep`` (placed on the devices); return the runs ``gone`` of each (numpy; nothing
    where ``gone`` is None), in a tree of the same shape. Each array of every run is
    dropped as soon as it is split, so the runs are never held twice over (the
    caller's tree is the only holder of its arrays: a chunk's outputs)."""
    out = {}
    for k, a in tree.items():
        if isinstance(a, dict):
            out[k] = _split_in_place(a, keep, gone)
            continue
        if gone is not None:
            out[k] = host_array(a[gone])
        tree[k] = take_runs(a, keep)
        del a
    return out


def _shrink(live: _Live, ended: list, active: np.ndarray) -> _Live:
    """Move the runs of ``live`` not in ``active`` (run positions) to ``ended`` and
    return the others. The networks and optimizer states (the largest arrays) are
    split array by array in place (``_split_in_place``: ``live``'s trees are changed),
    so the state of every run and that of the runs that stay are not held at once;
    the smaller fields are taken as ``_Live.take`` takes them."""
    stays = np.isin(live.rows, active)
    keep, gone = np.flatnonzero(stays), np.flatnonzero(~stays)
    ended.append(_Ended(live.rows[gone], _split_in_place(live.params, keep, gone)))
    _split_in_place(live.opt_state, keep, None)
    rest = _Live(live.rows, {}, {}, *live[3:]).take(keep)
    return rest._replace(params=live.params, opt_state=live.opt_state)


def _all_runs(live: _Live, ended: list, field: str, n: int, lazy: bool = False):
    """Every run's ``field`` (``params`` or ``opt_state``) tree: the live runs' and the
    ended ones', leaf by leaf. ``lazy``: each leaf a function that makes it (a
    checkpoint writes one leaf at a time), else arrays placed on the devices. Rows
    of a field an ended run does not keep (``opt_state``) are zeros (``_Ended``)."""
    tree = getattr(live, field)
    if not ended:
        return tree
    parts = [(e.rows, e.params) for e in ended] if field == "params" else []
    parts.append((live.rows, tree))

    def leaf(*leaves):
        def make():
            out = np.zeros((n,) + leaves[0].shape[1:], leaves[0].dtype)
            for (rows, _), a in zip(parts, leaves):
                out[rows] = host_array(a)
            return out
        return make
    made = jax.tree.map(leaf, *(t for _, t in parts))
    return made if lazy else place_runs(jax.tree.map(lambda f: f(), made))


def train(cfg: Config, seeds, params=None, *, stages=None, stage_offset: int | None = None,
          progress: bool = False, **options):
    """A training as a plain function: ``stages`` (default: every stage of ``cfg``) for
    ``seeds`` from ``params`` (default: each seed's initial networks), in memory, with no
    checkpoint and no bar unless asked -> ``(params, metrics)``, metrics per stage name.
    ``stage_offset``: the first stage's index into ``cfg.stages`` (its test sets' keys;
    default: where ``stages[0]`` is in ``cfg.stages``, else 0). ``options``: those of
    ``run_stages`` (``ckpt_path`` and ``digest`` to checkpoint, ``encoder``, ``values``,
    ``scene``, ``seed_batch``, ``rows``, ...)."""
    stages = tuple(cfg.stages if stages is None else stages)
    if stage_offset is None:
        names = [s.name for s in cfg.stages]
        stage_offset = names.index(stages[0].name) if stages[0].name in names else 0
    if params is None:
        params = init_params(cfg, seed_keys(seeds))
    return run_stages(cfg, stages, stage_offset, list(seeds), params, progress=progress,
                      **options)


def run_stages(cfg: Config, stages, stage_offset: int, seeds, params, *,
               ckpt_path: Path | None = None, digest: str = "", resume: Checkpoint | None = None,
               progress: bool = True, stop_after: int | None = None, encoder: str = "local",
               seed_batch: int | None = None, values: dict[str, RunValues] | None = None,
               traced: frozenset = frozenset(),
               on_chunk=None, scene: render.Scene | None = None, clock: dict | None = None,
               every_s: float | None = None, rows: np.ndarray | None = None):
    """Train ``stages`` (indices ``stage_offset``.. into ``cfg.stages``, for the test-set
    keys) for ``seeds`` (one per run) from ``params`` (``rows``: each run's row of it, as
    a length search's runs share their seed's network; None: run i's is row i; a
    resumed run starts from the checkpoint's); checkpoint to ``ckpt_path`` (under
    ``digest``; None: never) after a chunk every ``every_s`` seconds (default
    ``checkpoint_every_s()``; and at a ``stop_after``).
    ``values``: each stage's traced values per run (a sweep group's, its points'
    concatenated, ``traced`` saying which network settings vary); else the config's
    (``programs.run_values``).
    ``on_chunk(iterations_done)``: called after every chunk. ``scene``: in place of
    ``render.scene_of(cfg)`` (an experiment's other gesture targets). Each
    stage starts with a fresh optimizer state. ``clock``: where the time goes
    (``timed``). Returns ``(params, metrics)``, metrics per stage name."""
    keys = seed_keys(seeds)
    n = len(seeds)
    scene = render.scene_of(cfg) if scene is None else scene
    train = training_sets(cfg, keys)
    seed_batch = SEED_BATCH if seed_batch is None else seed_batch
    if values is None:
        values = {s.name: run_values(cfg, s, n) for s in stages}
    evaluate = make_evaluate(cfg, seed_batch, traced, encoder)
    metrics = dict(resume.metrics) if resume else {}
    first_stage, first_chunk = (resume.stage, resume.chunks) if resume else (0, 0)
    release_freed_memory()         # what the program before freed, before this one's state
    if resume:
        params, rows = resume.params, None
    # the runs' own copy of the caller's networks, made once, in place: the chunks take
    # their inputs' arrays (donated), and nothing else holds every run's
    rows = np.arange(n) if rows is None else np.asarray(rows)
    params = make_runs(lambda p, r: jax.tree.map(lambda a: a[r], p), params, rows)
    total = sum(s.iterations for s in stages)
    done = sum(s.iterations for s in stages[:first_stage]) + first_chunk * cfg.eval_every
    chunks_run = 0
    every = checkpoint_every_s() if every_s is None else every_s
    last_write = time.perf_counter()
    bar = _progress(total, stages[first_stage].name, progress, initial=done)
    try:
        for si in range(first_stage, len(stages)):
            stage = stages[si]
            bar.set_description(stage.name)
            n_chunks = stage.iterations // cfg.eval_every
            chunk = make_chunk(program(cfg, stage, encoder=encoder, batch=seed_batch,
                                       traced=traced))
            stage_values = place_runs(values[stage.name])
            lengths = np.asarray(stage_values.lengths, np.int64)
            start_chunk = first_chunk if si == first_stage else 0
            opt_state = (place_runs(resume.opt_state) if resume and si == first_stage
                         and start_chunk else make_runs(partial(init_opt_state, cfg), params))
            live = _Live(np.arange(n), params, opt_state, stage_values, train,
                         keys.schedule, test_sets(cfg, keys, stage_offset + si), {})
            del params, opt_state
            ended = []
            m = metrics.get(stage.name)
            if m is None or start_chunk == 0:
                m = empty_metrics(cfg, stage, n)
                m["lengths"] = lengths
                _evaluate_point(evaluate, live, scene, m, 0, stage,
                                cfg.eval_every, clock)
            metrics[stage.name] = m
            for c in range(start_chunk, n_chunks):
                start = c * cfg.eval_every
                active = np.flatnonzero(start < lengths)
                if len(active) < len(live.rows):
                    # runs that reached their length leave: the program is given the
                    # others alone (a length search's), as their own program of fewer runs
                    live = _shrink(live, ended, active)
                with timed(clock, "train", chunk):
                    p, o, ls, skills = chunk(live.params, live.opt_state, live.values,
                                             scene, live.train, live.schedule_keys,
                                             jnp.int32(start))
                    live = live._replace(params=p, opt_state=o)
                    del p, o
                    sl = slice(start, start + cfg.eval_every)
                    m["loss"][live.rows, sl] = np.asarray(ls)
                    m["skills"][live.rows, sl] = np.asarray(skills)
                _evaluate_point(evaluate, live, scene, m, c + 1, stage,
                                cfg.eval_every, clock)
                stopping = stop_after is not None and chunks_run + 1 >= stop_after
                if ckpt_path is not None and (
                        stopping or time.perf_counter() - last_write >= every):
                    with timed(clock, "checkpoint"):
                        write_checkpoint(ckpt_path, digest, seeds, Checkpoint(
                            si, c + 1, _all_runs(live, ended, "params", n, lazy=True),
                            metrics, _all_runs(live, ended, "opt_state", n, lazy=True)))
                    last_write = time.perf_counter()
                bar.update(cfg.eval_every)
                note = _accuracy_note(m["accuracy"][:, c + 1], stage)
                if note:
                    bar.set_postfix_str(note)
                if on_chunk is not None:
                    on_chunk(cfg.eval_every)
                chunks_run += 1
                if stop_after is not None and chunks_run >= stop_after:
                    raise RunInterrupted(f"stopped after {chunks_run} chunks")
            params = _all_runs(live, ended, "params", n)
            del live, ended
    finally:
        bar.close()
    return params, metrics
