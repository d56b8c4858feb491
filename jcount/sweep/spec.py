"""A sweep file read and checked: its axes, seeds, score and every point's study config,
all before any compile (architecture.md "Sweeps")."""
from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path
from typing import NamedTuple

from jcount import JcountError, studies
from jcount import config as config_mod
from jcount.config import Config, NetworkConfig, StageConfig
from jcount.config.checks import SCALES
from jcount.engine.memory import available_bytes, estimated_bytes
from jcount.engine.programs import VALUE_FIELDS
from jcount.io import read_toml
from jcount.scene.skills import COUNTING
from jcount.sweep.groups import Group, make_groups


class Score(NamedTuple):
    """What a point is scored by. An accuracy is read on the standard test set at a run's
    last evaluation of the last stage run, mean over ``skills`` and numerosities 1-10; a
    loss is the training loss over that stage's last ``eval_every`` iterations (per
    batch), for grids too short for the all-or-nothing accuracies to move."""
    label: str
    skills: tuple[str, ...] = ()
    metric: str = "number"          # one of metrics.METRICS
    loss: int | None = None         # 0: number, 1: gesture (a loss score)
    stage: int = -1                 # which stage run: -1 the last, 0 the first
    lowest_of: tuple[str, ...] = () # the lowest of these scores (per run)
    # > 0: skills 1-3 kept through the stage's first ``window`` iterations: at each of its
    # evaluations after 0 up to ``window``, the lowest of ``KEPT``'s accuracies; then
    # their mean over those evaluations ("mean") or their lowest ("min")
    window: int = 0
    over_window: str = "mean"

    @property
    def higher_is_better(self) -> bool:
        return self.loss is None


# What the paper says stays "close to 100 %" through the main trainings (SPEC 5a's
# precondition): pointing's gesture, recitation's and do-nothing's words, per sequence.
KEPT = (("pointing", "gesture"), ("recitation", "number"), ("do_nothing", "number"))

SCORES = {
    "pointing": Score("pointing gesture accuracy", ("pointing",), "gesture"),
    "recitation": Score("recitation number accuracy", ("recitation",), "number"),
    "counting": Score("mean counting accuracy (skills 4-6)", COUNTING, "number"),
    "gesture_loss": Score("gesture training loss", loss=1),
    "number_loss": Score("number training loss", loss=0),
    "pointing_first": Score("pointing gesture accuracy after the first stage",
                            ("pointing",), "gesture", stage=0),
    "do_nothing": Score("do-nothing number accuracy", ("do_nothing",), "number"),
    "do_nothing_gesture": Score("do-nothing gesture accuracy", ("do_nothing",), "gesture"),
    "pointing_step": Score("pointing per-step gesture accuracy", ("pointing",),
                           "gesture_step"),
    "recitation_step": Score("recitation per-step number accuracy", ("recitation",),
                             "number_step"),
    # decisions.md "Calibration": the paper's statements about its pre-training, as one
    # number per run
    "precondition": Score("the pre-training's precondition: the lowest of pointing after "
                          "the first stage and pointing, recitation and do-nothing "
                          "(number and gesture) after the last",
                          lowest_of=("pointing_first", "pointing", "recitation",
                                     "do_nothing", "do_nothing_gesture")),
    # calibration phase 5 (decisions.md "Calibration"): the stage starts' dip, from the
    # precondition's skills alone (never skills 4-6)
    "kept": Score("skills 1-3 kept through the first 500 iterations: the mean over the "
                  "evaluations at 50..500 of the lowest of pointing's gesture and "
                  "recitation's and do-nothing's words", window=500),
    "kept_lowest": Score("skills 1-3 kept through the first 500 iterations: the lowest "
                         "of pointing's gesture and recitation's and do-nothing's words "
                         "at any evaluation at 50..500", window=500, over_window="min"),
}

_SWEEP_KEYS = {"description", "base", "scale", "seeds", "stages", "score", "pad",
               "overrides", "axes", "pretraining"}
# Where a group's points that run a main training get their pre-trainings: "program"
# (in the group's own program, unless they share one: then from the cache), or "cache"
# (each distinct one from the cache, shared by every group that has it).
PRETRAINING_SOURCES = ("program", "cache")
_NETWORK_FIELDS = {f.name for f in dataclasses.fields(NetworkConfig)}
_STAGE_FIELDS = {f.name for f in dataclasses.fields(StageConfig)} - {"name"}
# a sweep sets every top-level field but the config's parts and its labels
_TOP_FIELDS = {f.name for f in dataclasses.fields(Config)} - {
    "network", "pretraining", "main", *config_mod.LABELS}

