"""The run (paper, "Training description"; architecture.md "The run"): a study's driver.

``run_study`` pre-trains the seeds (or loads them from the cache, ``engine.cache``),
trains the main stage of every seed as one program (``engine.training``; a length search
in programs, coarse then fine), and writes the run folder (``runfolder.files``). All seeds
are one program: the per-run functions (``engine.programs``) are written once and batched
over the run axis inside one ``jax.jit`` (``engine.devices``). Between chunks the host
evaluates, updates the progress bar and writes an atomic checkpoint
(``engine.checkpoints``), so a killed run resumes where it stopped and ends bit-identical
to an uninterrupted one.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import numpy as np

from jcount import JcountError
from jcount.config import Config, StageConfig
from jcount.engine.cache import digest_of, cache_dir, keep_final, pretrain
from jcount.engine.checkpoints import Checkpoint, read_checkpoint
from jcount.engine.memory import check_study_memory
from jcount.engine.training import RunInterrupted, clock_summary, run_stages
from jcount.findings import analysis
from jcount.io import (InUse, atomic_path, code_commit, exclusive, json_safe, load_npz,
                       save_npz)
from jcount.scene.skills import COUNTING, SKILLS
from jcount.runfolder.files import (RUN_FILES, read_run_config, run_config_toml,
                                    write_metrics, write_summary)
from jcount.runfolder.metrics import merge_parts, select
from jcount.studies.search import length_search, phase_programs, search_in_programs


def study_runs(stage: StageConfig, seeds) -> list[int]:
    """The seed of every run of ``stage``: each seed once per length (seed-major)."""
    return [s for s in seeds for _ in stage.run_lengths]


def _run_dir_checkpoint(out: Path, cfg: Config, seeds) -> tuple[Path, str]:
    digest = digest_of(out.resolve(), cfg.digest(), list(seeds))
    return cache_dir() / "runs" / digest / "checkpoint.npz", digest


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
        if held == ["config.toml"] and not run_in_progress(out):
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


def run_in_progress(out: Path) -> bool:
    """Whether the run whose ``config.toml`` is in ``out`` has a checkpoint to resume (an
    unreadable config.toml counts as one: it is not ours to replace)."""
    try:
        cfg, seeds = read_run_config(out / "config.toml")
    except JcountError:
        return True
    return any(f.exists() for f in _search_files(_run_dir_checkpoint(out, cfg, seeds)[0]))


def run_study(cfg: Config, seeds, out: str | Path, *, resume: bool = False,
              progress: bool = True, stop_after: int | None = None, cluster=None,
              on_poll=None, source: str | None = None) -> dict:
    """Pre-train (or load) ``seeds``, train the study's main stage, and write
    ``out/{config.toml, metrics.npz, summary.json}``. Returns the summary.
    ``stop_after`` chunks of the main training, raise ``RunInterrupted`` (a test seam).
    ``cluster`` (``jcount.cluster.Cluster``): the seeds in shards, as Ray tasks
    (``on_poll``: its test seam), with the same outputs. ``source``: the study as the
    command line named it (1, 2, 3 or a study file), for the report's rerun command."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise JcountError("a run needs at least one seed")
    if cfg.main is None:
        raise JcountError("the config has no main training stage")
    out = Path(out)
    check_out_dir(out, cfg, seeds, resume)
    check_study_memory(cfg, seeds)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JcountError(f"--out {out} cannot be made: {e.strerror}") from None
    # one writer at a time: a second process on this folder (another study, or the same
    # run resumed twice) is refused naming the first, which may not have a checkpoint
    # yet; checked again under the lock
    with exclusive(out, f"--out {out}"):
        check_out_dir(out, cfg, seeds, resume)
        return _run_study(cfg, seeds, out, resume, progress, stop_after, cluster, on_poll,
                          source)


