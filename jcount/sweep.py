"""Hyperparameter grid search (paper, "Network architecture": the search in two phases;
design.md "Sweeps"): ``jcount sweep FILE --out DIR [--resume]``.

A sweep file (``sweeps/*.toml``) is a base study config plus axes over any of its fields;
the grid is every combination of the axes' values, each point run for the file's seeds.
Points are grouped into as few programs as their shapes allow:

- values that are traced (every learning rate, the activations, and training lengths,
  which the runs of a program follow by freezing past their own length) never split a
  group;
- Hidden 3 and Hidden 4 widths are padded to the group's largest and masked
  (``network.pad_params``), when the estimated compute of the padding costs less than the
  compile it saves (``pad = "auto"``; ``true`` / ``false`` force it);
- anything else that decides a shape (filters, kernel, pool, the skills, the batch
  counts) gets one compile per distinct value.

Every (point, seed) is one run on the program's run axis; a run is exactly the study
config of its point run alone (tested). Each group's results are written when it ends and
its progress is checkpointed, so a killed sweep resumes. The output: ``points.csv`` and
``points.json`` (each point's values, mean score, 95 % CI and per-seed scores),
``best.toml`` (the best point as a config ``jcount study`` runs), ``summary.json`` and
``figures/``.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError, network, run, studies
from jcount import config as config_mod
from jcount.analysis import mean_ci
from jcount.config import ACTIVATIONS, Config, NetworkConfig, StageConfig
from jcount.io import atomic_path, code_commit, read_json, read_toml
from jcount.scene import camera
from jcount.skills import COUNTING, SKILLS

SWEEP_FORMAT = 1

class Score(NamedTuple):
    """What a point is scored by. An accuracy is read on the standard test set at a run's
    last evaluation of the last stage run, mean over ``skills`` and numerosities 1-10; a
    loss is the training loss over that stage's last ``eval_every`` iterations (per
    batch), for grids too short for the all-or-nothing accuracies to move."""
    label: str
    skills: tuple[str, ...] = ()
    metric: int = 0                 # index into evaluation.METRICS
    loss: int | None = None         # 0: number, 1: gesture (a loss score)
    stage: int = -1                 # which stage run: -1 the last, 0 the first
    lowest_of: tuple[str, ...] = () # the lowest of these scores (per run)

    @property
    def higher_is_better(self) -> bool:
        return self.loss is None


SCORES = {
    "pointing": Score("pointing gesture accuracy", ("pointing",), 2),
    "recitation": Score("recitation number accuracy", ("recitation",), 0),
    "counting": Score("mean counting accuracy (skills 4-6)", COUNTING, 0),
    "gesture_loss": Score("gesture training loss", loss=1),
    "number_loss": Score("number training loss", loss=0),
    "pointing_first": Score("pointing gesture accuracy after the first stage",
                            ("pointing",), 2, stage=0),
    "do_nothing": Score("do-nothing number accuracy", ("do_nothing",), 0),
    "do_nothing_gesture": Score("do-nothing gesture accuracy", ("do_nothing",), 2),
    "pointing_step": Score("pointing per-step gesture accuracy", ("pointing",), 4),
    "recitation_step": Score("recitation per-step number accuracy", ("recitation",), 3),
    # design.md "Calibration": the paper's statements about its pre-training, as one
    # number per run
    "precondition": Score("the pre-training's precondition: the lowest of pointing after "
                          "the first stage and pointing, recitation and do-nothing "
                          "(number and gesture) after the last",
                          lowest_of=("pointing_first", "pointing", "recitation",
                                     "do_nothing", "do_nothing_gesture")),
}

_SWEEP_KEYS = {"description", "base", "scale", "seeds", "stages", "score", "pad",
               "overrides", "axes"}
_NETWORK_FIELDS = {f.name for f in dataclasses.fields(NetworkConfig)}
_STAGE_FIELDS = {f.name for f in dataclasses.fields(StageConfig)} - {"name"}
_TOP_FIELDS = {"reduction", "eval_every", "train_batches", "test_batches",
               *config_mod.TRAINING_FIELDS}
_TRACED_STAGE = ("eta_num", "eta_gest", "iterations")
_ACT_FIELDS = ("conv_activation", "hidden3_activation", "hidden4_activation")

# The cost model that decides whether padding pays (docs/design.md, "Sweeps"): the local
# path's throughput (``jcount bench``: 17 GFLOP/s at 30 seeds on this project's 2-core
# machine) and the compile times of a group's programs, measured there with
# jax_log_compiles: about 12 s per stage's training chunk (trace and compile) and 5 s for
# the evaluation.
FLOPS_PER_S = 17e9
COMPILE_S_PER_STAGE = 12.0
COMPILE_S_EVAL = 5.0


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


class Group(NamedTuple):
    """Points that run as one program."""
    points: list[int]
    config: Config                  # the program's config: padded widths, longest stages
    traced: frozenset               # which of run.TRACED vary within the group


def _fail(where: str, message: str):
    raise JcountError(f"sweep {where}: {message}")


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
    shared = math.prod(len(v) for name, v in axes.items()
                       if fields[name][2] in _TRACED_STAGE + _ACT_FIELDS + ("rate_scale",))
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
    where = str(path)
    data = read_toml(path, "sweep file")
    unknown = sorted(set(data) - _SWEEP_KEYS)
    if unknown:
        _fail(where, f"unknown field(s) {unknown}; known: {', '.join(sorted(_SWEEP_KEYS))}")
    if "base" not in data:
        _fail(where, "needs `base`: a study (1, 2, 3) or a study .toml file")
    scale = data.get("scale", "quick")
    if scale not in config_mod.SCALES:
        _fail(where, f"scale must be one of {', '.join(config_mod.SCALES)}, got {scale!r}")
    base = _base_config(where, data["base"], scale, path)
    if base.main is not None and base.main.lengths:
        _fail(where, "the base has a length search (main.lengths); a sweep point trains "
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

    # Overrides and axes address the same fields; overrides first.
    d = base.to_dict()
    overrides = _flatten(data.get("overrides", {}))
    for name, value in overrides.items():
        kind, stage, field = _field_of(f"{where} [overrides]", name, base)
        _check_type(f"{where} [overrides]", name, value, _value_of(base, kind, stage, field))
        _apply(d, kind, stage, field, value)
    base = _build(f"{where} [overrides]", d)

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
                 n_stages, score, axes, points, configs, groups)


def _build(where: str, d: dict) -> Config:
    try:
        return config_mod.from_dict(d)
    except JcountError as e:
        raise JcountError(f"sweep {where}: {e}") from None


# ---------------------------------------------------------------------------------------
# Grouping

def run_config(cfg: Config, n_stages: int) -> Config:
    """``cfg`` cut to the stages a sweep runs."""
    stages = cfg.stages[:n_stages]
    pre = tuple(s for s in stages if s in cfg.pretraining)
    main = cfg.main if cfg.main in stages else None
    return dataclasses.replace(cfg, pretraining=pre, main=main)


def _shape_key(cfg: Config, widths: bool) -> str:
    """What decides a program's shapes, with the traced values (rates, activations,
    lengths) left out; ``widths``: Hidden 3 / Hidden 4 widths are shapes too."""
    d = cfg.to_dict()
    for f in _ACT_FIELDS:
        d["network"].pop(f)
    if not widths:
        d["network"].pop("hidden3")
        d["network"].pop("hidden4")
    for s in list(d["pretraining"]) + ([d["main"]] if d["main"] else []):
        for f in _TRACED_STAGE:
            s.pop(f)
    d.pop("study")
    d.pop("scale")
    d.pop("rate_scale")         # traced: it multiplies the rates
    return json.dumps(d, sort_keys=True, default=list)


def _group_config(cfgs: list[Config]) -> tuple[Config, frozenset]:
    """The program of points ``cfgs`` (same shape key): widest widths, longest stages."""
    first = cfgs[0]
    net = dataclasses.replace(first.network,
                              hidden3=max(c.network.hidden3 for c in cfgs),
                              hidden4=max(c.network.hidden4 for c in cfgs))
    traced = set()
    if len({tuple(getattr(c.network, f) for f in _ACT_FIELDS) for c in cfgs}) > 1:
        traced.add("activations")
    if len({(c.network.hidden3, c.network.hidden4) for c in cfgs}) > 1:
        traced.add("widths")
    stages = []
    for i, s in enumerate(first.stages):
        longest = max(c.stages[i].iterations for c in cfgs)
        if len({c.stages[i].iterations for c in cfgs}) > 1:
            traced.add("lengths")
        stages.append(dataclasses.replace(s, iterations=longest))
    n_pre = len(first.pretraining)
    cfg = dataclasses.replace(first, network=net, pretraining=tuple(stages[:n_pre]),
                              main=stages[n_pre] if first.main is not None else None)
    return cfg, frozenset(traced)


def estimated_seconds(cfgs: list[Config], n_seeds: int) -> float:
    """Compute time of running ``cfgs`` as one program, from its FLOPs (the cost model
    that decides padding)."""
    from jcount.bench import flops_per_iteration
    group, _ = _group_config(cfgs)
    flops = sum(flops_per_iteration(group, s.n_sub_batches * 10, "local") * s.iterations
                for s in group.stages)
    return len(cfgs) * n_seeds * flops / FLOPS_PER_S


def make_groups(configs: list[Config], n_stages: int, pad="auto", n_seeds: int = 1):
    """Group the points: one group per shape; within a shape, the Hidden 3 / Hidden 4
    widths share one padded program when ``pad`` is true, or, with "auto", when the
    padding's estimated extra compute is less than the compiles it saves."""
    cut = [run_config(c, n_stages) for c in configs]
    by_shape: dict[str, list[int]] = {}
    for i, c in enumerate(cut):
        by_shape.setdefault(_shape_key(c, widths=False), []).append(i)
    groups = []
    for members in by_shape.values():
        by_width: dict[str, list[int]] = {}
        for i in members:
            by_width.setdefault(_shape_key(cut[i], widths=True), []).append(i)
        parts = list(by_width.values())
        if len(parts) > 1 and pad == "auto":
            padded = estimated_seconds([cut[i] for i in members], n_seeds)
            apart = sum(estimated_seconds([cut[i] for i in p], n_seeds) for p in parts)
            compile_s = COMPILE_S_PER_STAGE * n_stages + COMPILE_S_EVAL
            pad_here = padded - apart < compile_s * (len(parts) - 1)
        else:
            pad_here = bool(pad)
        for p in ([members] if pad_here else parts):
            cfg, traced = _group_config([cut[i] for i in p])
            groups.append(Group(p, cfg, traced))
    return groups