class Sweep(NamedTuple):
    """A resolved sweep file: every point's config, and how they are grouped."""
    name: str
    description: str
    base: str
    seeds: list[int]
    stages: int                     # how many of the config's stages are run
    score: str
    axes: dict[str, list]           # dotted field -> values, in the file's order
    points: list[dict]              # per point: dotted field -> value
    configs: list[Config]           # per point: its full study config
    groups: list[Group]
    pretraining: str = "program"    # ``PRETRAINING_SOURCES``


def _fail(where: str, message: str):
    raise JcountError(f"{where}: {message}")


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def _field_of(where: str, name: str, cfg: Config) -> tuple[str, str | None, str]:
    """('network' | 'stage' | 'top', stage name, field) of a dotted axis name."""
    stages = {s.name: s for s in cfg.stages}
    head, _, field = name.rpartition(".")
    if head == "network" and field in _NETWORK_FIELDS:
        return "network", None, field
    if head in stages and field in _STAGE_FIELDS:
        return "stage", head, field
    if head == "" and field in _TOP_FIELDS:
        return "top", None, field
    known = ([f"network.{f}" for f in sorted(_NETWORK_FIELDS)]
             + [f"{s}.{f}" for s in stages for f in sorted(_STAGE_FIELDS)]
             + sorted(_TOP_FIELDS))
    _fail(where, f"unknown field {name!r}; known: {', '.join(known)}")


def _value_of(cfg: Config, kind: str, stage: str | None, field: str):
    if kind == "network":
        return getattr(cfg.network, field)
    if kind == "top":
        return getattr(cfg, field)
    return getattr(next(s for s in cfg.stages if s.name == stage), field)


def _check_type(where: str, name: str, value, like) -> None:
    """A value of an axis must have the base field's type (an int for an int, a number for
    a float, a string for a string, a list for a list)."""
    number = (int, float)
    if isinstance(like, bool) or isinstance(value, bool):
        ok = isinstance(value, bool) and isinstance(like, bool)
    elif isinstance(like, int):
        ok = isinstance(value, int)
    elif isinstance(like, float):
        ok = isinstance(value, number)
    elif isinstance(like, str):
        ok = isinstance(value, str)
    elif isinstance(like, (tuple, list)) or like is None:
        ok = isinstance(value, list) or value is None
    else:
        ok = True
    if not ok:
        _fail(where, f"{name} = {value!r}: expected {type(like).__name__}, like the base "
                     f"value {like!r}")


def _apply(d: dict, kind: str, stage: str | None, field: str, value) -> None:
    """Set a field in a config dict (``Config.to_dict``'s layout)."""
    if kind == "network":
        d["network"][field] = value
    elif kind == "top":
        d[field] = value
    else:
        stages = list(d["pretraining"]) + ([d["main"]] if d["main"] else [])
        next(s for s in stages if s["name"] == stage)[field] = value


def _base_config(where: str, base, scale: str, path: Path) -> Config:
    if isinstance(base, str) and base.endswith(".toml"):
        base_path = Path(base) if Path(base).is_absolute() else path.parent / base
        return studies.study_config(str(base_path), scale)
    try:
        return studies.study_config(base, scale)
    except JcountError as e:
        _fail(where, f"base: {e}")


# More points than this is a mistake, not a sweep: each point costs at least a training.
MAX_POINTS = 10_000


def _check_grid_size(where: str, base: Config, axes: dict, fields: dict, n_seeds: int,
                     memory_limit: int | None) -> None:
    """Refuse a grid too large to run from its axes' lengths alone, before its points are
    built: too many points, or more memory than there is for the points that must share
    one program (those differing only in traced values: rates, lengths, activations)."""
    n_points = math.prod(len(v) for v in axes.values())
    if n_points > MAX_POINTS:
        shape = " x ".join(str(len(v)) for v in axes.values())
        _fail(where, f"the grid has {n_points:,} points ({shape}), more than "
                     f"{MAX_POINTS:,}: use fewer axes or values")
    traced = sum(VALUE_FIELDS.values(), ()) + tuple(config_mod.INIT_ONLY)
    shared = math.prod(len(v) for name, v in axes.items() if fields[name][2] in traced)
    limit = available_bytes() if memory_limit is None else memory_limit
    need = estimated_bytes(base, shared * n_seeds)
    if need > limit:
        _fail(where, f"{shared:,} points share one program (their axes trace rates, "
                     f"lengths or activations) and with {n_seeds} seeds need about "
                     f"{need / 2**30:.1f} GB, more than the {limit / 2**30:.1f} GB "
                     f"available: use fewer seeds or values")


