"""A multiverse file read and checked before anything trains: its universes (a grid or a
list of overrides of the calibration knobs, each applied to the pre-training and to
Studies 1-3 alike), its seeds, the gate every universe must pass, and one verdict rule
per finding (``findings.effects``), all stated before the runs.

    description = "..."
    scale = "paper"
    seeds = 30                         # a count (0..N-1) or a list
    [axes]                             # a grid: every combination is a universe ...
    "network.trigger_value" = [1.0, 10.0]
    [[universe]]                       # ... or a list (not both); {} is today's defaults
    name = "sgd"
    "network.optimizer" = "sgd"
    [gate]                             # the preconditions (SPEC 5a), never skills 4-6
    pointing = 0.97                    # after each pre-training, mean over seeds
    pointing_seed = 0.90               # ... and every seed
    words = 0.99                       # recitation and do-nothing after the last one
    kept = 0.80                        # calibration phase 5's "kept" over Studies 1-2
    [verdicts.best]                    # one table per finding: effects.Rule's fields
    test = "greater"
    pairs = [["count_point", "count_nopoint"], ["count_point", "puppet"]]
"""
from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import NamedTuple

from jcount import JcountError, studies
from jcount.config import Config
from jcount.config.checks import SCALES
from jcount.findings import effects
from jcount.findings.report import FINDINGS
from jcount.io import read_toml
from jcount.sweep.spec import override

_KEYS = {"description", "scale", "seeds", "axes", "universe", "gate", "verdicts"}
# what makes a study the paper's study, not a calibration choice: no universe moves it
_STUDY_FIELDS = ("main.skills", "main.schedule", "main.search", "main.iterations",
                 "main.puppet_errors")
_RULE_KEYS = {"test", "pairs", "on", "alpha", "margin"}


class Gate(NamedTuple):
    """The preconditions a universe must meet to be used for any finding."""
    pointing: float = 0.97        # pointing after each pre-training, mean over seeds
    pointing_seed: float = 0.90   # ... every seed
    words: float = 0.99           # recitation's and do-nothing's after the last
    kept: float = 0.80            # the mean over Studies 1-2 of calibration 5's "kept"


class Universe(NamedTuple):
    name: str
    knobs: dict                   # dotted field -> value, as the file sets them
    pretraining: Config
    configs: dict[int, Config]    # study -> its config in this universe
    default: bool                 # its configs are today's defaults'


class Multiverse(NamedTuple):
    name: str
    description: str
    scale: str
    seeds: list[int]
    universes: list[Universe]
    gate: Gate
    rules: dict[str, effects.Rule]


def _fail(where: str, message: str):
    raise JcountError(f"multiverse {where}: {message}")


