"""A config's files: ``to_toml`` writes a config (``Config.to_dict``'s fields), ``from_dict``
and ``load_toml`` read one back, checking every table and field by name."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from jcount.config import (SEARCH_FIELDS, Config, LengthSearch, NetworkConfig,
                           StageConfig, _defaults)
from jcount.config.checks import fail


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} to TOML")


def to_toml(cfg: Config) -> str:
    d = cfg.to_dict()
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items()
             if k not in ("network", "pretraining", "main")]
    lines += ["", "[network]"] + [f"{k} = {_toml_value(v)}" for k, v in d["network"].items()]
    stages = [("pretraining", s) for s in d["pretraining"]]
    if d["main"] is not None:
        stages.append(("main", d["main"]))
    for table, stage in stages:
        header = f"[[{table}]]" if table == "pretraining" else "[main]"
        lines += ["", header] + [f"{k} = {_toml_value(v)}" for k, v in stage.items()
                                 if v is not None]
    return "\n".join(lines) + "\n"


def _search_from_dict(where: str, d) -> LengthSearch | None:
    """A stage's ``search`` table; one without lengths and every other field at its
    default (``{}`` or ``lengths = []``, as a study file that extends a search writes)
    is no search."""
    if not isinstance(d, dict):
        fail(where, f"must be a table (lengths, refine, per_program, curves), got {d!r}")
    unknown = sorted(set(d) - set(SEARCH_FIELDS))
    if unknown:
        fail(where, f"unknown field(s) {unknown}; known: {', '.join(SEARCH_FIELDS)}")
    d = dict(d)
    if isinstance(d.get("lengths"), list):
        d["lengths"] = tuple(d["lengths"])
    defaults = _defaults(LengthSearch)
    if not d.get("lengths") and all(d[f] == defaults[f] for f in d if f != "lengths"):
        return None
    try:
        return LengthSearch(**d)
    except TypeError as e:
        fail(where, str(e))


def _stage_from_dict(where: str, d: dict) -> StageConfig:
    """A stage from its table. A search's fields written as the stage's own (every
    config file from before the ``search`` table: ``lengths``, ``refine``,
    ``lengths_per_program``, ``search_curves``) read into its ``search``."""
    d = dict(d)
    flat = {f: d.pop(old) for f, old in SEARCH_FIELDS.items() if old in d}
    if flat and "search" in d:
        fail(where, f"a length search is its [search] table: {sorted(flat)} beside it")
    known = {f.name for f in dataclasses.fields(StageConfig)}
    unknown = sorted(set(d) - known)
    if unknown:
        fail(where, f"unknown field(s) {unknown}")
    if "skills" in d:
        d["skills"] = tuple(d["skills"])
    if d.get("schedule") is not None:
        d["schedule"] = tuple(tuple(p) for p in d["schedule"])
    if flat or "search" in d:
        d["search"] = _search_from_dict(f"{where}.search", d.pop("search", flat))
    try:
        return StageConfig(**d)
    except TypeError as e:
        fail(where, str(e))


def from_dict(d: dict) -> Config:
    known = {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(d) - known)
    if unknown:
        fail("", f"unknown field(s) {unknown}")
    d = dict(d)
    net = d.pop("network", {})
    unknown = sorted(set(net) - {f.name for f in dataclasses.fields(NetworkConfig)})
    if unknown:
        fail("network", f"unknown field(s) {unknown}")
    pre = tuple(_stage_from_dict(f"pretraining[{i}]", s)
                for i, s in enumerate(d.pop("pretraining", ())))
    main = d.pop("main", None)
    main = _stage_from_dict("main", main) if main is not None else None
    return Config(network=NetworkConfig(**net), pretraining=pre, main=main, **d)


def load_toml(path: str | Path) -> Config:
    from jcount.io import read_toml
    return from_dict(read_toml(path, "config file"))
