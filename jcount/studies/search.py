"""Study 3's length search as programs (architecture.md "The run"), whatever trains them:
this process (``run._train_lengths``) or Ray tasks (``jcount.cluster``). Each phase's
programs (the lengths a program trains, the files it keeps), and the search's order:
coarse, then fine or by bisection (``findings.lengths``), then the chosen length again."""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jcount.config import Config, LengthSearch, StageConfig
from jcount.engine.cache import digest_of
from jcount.findings import analysis, lengths
from jcount.runfolder.metrics import merge_parts, replace_runs


def length_programs(lengths, per_program: int) -> list[tuple[int, ...]]:
    """The lengths in programs of ``per_program`` each (0: all in one), in order."""
    k = per_program or len(lengths)
    return [tuple(lengths[i:i + k]) for i in range(0, len(lengths), k)]


def search_in_programs(stage: StageConfig) -> bool:
    """Whether ``stage`` is a length search run program by program (``run._length_search``):
    split, refined or with its chosen length trained again; else one program."""
    search = stage.search
    return bool(search and (search.refine or search.per_program or search.curves != "all"
                            or search.strategy != "grid"))


def program_stage(stage: StageConfig, lengths, curves: str | None = None) -> StageConfig:
    """The main stage of one program of a length search: ``lengths`` (each seed at
    each), as long as the longest. ``curves``: its ``search.curves`` in place of the
    search's ("all" for the chosen length's second training)."""
    search = LengthSearch(tuple(lengths), curves=curves or stage.search.curves)
    return dataclasses.replace(stage, search=search, iterations=lengths[-1])


class Program(NamedTuple):
    """One program of a main-training phase, as the local driver and Ray both run it:
    its main stage and the files it keeps in its run's cache folder."""
    stage: StageConfig         # the main stage (``program_stage``; the stage itself: no search)
    part: Path                 # its metrics, kept when it ends (``part-PHASE<i>.npz``)
    checkpoint: Path           # its checkpoint while it runs (``checkpoint-PHASE<i>.npz``)
    digest: str                # the checkpoint's digest: the folder's, the phase, the lengths


def phase_programs(stage: StageConfig, folder: Path, phase: str, lengths,
                   curves: str | None = None, search: bool = True) -> list[Program]:
    """The programs of a phase of ``stage``'s main training in the run's cache
    ``folder`` (named by the run's digest): with ``search``, ``lengths`` in programs of
    ``search.per_program`` (``length_programs``); without, the stage as one program."""
    groups = length_programs(list(lengths), stage.search.per_program) if search else [()]
    return [Program(program_stage(stage, group, curves) if search else stage,
                    folder / f"part-{phase}{i}.npz", folder / f"checkpoint-{phase}{i}.npz",
                    digest_of(folder.name, phase, group))
            for i, group in enumerate(groups)]


def search_run(cfg: Config, seeds, main: dict[str, np.ndarray]) -> analysis.Run:
    """A search's main-stage metrics so far as a ``Run`` (for its choices)."""
    return analysis.Run(Path("."), cfg, list(seeds), {cfg.main.name: main}, {})


def length_search(cfg: Config, seeds, train, *, progress: bool = True) -> dict:
    """Study 3's length search, whatever trains it (in this process, or Ray tasks,
    ``jcount.cluster``): ``train(phase, lengths, curves=None)`` trains every seed at each
    of ``lengths`` and returns their main-stage metrics. The coarse lengths, then, where
    ``refine`` is set, the fine ones (``lengths.refine_lengths``, from the coarse means),
    then, with ``curves = "chosen"``, the chosen length again with its curves.
    Returns the metrics of every run (``merge_parts``; the chosen length's runs
    replaced: ``replace_runs``)."""
    search = cfg.main.search
    if search.strategy == "bisect":
        main = _bisect(cfg, seeds, train, progress)
    else:
        main = train("coarse", search.lengths)
    if search.refine and search.strategy == "grid":
        searched = search_run(cfg, seeds, main)
        fine = lengths.refine_lengths({L: analysis.mean_counting(searched, L)
                                        for L in searched.lengths}, search.refine)
        if progress:
            what = fine if fine else "none (no neighbour of the closest brackets 70 %)"
            print(f"length search: coarse {list(search.lengths)}, fine {what}",
                  file=sys.stderr)
        if fine:
            main = merge_parts([main, train("fine", fine)])
    if search.curves == "chosen":
        L = analysis.choose_length(search_run(cfg, seeds, main))
        if progress:
            print(f"length search: chosen L = {L}; training it again with its curves",
                  file=sys.stderr)
        main = replace_runs(main, train("chosen", [L], "all"), L)
    return main


def _bisect(cfg: Config, seeds, train, progress: bool) -> dict:
    """A search's lengths by bisection (``lengths.bisect_search``), each length its
    own phase ``L<length>-`` (one program of every seed; a resume skips the kept ones):
    the metrics of every run it trained (``merge_parts``)."""
    search, parts = cfg.main.search, []

    def measure(L: int) -> float:
        parts.append(train(f"L{L}-", [L]))
        return analysis.mean_counting(search_run(cfg, seeds, parts[-1]), L)

    means = lengths.bisect_search(search.lengths, search.refine, measure)
    if progress:
        print("length search by bisection: " + ", ".join(
            f"{L} {100 * m:.1f} %" for L, m in means.items()), file=sys.stderr)
    return merge_parts(parts)