def _seeds(where: str, seeds) -> list[int]:
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 2:
            _fail(where, f"seeds must be >= 2 (the findings' tests need a spread), got "
                         f"{seeds}")
        return list(range(seeds))
    if not (isinstance(seeds, list) and len(seeds) >= 2 and all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
        _fail(where, f"seeds must be a count or a list of at least 2 seeds >= 0, got "
                     f"{seeds!r}")
    if len(set(seeds)) != len(seeds):
        _fail(where, f"a seed is listed twice: {seeds}")
    return list(seeds)


def _knob_sets(where: str, data: dict) -> list[tuple[str, dict]]:
    """(name, overrides) of each universe, from ``[axes]`` or ``[[universe]]``."""
    axes, listed = data.get("axes"), data.get("universe")
    if (axes is None) == (listed is None):
        _fail(where, "needs either an [axes] grid or a [[universe]] list (one of them)")
    out = []
    if axes is not None:
        if not isinstance(axes, dict) or not axes:
            _fail(where, "[axes] needs at least one knob")
        for k, v in axes.items():
            if not isinstance(v, list) or not v:
                _fail(where, f"[axes] {k} must be a non-empty list of values, got {v!r}")
            if len({json.dumps(x) for x in v}) != len(v):
                _fail(where, f"[axes] {k} lists a value twice: {v}")
        for combo in itertools.product(*axes.values()):
            knobs = dict(zip(axes, combo))
            out.append((", ".join(f"{k}={json.dumps(v)}" for k, v in knobs.items()), knobs))
    else:
        if not isinstance(listed, list) or not listed:
            _fail(where, "[[universe]] needs at least one universe")
        for i, u in enumerate(listed):
            knobs = {k: v for k, v in u.items() if k != "name"}
            out.append((str(u.get("name", f"universe {i}")), knobs))
    names = [n for n, _ in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        _fail(where, f"two universes are named {twice[0]!r}")
    return out


def _gate(where: str, raw) -> Gate:
    raw = raw or {}
    unknown = sorted(set(raw) - set(Gate._fields))
    if unknown:
        _fail(where, f"[gate] has unknown field(s) {unknown}; known: "
                     f"{', '.join(Gate._fields)}")
    for k, v in raw.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
            _fail(where, f"[gate] {k} = {v!r}: an accuracy in [0, 1]")
    return Gate(**{k: float(v) for k, v in raw.items()})


def _rules(where: str, raw) -> dict[str, effects.Rule]:
    """One rule per finding, every finding stated (none is judged by a default the file
    does not show)."""
    raw = raw or {}
    missing = [f for f in FINDINGS if f not in raw]
    if missing:
        _fail(where, f"[verdicts] states no rule for {', '.join(missing)}: each finding's "
                     f"rule is stated in the file, before the runs")
    rules = {}
    for finding, r in raw.items():
        if not isinstance(r, dict):
            _fail(where, f"[verdicts.{finding}] must be a table")
        unknown = sorted(set(r) - _RULE_KEYS)
        if unknown:
            _fail(where, f"[verdicts.{finding}] has unknown field(s) {unknown}; known: "
                         f"{', '.join(sorted(_RULE_KEYS))}")
        try:
            pairs = tuple(tuple(p) for p in r.get("pairs", ()))
            rule = effects.Rule(finding, r.get("test", ""), pairs, r.get("on", "final"),
                                float(r.get("alpha", 0.05)), float(r.get("margin", 0.05)))
            rules[finding] = effects.check_rule(rule)
        except (TypeError, ValueError) as e:
            _fail(where, f"[verdicts.{finding}]: {e}")
        except JcountError as e:
            _fail(where, str(e))
    return rules


def load_multiverse(path: str | Path) -> Multiverse:
    """Read and check a multiverse file and build every universe's configs, before any
    compile; errors name the file and the problem."""
    path = Path(path)
    where = str(path)
    data = read_toml(path, "multiverse file")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        _fail(where, f"unknown field(s) {unknown}; known: {', '.join(sorted(_KEYS))}")
    scale = data.get("scale", "paper")
    if scale not in SCALES:
        _fail(where, f"scale must be one of {', '.join(SCALES)}, got {scale!r}")
    seeds = _seeds(where, data.get("seeds", 30))
    gate = _gate(where, data.get("gate"))
    rules = _rules(where, data.get("verdicts"))
    base_pre = studies.pretraining_config(scale)
    base = {n: studies.study_config(n, scale) for n in studies.STUDIES}
    digests = {n: c.digest() for n, c in base.items()}
    universes = []
    for name, knobs in _knob_sets(where, data):
        at = f"multiverse {where} universe {name!r}"
        fixed = [k for k in knobs if k in _STUDY_FIELDS or k.startswith("main.search.")]
        if fixed:
            _fail(where, f"universe {name!r} sets {fixed[0]}, which defines the paper's "
                         f"studies, not a calibration choice")
        pre = override(base_pre, {k: v for k, v in knobs.items()
                                  if not k.startswith("main.")}, at)
        configs = {n: override(c, knobs, at) for n, c in base.items()}
        keys = {c.pretraining_key() for c in configs.values()} | {pre.pretraining_key()}
        if len(keys) > 1:
            _fail(where, f"universe {name!r}: its studies' pre-trainings differ; a "
                         f"universe's knobs must reach the pre-training and the studies "
                         f"alike")
        default = all(configs[n].digest() == digests[n] for n in configs)
        universes.append(Universe(name, knobs, pre, configs, default))
    return Multiverse(path.stem, data.get("description", ""), scale, seeds, universes,
                      gate, rules)
