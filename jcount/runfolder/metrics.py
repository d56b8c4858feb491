"""A stage's metrics as plain numpy arrays (what ``metrics.npz`` holds per stage):

- ``accuracy`` [run, point, test set, skill, numerosity, metric] (``AXES``), NaN where
  not evaluated; the test sets are ``TEST_SETS``, the skills ``skills.SKILLS``, the
  numerosities 1-10 and the metrics ``METRICS``; read them by name with ``select``;
- ``loss`` [run, iteration, (number, gesture)], NaN past a run's length;
- ``skills`` [run, iteration, sub-batch], the skill each sub-batch trained, -1 past it;
- ``iterations`` [point] and ``lengths`` [run].
"""
from __future__ import annotations

import numpy as np

from jcount.config import Config, StageConfig
from jcount.scene.skills import SKILLS
from jcount.scene import layouts

TEST_SETS = tuple(layouts.ROW_SETS)          # ("all", "close", "far")
# what evaluation.batch_correct computes, in its order (evaluation.METRICS is this)
METRICS = ("number", "final_answer", "gesture", "number_step", "gesture_step")
AXES = ("run", "point", "set", "skill", "numerosity", "metric")


def select(acc: np.ndarray, *, test_set: str = "all", skill: str | None = None,
           metric: str = "number") -> np.ndarray:
    """The values of ``acc`` (an accuracy array, or one with its leading run or point
    axes already taken: its last four axes are always test set, skill, numerosity,
    metric) on one test set and metric, and one skill if named: the leading axes, then
    [skill,] numerosity. A view, not a copy."""
    a = acc[..., TEST_SETS.index(test_set), :, :, METRICS.index(metric)]
    return a if skill is None else a[..., SKILLS.index(skill), :]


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
                             len(METRICS)), np.nan, np.float32),
        "loss": np.full((n_seeds, stage.iterations, 2), np.nan, np.float32),
        "skills": np.full((n_seeds, stage.iterations, stage.n_sub_batches), -1, np.int8),
    }


def merge_parts(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The metrics of one stage's runs in several parts as one: the part with the most
    evaluation points first (the others are padded to it), then the others in order."""
    longest = max(range(len(parts)), key=lambda i: (len(parts[i]["iterations"]), -i))
    out = parts[longest]
    for i, p in enumerate(parts):
        if i != longest:
            out = merge_runs(out, p)
    return out


def replace_runs(a: dict[str, np.ndarray], b: dict[str, np.ndarray],
                 length: int) -> dict[str, np.ndarray]:
    """``a``'s metrics with its runs of ``length`` (in seed order) replaced by ``b``'s,
    all of that length and as many, padded to ``a``'s evaluation points (a length
    search's chosen length, trained again with its curves)."""
    rows = np.flatnonzero(a["lengths"] == length)
    if len(rows) != len(b["lengths"]) or (b["lengths"] != length).any():
        raise ValueError(f"replace_runs: b is not a's {len(rows)} runs of length {length}")
    padded = merge_runs(a, b)              # b padded to a's points and iterations
    out = {k: v.copy() for k, v in a.items()}
    for k in ("accuracy", "loss", "skills"):
        out[k][rows] = padded[k][len(a["lengths"]):]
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