# ---------------------------------------------------------------------------------------
# Memory

def available_bytes() -> int:
    """Memory this process may still use (MemAvailable), or all of it."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    import os
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


# A process with JAX, the scene and compiled programs (measured: ~1 GB before training).
BASE_BYTES = 1 << 30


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
    metrics = sum(((s.iterations // cfg.eval_every + 1) * 3 * len(SKILLS) * 10 * 3 * 4
                   + s.iterations * (2 * 4 + s.n_sub_batches)) for s in cfg.stages)
    tests = len(run.TEST_SETS) * cfg.test_batches * 10 * camera.HEIGHT * camera.WIDTH * 4
    per_run = 6 * params + train + tests + metrics
    longest = max(s.n_sub_batches for s in cfg.stages) * 10
    working = 2 * longest * 15 * network.N_VARIANTS * net.hidden3 * 4 * 4
    return BASE_BYTES + n_runs * per_run + len(jax.devices()) * working


def check_memory(sweep: Sweep, limit: int | None = None) -> None:
    """Refuse, before compiling, a group whose program would not fit in memory."""
    limit = available_bytes() if limit is None else limit
    for gi, g in enumerate(sweep.groups):
        need = estimated_bytes(g.config, len(g.points) * len(sweep.seeds))
        if need > limit:
            points = f"{len(g.points)} point" + "s" * (len(g.points) != 1)
            _fail(sweep.name, f"group {gi} ({points} x {len(sweep.seeds)} seeds, Hidden 3 {g.config.network.hidden3}, Hidden 4 "
                              f"{g.config.network.hidden4}) needs about {need / 2**30:.1f} "
                              f"GB, more than the {limit / 2**30:.1f} GB available: use "
                              f"fewer seeds, fewer points per shape, or smaller widths")


# ---------------------------------------------------------------------------------------
# Running a group

def _plan(sweep: Sweep, g: Group) -> run.RunPlan:
    """Per-run values of a group's program; runs are point-major (each point's seeds)."""
    n = len(sweep.seeds)
    cfgs = [sweep.configs[i] for i in g.points]
    rep = lambda rows: np.repeat(np.asarray(rows), n, axis=0)
    etas, lengths = {}, {}
    for si, stage in enumerate(g.config.stages):
        etas[stage.name] = rep([run.stage_etas(c, c.stages[si]) for c in cfgs])
        lengths[stage.name] = rep([c.stages[si].iterations for c in cfgs])
    acts = rep([[ACTIVATIONS.index(getattr(c.network, f)) for f in _ACT_FIELDS]
                for c in cfgs])
    widths = rep([[c.network.hidden3, c.network.hidden4] for c in cfgs])
    knobs = run.Knobs(jnp.asarray(acts, jnp.int32), jnp.asarray(widths, jnp.int32))
    return run.RunPlan(etas, lengths, knobs, g.traced)


def _init(sweep: Sweep, g: Group):
    """Each run's initial network: its point's own (narrow) initialisation from its seed,
    placed into the group's padded arrays."""
    keys = run.seed_keys(sweep.seeds)
    pad = jax.jit(jax.vmap(lambda q: network.pad_params(q, g.config.network)))
    per_point = []
    for i in g.points:
        p = run.init_params(sweep.configs[i], keys)
        if "widths" in g.traced:
            p = pad(p)
        per_point.append(p)
    return jax.tree.map(lambda *a: jnp.concatenate(a), *per_point)