def load_sweep(path: str | Path, memory_limit: int | None = None) -> Sweep:
    """Read and check a sweep file and build every point's config, before any compile.
    Errors name the file and the problem; a grid too large is refused from its axes'
    lengths, before its points are built (``memory_limit``: bytes, default what is
    available)."""
    path = Path(path)
    where = f"sweep {path}"
    data = read_toml(path, "sweep file")
    unknown = sorted(set(data) - _SWEEP_KEYS)
    if unknown:
        _fail(where, f"unknown field(s) {unknown}; known: {', '.join(sorted(_SWEEP_KEYS))}")
    if "base" not in data:
        _fail(where, "needs `base`: a study (1, 2, 3) or a study .toml file")
    scale = data.get("scale", "quick")
    if scale not in SCALES:
        _fail(where, f"scale must be one of {', '.join(SCALES)}, got {scale!r}")
    base = _base_config(where, data["base"], scale, path)
    if base.main is not None and base.main.search:
        _fail(where, "the base has a length search (main.search); a sweep point trains "
                     "one length: put main.iterations on an axis instead")

    seeds = data.get("seeds", 2)
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            _fail(where, f"seeds must be >= 1, got {seeds}")
        seeds = list(range(seeds))
    elif not (isinstance(seeds, list) and seeds and all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
        _fail(where, f"seeds must be a count or a list of seeds >= 0, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        _fail(where, f"a seed is listed twice: {seeds}")

    score = data.get("score", "counting")
    if score not in SCORES:
        _fail(where, f"unknown score {score!r}; known: {', '.join(SCORES)}")
    pad = data.get("pad", "auto")
    if pad not in ("auto", True, False):
        _fail(where, f"pad must be \"auto\", true or false, got {pad!r}")
    source = data.get("pretraining", "program")
    if source not in PRETRAINING_SOURCES:
        _fail(where, f"pretraining must be one of {', '.join(PRETRAINING_SOURCES)}, got "
                     f"{source!r}")

    # Overrides and axes address the same fields; overrides first.
    base = override(base, data.get("overrides", {}), f"{where} [overrides]")

    names = [s.name for s in base.stages]
    run_to = data.get("stages", names[-1])
    if run_to not in names:
        _fail(where, f"stages must name the last stage to run, one of {', '.join(names)}; "
                     f"got {run_to!r}")
    n_stages = names.index(run_to) + 1

    raw_axes = data.get("axes")
    if not isinstance(raw_axes, dict) or not raw_axes:
        _fail(where, "needs an [axes] table with at least one axis")
    axes, fields = {}, {}
    for name, values in _flatten(raw_axes).items():
        kind, stage, field = _field_of(f"{where} [axes]", name, base)
        if not isinstance(values, list):
            _fail(f"{where} [axes]", f"{name} must be a list of values, got {values!r}")
        if not values:
            _fail(f"{where} [axes]", f"{name} is empty: an axis needs at least one value")
        like = _value_of(base, kind, stage, field)
        for v in values:
            _check_type(f"{where} [axes]", name, v, like)
        if len({json.dumps(v) for v in values}) != len(values):
            _fail(f"{where} [axes]", f"{name} lists a value twice: {values}")
        if kind == "stage" and names.index(stage) >= n_stages:
            _fail(f"{where} [axes]", f"{name}: stage {stage!r} is not run (stages = "
                                     f"{run_to!r})")
        axes[name], fields[name] = values, (kind, stage, field)

    _check_grid_size(where, base, axes, fields, len(seeds), memory_limit)
    points, configs = [], []
    for combo in itertools.product(*axes.values()):
        point = dict(zip(axes, combo))
        d = base.to_dict()
        for name, value in point.items():
            _apply(d, *fields[name], value)
        configs.append(_build(f"{where} point {point}", d))
        points.append(point)
    groups = make_groups(configs, n_stages, pad, len(seeds))
    return Sweep(path.stem, data.get("description", ""), str(data["base"]), seeds,
                 n_stages, score, axes, points, configs, groups, source)


def override(cfg: Config, overrides: dict, where: str) -> Config:
    """``cfg`` with dotted fields set (``network.trigger_value``, ``main.iterations``,
    nested tables too), each checked against the field's type; an unknown field or a
    value of another type is an error naming ``where``."""
    d = cfg.to_dict()
    for name, value in _flatten(overrides).items():
        kind, stage, field = _field_of(where, name, cfg)
        _check_type(where, name, value, _value_of(cfg, kind, stage, field))
        _apply(d, kind, stage, field, value)
    return _build(where, d)


def _build(where: str, d: dict) -> Config:
    try:
        return config_mod.from_dict(d)
    except JcountError as e:
        raise JcountError(f"{where}: {e}") from None


# ---------------------------------------------------------------------------------------
# Grouping