def _run_study(cfg: Config, seeds, out: Path, resume: bool, progress: bool,
               stop_after: int | None, cluster, on_poll, source: str | None) -> dict:
    ckpt_path, digest = _run_dir_checkpoint(out, cfg, seeds)
    # a length search in programs keeps one checkpoint per program (``_train_lengths``)
    in_programs = search_in_programs(cfg.main)
    ckpt = (read_checkpoint(ckpt_path, digest, study_runs(cfg.main, seeds), cfg, (cfg.main,))
            if resume and not in_programs and ckpt_path.exists() else None)
    if not resume:
        with atomic_path(out / "config.toml") as tmp:
            tmp.write_text(run_config_toml(cfg, seeds))
    t0 = time.time()
    if cluster is not None:
        if stop_after is not None:
            raise JcountError("stop_after is the one-process run's test seam")
        pre_metrics, main, clean = cluster.study(
            cfg, seeds, out, resume=resume, progress=progress, on_poll=on_poll)
        return _finish(cfg, seeds, out, {**pre_metrics, cfg.main.name: main}, t0, clean,
                       source)
    pre_clock, clock = {}, {}
    t = time.time()
    try:
        params, pre_metrics = pretrain(cfg, seeds, progress=progress, clock=pre_clock)
    except InUse:
        # refused before any work (another process pre-trains these seeds): the new
        # folder is left as it was found, not holding a lone config.toml
        if not resume:
            (out / "config.toml").unlink(missing_ok=True)
            if not any(out.iterdir()):
                out.rmdir()
        raise
    pre_clock["_wall"] = time.time() - t
    if in_programs:
        main = _length_search(cfg, seeds, params, ckpt_path, digest, resume=resume,
                              progress=progress, stop_after=stop_after, clock=clock)
    else:
        main = train_main(cfg, cfg.main, seeds, params, ckpt_path, digest, ckpt,
                          progress=progress, stop_after=stop_after, clock=clock)
    return _finish(cfg, seeds, out, {**pre_metrics, cfg.main.name: main}, t0,
                   lambda: [f.unlink(missing_ok=True) for f in _search_files(ckpt_path)],
                   source, (pre_clock, clock))


def _finish(cfg: Config, seeds, out: Path, metrics: dict, t0: float, clean,
            source: str | None = None, clocks: tuple | None = None) -> dict:
    """Write the run's metrics and summary (with ``clocks``, where the pre-training's
    and the main training's time went: ``training.timed``), then ``clean()`` its
    checkpoints."""
    write_metrics(out / "metrics.npz", cfg, seeds, metrics)
    summary = summarize(cfg, seeds, metrics, wall_s=time.time() - t0)
    if source is not None and source != str(cfg.study):
        summary["source"] = source
    if clocks is not None:
        pre, main = clocks
        summary["time_s"] = {"pretraining": clock_summary(pre, pre["_wall"]),
                             "main": clock_summary(main, summary["wall_s"] - pre["_wall"])}
    write_summary(out / "summary.json", summary)
    clean()
    return summary


def train_main(cfg: Config, stage: StageConfig, seeds, params, ckpt_path: Path,
                digest: str, ckpt: Checkpoint | None, **kw) -> dict[str, np.ndarray]:
    """The main training ``stage`` of every seed (every length of a length search, each
    from the same pre-trained network of its seed): the stage's metrics."""
    runs = study_runs(stage, seeds)
    k = len(runs) // len(seeds)
    rows = np.repeat(np.arange(len(seeds)), k)          # each seed's k runs
    params, metrics = run_stages(cfg, (stage,), len(cfg.pretraining), runs, params,
                                 ckpt_path=ckpt_path, digest=digest, resume=ckpt,
                                 rows=rows, **kw)
    if not stage.search:        # one run per seed: keep its final network (jcount.cache)
        keep_final(cfg, seeds, params)
    return metrics[stage.name]


def _search_files(ckpt_path: Path) -> list[Path]:
    """A run's files in its cache folder: the checkpoint, and a length search's programs'
    checkpoints and kept metrics (``checkpoint-*.npz``, ``part-*.npz``)."""
    folder = ckpt_path.parent
    return [ckpt_path] + (sorted(folder.glob("checkpoint-*.npz")) +
                          sorted(folder.glob("part-*.npz")) if folder.is_dir() else [])