def point_scores(metrics: dict, stages: list[str], eval_every: int, score: str
                 ) -> np.ndarray:
    """[runs] the score of every run at its own end of the stage it reads (``Score``;
    ``stages``: the names of the stages run, in order)."""
    sc = SCORES[score]
    if sc.lowest_of:
        return np.min([point_scores(metrics, stages, eval_every, name)
                       for name in sc.lowest_of], axis=0)
    stage = stages[sc.stage]
    lengths = np.asarray(metrics[stage]["lengths"])
    if sc.loss is not None:
        loss = metrics[stage]["loss"][..., sc.loss]          # [R, iterations]
        return np.asarray([loss[r, L - eval_every:L].mean() for r, L in enumerate(lengths)])
    acc = metrics[stage]["accuracy"]                         # [R, P, set, skill, n, metric]
    at = acc[np.arange(acc.shape[0]), lengths // eval_every]
    idx = [SKILLS.index(s) for s in sc.skills]
    return at[:, 0, :, :, sc.metric][:, idx].mean(axis=(1, 2))


def shares_pretraining(sweep: Sweep, g: Group) -> bool:
    """Whether the group's points differ only after the pre-training (e.g. in the main
    training's rates): then each seed is pre-trained once, from the cache every study
    uses, and only the main training runs per point."""
    cfgs = [sweep.configs[i] for i in g.points]
    return (g.config.main is not None and bool(g.config.pretraining)
            and len({c.pretraining_key() for c in cfgs}) == 1)


def run_group(sweep: Sweep, g: Group, ckpt_path: Path, digest: str, *,
              on_chunk=None, stop_after: int | None = None):
    """Train a group's runs through the sweep's stages; returns its metrics."""
    runs = [s for _ in g.points for s in sweep.seeds]
    plan = _plan(sweep, g)
    stages, offset = g.config.stages, 0
    if shares_pretraining(sweep, g):
        k = len(g.points)
        params, pre = run.pretrain(sweep.configs[g.points[0]], sweep.seeds, progress=False)
        if on_chunk is not None:
            on_chunk(sum(s.iterations for s in g.config.pretraining) / k)
        params = jax.tree.map(lambda a: jnp.concatenate([a] * k), params)
        pre = {name: {key: v if key == "iterations" else np.concatenate([v] * k)
                      for key, v in m.items()} for name, m in pre.items()}
        stages, offset = (g.config.main,), len(g.config.pretraining)
    else:
        params, pre = _init(sweep, g), {}
    resume = (run.read_checkpoint(ckpt_path, digest, runs, g.config, stages)
              if ckpt_path.exists() else None)
    _, metrics = run.run_stages(g.config, stages, offset, runs, params,
                                ckpt_path=ckpt_path, digest=digest, resume=resume,
                                progress=False, plan=plan, on_chunk=on_chunk,
                                stop_after=stop_after)
    return {**pre, **metrics}


def group_iterations(sweep: Sweep, g: Group) -> int:
    """Run-iterations the group computes (the progress bar's unit); a shared
    pre-training counts once per seed."""
    n = len(sweep.seeds)
    if shares_pretraining(sweep, g):
        return n * (sum(s.iterations for s in g.config.pretraining)
                    + len(g.points) * g.config.main.iterations)
    return len(g.points) * n * sum(s.iterations for s in g.config.stages)


# ---------------------------------------------------------------------------------------
# The sweep

def describe(sweep: Sweep) -> dict:
    """What identifies a sweep's results (checked on --resume)."""
    return {"format": SWEEP_FORMAT, "name": sweep.name, "base": sweep.base,
            "seeds": sweep.seeds, "stages": [s.name for s in sweep.configs[0].stages
                                             [:sweep.stages]],
            "score": sweep.score, "axes": sweep.axes,
            "points": [c.digest() for c in sweep.configs],
            "groups": [g.points for g in sweep.groups]}


def _group_digest(sweep: Sweep, gi: int) -> str:
    return config_mod._digest([describe(sweep), gi])


def run_sweep(path: str | Path, out: str | Path, *, resume: bool = False,
              progress: bool = True, one_by_one: bool = False,
              stop_after: int | None = None, memory_limit: int | None = None) -> dict:
    """Run every point of the sweep file ``path`` for its seeds and write the table, the
    best point and the figures to ``out``. ``one_by_one``: every point its own program
    (as running them one after another would), for comparison. ``stop_after`` chunks,
    raise ``run.RunInterrupted`` (a test seam)."""
    sweep = load_sweep(path, memory_limit)
    if one_by_one:
        sweep = sweep._replace(groups=[Group([i], *_group_config(
            [run_config(sweep.configs[i], sweep.stages)])) for i in range(len(sweep.points))])
    check_memory(sweep, memory_limit)
    out = Path(out)
    _check_out(out, sweep, resume)
    (out / "groups").mkdir(parents=True, exist_ok=True)
    spec = describe(sweep)
    if not (out / "sweep.json").exists():
        with atomic_path(out / "sweep.json") as tmp:
            tmp.write_text(json.dumps(spec, indent=1) + "\n")

    t0 = time.time()
    total = sum(group_iterations(sweep, g) for g in sweep.groups)
    done_groups = [gi for gi in range(len(sweep.groups)) if (out / "groups" /
                                                            f"g{gi}.npz").exists()]
    from tqdm import tqdm
    bar = tqdm(total=total, desc=f"sweep {sweep.name}", unit="run-it", disable=not progress,
               dynamic_ncols=True, smoothing=0.3,
               initial=sum(group_iterations(sweep, sweep.groups[gi]) for gi in done_groups))
    scores = {gi: _read_group(out, sweep, gi)[1] for gi in done_groups}
    groups_run = 0

    def note():
        done = sum(len(sweep.groups[gi].points) for gi in scores)
        best = _best_so_far(sweep, scores)
        text = f"points {done}/{len(sweep.points)}"
        if best is not None:
            text += f" · best {sweep.score} {best[1]:.3f} (point {best[0]})"
        bar.set_postfix_str(text)

    note()
    try:
        for gi, g in enumerate(sweep.groups):
            if gi in scores:
                continue
            ckpt = out / "groups" / f"g{gi}.checkpoint.npz"
            n_runs = len(g.points) * len(sweep.seeds)
            metrics = run_group(sweep, g, ckpt, _group_digest(sweep, gi),
                                on_chunk=lambda k, n=n_runs: bar.update(round(k * n)),
                                stop_after=stop_after)
            groups_run += 1
            scores[gi] = _write_group(out, sweep, gi, metrics)
            ckpt.unlink(missing_ok=True)
            note()
    finally:
        bar.close()
    table = point_table(sweep, scores, {gi: _read_group(out, sweep, gi)[0]
                                        for gi in range(len(sweep.groups))})
    programs = sweep_programs(sweep)
    summary = {"sweep": sweep.name, "description": sweep.description, "base": sweep.base,
               "score": sweep.score, "score_label": SCORES[sweep.score].label,
               "seeds": sweep.seeds, "points": len(sweep.points),
               "groups": len(sweep.groups), "groups_run_now": groups_run,
               "programs": len(programs),
               "compiles": sum(getattr(f, "_cache_size", lambda: 0)() for f in programs),
               "traced": [sorted(g.traced) for g in sweep.groups],
               "one_by_one": one_by_one, "wall_s": round(time.time() - t0, 1),
               "runs": len(sweep.points) * len(sweep.seeds), "commit": code_commit()}
    summary["points_x_seeds_per_hour"] = (round(3600 * summary["runs"] / summary["wall_s"], 1)
                                          if not done_groups and summary["wall_s"] else None)
    return write_outputs(out, sweep, table, summary)


def sweep_programs(sweep: Sweep) -> list:
    """The distinct jitted programs (training chunks, evaluation) the sweep's groups run:
    one per stage and shape, whatever the rates, activations, widths or lengths."""
    seen = {}
    for g in sweep.groups:
        if shares_pretraining(sweep, g):   # the cached pre-training's own programs
            programs = [(s, frozenset()) for s in g.config.pretraining]
            programs.append((g.config.main, g.traced))
        else:
            programs = [(s, g.traced) for s in g.config.stages]
        for stage, traced in programs:
            f = run.make_chunk(g.config, stage, "local", None, traced)
            seen[id(f)] = f
        f = run.make_evaluate(g.config, None, g.traced)
        seen[id(f)] = f
    return list(seen.values())


def _check_out(out: Path, sweep: Sweep, resume: bool) -> None:
    if out.exists() and not out.is_dir():
        raise JcountError(f"--out {out} is a file, not a folder")
    held = out / "sweep.json"
    if not resume:
        if held.exists():
            raise JcountError(f"--out {out} already holds a sweep (sweep.json); pass "
                              f"--resume to continue it, or choose another --out")
        return
    if not held.exists():
        raise JcountError(f"--resume: {out} holds no sweep (no sweep.json)")
    try:
        old = json.loads(held.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise JcountError(f"--resume: {held} is corrupt ({e})") from None
    new = json.loads(json.dumps(describe(sweep)))
    if old != new:
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        raise JcountError(f"--resume: {held} is a different sweep (differs in: "
                          f"{', '.join(diff)})")


def _write_group(out: Path, sweep: Sweep, gi: int, metrics: dict) -> np.ndarray:
    """Save a finished group's metrics and return its scores [points, seeds]."""
    g = sweep.groups[gi]
    stages = [s.name for s in g.config.stages]
    sc = point_scores(metrics, stages, g.config.eval_every, sweep.score)
    arrays = {f"{stage}/{k}": v for stage, m in metrics.items() for k, v in m.items()}
    arrays.update(points=np.asarray(g.points, np.int64),
                  seeds=np.asarray(sweep.seeds, np.int64), scores=sc.astype(np.float64),
                  **{f"score/{name}": point_scores(metrics, stages, g.config.eval_every,
                                                   name)
                     for name in SCORES})
    run.save_npz(out / "groups" / f"g{gi}.npz", arrays)
    return sc.reshape(len(g.points), len(sweep.seeds))


def _read_group(out: Path, sweep: Sweep, gi: int) -> tuple[dict, np.ndarray]:
    path = out / "groups" / f"g{gi}.npz"
    z = run.load_npz(path, "sweep group results",
                     "delete it and run the sweep with --resume to redo that group")
    g = sweep.groups[gi]
    if "scores" not in z or z["points"].tolist() != g.points:
        raise JcountError(f"{path} does not hold group {gi}'s points {g.points}; delete it "
                          f"to run the group again")
    return z, z["scores"].reshape(len(g.points), len(sweep.seeds))


def _best_so_far(sweep: Sweep, scores: dict):
    sign = 1 if SCORES[sweep.score].higher_is_better else -1
    best = None
    for gi, sc in scores.items():
        for i, point in enumerate(sweep.groups[gi].points):
            m = float(np.mean(sc[i]))
            if best is None or sign * m > sign * best[1]:
                best = (point, m)
    return best


def point_table(sweep: Sweep, scores: dict, groups: dict | None = None) -> list[dict]:
    """One row per point: its values, mean score, 95 % CI over seeds, per-seed scores;
    with ``groups`` (each group's saved arrays), every score's mean over seeds too."""
    rows = [None] * len(sweep.points)
    for gi, sc in scores.items():
        g = sweep.groups[gi]
        for i, point in enumerate(g.points):
            mean, half = mean_ci(np.asarray(sc[i], np.float64))
            rows[point] = {"point": point, "group": gi, **sweep.points[point],
                           "mean": round(float(mean), 4), "ci_low": _round(mean - half),
                           "ci_high": _round(mean + half),
                           "per_seed": [round(float(x), 4) for x in sc[i]]}
            if groups is not None:
                z, n = groups[gi], len(sweep.seeds)
                rows[point]["scores"] = {
                    name: _round(np.mean(z[f"score/{name}"].reshape(-1, n)[i]))
                    for name in SCORES if f"score/{name}" in z}
    return rows


def _round(x) -> float | None:
    x = float(x)
    return round(x, 4) if math.isfinite(x) else None


def best_point(table: list[dict], score: str) -> dict:
    """The point of best mean score (the first of equals)."""
    sign = 1 if SCORES[score].higher_is_better else -1
    return max(table, key=lambda r: (sign * r["mean"], -r["point"]))


def write_outputs(out: Path, sweep: Sweep, table: list[dict], summary: dict) -> dict:
    """Write the table, the best point's config, the figures and the summary."""
    axes = list(sweep.axes)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["point", "group", *axes, "mean", "ci_low", "ci_high",
                *[f"seed_{s}" for s in sweep.seeds]])
    for r in table:
        w.writerow([r["point"], r["group"], *[json.dumps(r[a]) if isinstance(r[a], list)
                                              else r[a] for a in axes],
                    r["mean"], r["ci_low"], r["ci_high"], *r["per_seed"]])
    with atomic_path(out / "points.csv") as tmp:
        tmp.write_text(buf.getvalue())
    with atomic_path(out / "points.json") as tmp:
        tmp.write_text(json.dumps(run.json_safe(table), indent=1) + "\n")
    best = best_point(table, sweep.score)
    cfg = sweep.configs[best["point"]]
    with atomic_path(out / "best.toml") as tmp:
        tmp.write_text(f"# The best point of sweep {sweep.name} ({SCORES[sweep.score].label} "
                       f"{best['mean']:.3f}, point {best['point']}: "
                       f"{ {a: best[a] for a in axes} }).\n"
                       f"# Run it: jcount study {out / 'best.toml'}\n"
                       + config_mod.to_toml(cfg))
    summary = {**summary, "best": best, "importance": importance(sweep, table)}
    from jcount import sweep_figures
    summary["figures"] = sweep_figures.figures(sweep, table, out / "figures")
    summary = run.json_safe(summary)
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def marginal(sweep: Sweep, table: list[dict], axis: str) -> dict[str, list[float]]:
    """Per value of ``axis``: the mean score over the points with it, and the best."""
    out = {"values": [], "mean": [], "best": []}
    for v in sweep.axes[axis]:
        rows = [r["mean"] for r in table if r[axis] == v]
        out["values"].append(v)
        out["mean"].append(round(float(np.mean(rows)), 4))
        out["best"].append(round(float(np.max(rows)), 4))
    return out


def importance(sweep: Sweep, table: list[dict]) -> dict[str, float]:
    """How much each axis moves the score: the range of its marginal means."""
    return {a: round(float(np.ptp(marginal(sweep, table, a)["mean"])), 4)
            for a in sweep.axes}


# ---------------------------------------------------------------------------------------
# Reading a sweep's results (the notebook, the README)

def load_results(out: str | Path) -> tuple[dict, list[dict]]:
    """(summary, table of points) of a finished sweep in ``out``."""
    out = Path(out)
    for name in ("summary.json", "points.json"):
        if not (out / name).exists():
            raise JcountError(f"{out} holds no finished sweep ({name} is missing)")
    summary = read_json(out / "summary.json", "sweep summary")
    table = read_json(out / "points.json", "sweep table")
    return summary, table


def table_markdown(table: list[dict], axes, top: int | None = None,
                   higher_is_better: bool = True) -> str:
    """The points as a Markdown table, best first (``top``: only that many)."""
    sign = -1 if higher_is_better else 1
    rows = sorted(table, key=lambda r: (sign * r["mean"], r["point"]))[:top]
    head = ["point", *axes, "mean", "95 % CI", "per seed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        ci = ("n/a" if r["ci_low"] is None else f"{r['ci_low']:.3f} to {r['ci_high']:.3f}")
        lines.append("| " + " | ".join([str(r["point"]), *[str(r[a]) for a in axes],
                                        f"{r['mean']:.3f}", ci,
                                        ", ".join(f"{x:.3f}" for x in r["per_seed"])]) + " |")
    return "\n".join(lines)