def _train_lengths(cfg: Config, seeds, params, ckpt_path: Path, digest: str, phase: str,
                   lengths, *, resume: bool, progress: bool, stop_after: int | None,
                   done: list, clock: dict | None = None,
                   curves: str | None = None) -> dict[str, np.ndarray]:
    """The main training's runs of ``lengths`` (every seed at each), as programs of
    ``main.search.per_program`` lengths run one after another (memory: a program holds
    its runs' networks, optimizer states and test images). Each program's metrics are
    kept (``part-PHASE<i>.npz`` beside the checkpoint) when it ends, so a kill loses at
    most the program it was in; a resume skips the kept ones. ``done[0]``: chunks run so
    far in this call (``stop_after`` counts over all programs). ``curves``: the
    programs' ``search.curves`` (``program_stage``)."""
    assert ckpt_path.parent.name == digest       # the run's cache folder is its digest's
    count = lambda n: done.__setitem__(0, done[0] + 1)
    parts = []
    for p in phase_programs(cfg.main, ckpt_path.parent, phase, lengths, curves):
        if resume and p.part.exists():
            parts.append(load_npz(p.part, "kept length-search metrics",
                                  "delete the run's cache folder to search again"))
            continue
        ckpt = (read_checkpoint(p.checkpoint, p.digest, study_runs(p.stage, seeds), cfg,
                                (p.stage,))
                if resume and p.checkpoint.exists() else None)
        left = None if stop_after is None else stop_after - done[0]
        if left is not None and left <= 0:
            raise RunInterrupted(f"stopped after {done[0]} chunks")
        m = train_main(cfg, p.stage, seeds, params, p.checkpoint, p.digest, ckpt,
                       progress=progress, stop_after=left, on_chunk=count, clock=clock)
        save_npz(p.part, m)
        p.checkpoint.unlink(missing_ok=True)
        parts.append(m)
    return merge_parts(parts)


def _length_search(cfg: Config, seeds, params, ckpt_path: Path, digest: str, *,
                   resume: bool, progress: bool, stop_after: int | None,
                   clock: dict | None = None):
    """A length search (``main.search``) in programs of ``per_program`` lengths, coarse
    then fine where ``refine`` is set (``lengths.refine_lengths`` picks the fine lengths from the
    coarse means; they train from the same pre-trained networks, on the same training and
    test sets, as they would inside one program), then, with ``curves =
    "chosen"``, the chosen length again with its curves. Returns the main stage's metrics
    of every run (``merge_parts``; the chosen length's runs replaced: ``replace_runs``)."""
    if not resume:
        for f in _search_files(ckpt_path):
            f.unlink(missing_ok=True)
    done = [0]
    kw = dict(resume=resume, progress=progress, stop_after=stop_after, done=done,
              clock=clock)
    return length_search(cfg, seeds, lambda phase, lengths, curves=None: _train_lengths(
        cfg, seeds, params, ckpt_path, digest, phase, lengths, curves=curves, **kw),
        progress=progress)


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
            "number": final_accuracy(acc, "number"), "gesture": final_accuracy(acc, "gesture"),
            "number_by_seed": {k: np.round(select(acc[:, -1], skill=k).mean(-1), 4).tolist()
                               for k in SKILLS},
            "gesture_by_seed": {k: np.round(select(acc[:, -1], skill=k, metric="gesture")
                                            .mean(-1), 4).tolist() for k in SKILLS},
        }
    with atomic_path(out / "config.toml") as tmp:
        tmp.write_text(run_config_toml(cfg, seeds))
    write_metrics(out / "metrics.npz", cfg, seeds, metrics)
    write_summary(out / "summary.json", summary)
    return summary


def final_accuracy(acc: np.ndarray, metric: str) -> dict[str, float]:
    """Mean over runs and numerosities at the last point, standard test set."""
    return _skill_means(acc[:, -1], metric)


def _skill_means(end: np.ndarray, metric: str) -> dict[str, float]:
    """``end``: [runs, sets, skills, numerosities, metrics] -> mean per skill (standard
    set)."""
    return {s: round(float(np.mean(select(end, skill=s, metric=metric))), 4) for s in SKILLS}


def peak_rss_bytes() -> int:
    """This process's peak resident memory so far."""
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux


def summarize(cfg: Config, seeds, metrics, wall_s: float | None = None) -> dict:
    """The run's summary: final accuracies (mean over seeds) at the end of the training,
    or, in a length search, of the chosen length (Study 3: the one closest to the
    children's 70 %), with the study's statistics (``findings.analysis``)."""
    run = analysis.Run(Path("."), cfg, list(seeds), metrics, {})
    stats = analysis.study_statistics(run)
    length = stats["chosen_length"]
    end = run.main["accuracy"][run.runs_of(length), run.point_of(length)]
    summary = {
        "study": cfg.study, "seeds": len(seeds), "seed_list": list(seeds),
        "scale": cfg.scale, "iterations": cfg.main.iterations, "length": length,
        "config_digest": cfg.digest(), "commit": code_commit(),
        "final_number_accuracy": _skill_means(end, "number"),
        "final_answer_accuracy": _skill_means(end, "final_answer"),
        "final_gesture_accuracy": _skill_means(end, "gesture"),
        "pretraining": {
            s.name: {"number": final_accuracy(metrics[s.name]["accuracy"], "number"),
                     "gesture": final_accuracy(metrics[s.name]["accuracy"], "gesture")}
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
