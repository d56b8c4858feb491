"""The paper's three studies (paper, "Experimental studies"; architecture.md "The run"), defined by
the TOML files beside this module, at the paper's scale or a quick one.

A study file holds ``study`` (1, 2 or 3: which of the paper's analyses apply), an optional
``description``, the ``[main]`` training stage (the fields of ``StageConfig``), optionally
``[network]`` and top-level ``Config`` fields, ``[pretraining.NAME]`` tables (fields of
the shared pre-training's stage NAME, e.g. ``shared_warmup``), and ``[quick]``: the quick
scale's
iteration counts (``main``, and ``lengths`` and ``refine`` of a length search's
``[main.search]``). ``pretraining.toml``
holds the two pre-training sessions every study shares. ``jcount study FILE.toml`` runs a
study file of your own, or a whole config (with its ``[[pretraining]]`` stages, as a
sweep's ``best.toml`` holds), used as it is, at its own scale.
"""
from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import tomllib

from jcount import JcountError
from jcount.config import Config, from_dict
from jcount.config.checks import SCALES
from jcount.io import read_toml

STUDIES = (1, 2, 3)

_STUDY_KEYS = {"study", "description", "main", "quick", "network", "pretraining"} | {
    f.name for f in dataclasses.fields(Config)} - {"scale", "study"}


def _packaged(name: str) -> dict:
    text = resources.files(__name__).joinpath(name).read_text()
    return tomllib.loads(text)


def check_study(study, where: str = "") -> int:
    """Study ``study`` as 1, 2 or 3: an int, or its digits (an argument's). A bool or a
    float is no study number (TOML's ``2.5`` or ``true`` are refused, not rounded);
    ``where`` names the file's field it came from, which must be an integer."""
    number = None
    if isinstance(study, int) and not isinstance(study, bool):
        number = study
    elif isinstance(study, str) and study.strip().isdigit() and not where:
        number = int(study)
    if number not in STUDIES:
        at = f"{where}: " if where else ""
        # a file's field names a study by its number alone; an argument may be a file
        also = "" if where else " (or a study .toml file)"
        raise JcountError(f"{at}unknown study {study!r}; known: 1, 2, 3{also}")
    return number


def check_scale(scale: str) -> str:
    if scale not in SCALES:
        raise JcountError(f"unknown scale {scale!r}; known: {', '.join(SCALES)}")
    return scale


def _quick(where: str, quick: dict, known: set[str]) -> dict:
    unknown = sorted(set(quick) - known)
    if unknown:
        raise JcountError(f"{where} [quick]: unknown field(s) {unknown}; known: "
                          f"{', '.join(sorted(known))}")
    return quick


def pretraining_config(scale: str = "paper", **overrides) -> Config:
    """The two pre-training sessions alone (shared by every study)."""
    scale = check_scale(scale)
    data = _packaged("pretraining.toml")
    stages = [dict(s) for s in data["pretraining"]]
    quick = _quick("pretraining.toml", data.get("quick", {}),
                   {s["name"] for s in stages} | {"test_batches"})
    test_batches = 50
    if scale == "quick":
        for s in stages:
            s["iterations"] = quick.get(s["name"], s["iterations"])
        test_batches = quick.get("test_batches", test_batches)
    cfg = from_dict({"pretraining": stages, "scale": scale, "test_batches": test_batches})
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


def study_file(study) -> tuple[str, dict]:
    """(where, contents) of study ``study``: 1, 2, 3 or the path of a study file. A file
    with ``extends = N`` is study N's file with this file's values on top (its tables
    merged key by key); a value the file sets itself wins at every scale: the
    inherited ``[quick]`` shortens only what the file leaves unset (``_inherited_quick``)."""
    if isinstance(study, (str, Path)) and str(study).endswith(".toml"):
        path = Path(study)
        data = read_toml(path, "study file")
        if "extends" in data:
            data = dict(data)
            n = check_study(data.pop("extends"), f"{path}: extends")
            base = _packaged(f"study{n}.toml")
            own = data
            data = {**base, **data, **{k: {**base[k], **data[k]} for k in data
                                       if isinstance(data[k], dict) and
                                       isinstance(base.get(k), dict)}}
            data["quick"] = _inherited_quick(base.get("quick", {}), own)
        return str(path), data
    n = check_study(study)
    return f"study{n}.toml", _packaged(f"study{n}.toml")


def _inherited_quick(quick: dict, own: dict) -> dict:
    """The quick table a study file that extends another reads: the base's, but for the
    values the file sets itself (``[main] iterations``, its search's ``lengths`` and
    ``refine``), which its quick scale keeps, and with the file's own ``[quick]`` on
    top."""
    main = own.get("main", {}) if isinstance(own.get("main"), dict) else {}
    search = main.get("search", {}) if isinstance(main.get("search"), dict) else {}
    set_by_file = {"main": "iterations" in main, "lengths": "lengths" in search,
                   "refine": "refine" in search}
    kept = {k: v for k, v in quick.items() if not set_by_file.get(k, False)}
    own_quick = own.get("quick", {})
    return {**kept, **own_quick} if isinstance(own_quick, dict) else own_quick


def study_config(study, scale: str = "paper", **overrides) -> Config:
    """Pre-training followed by the main training of ``study`` (1, 2, 3 or a study file)."""
    where, data = study_file(study)
    if isinstance(data.get("pretraining"), list):  # a whole config (a sweep's best.toml)
        try:
            cfg = from_dict(data)
        except JcountError as e:
            raise JcountError(f"{where}: {e}") from None
        if cfg.main is None or cfg.study not in STUDIES:
            raise JcountError(f"{where}: a whole config needs `study = 1, 2 or 3` and a "
                              f"[main] table")
        return dataclasses.replace(cfg, **overrides) if overrides else cfg
    unknown = sorted(set(data) - _STUDY_KEYS)
    if unknown:
        raise JcountError(f"{where}: unknown field(s) {unknown}")
    if "study" not in data:
        raise JcountError(f"{where}: needs `study = 1, 2 or 3` (which analyses apply)")
    number = check_study(data["study"], f"{where}: study")
    if not isinstance(data.get("main"), dict):
        raise JcountError(f"{where}: needs a [main] table (the main training stage)")
    main = dict(data["main"])
    main.setdefault("name", "main")
    quick = _quick(where, data.get("quick", {}), {"main", "lengths", "refine"})

    own_pre = data.get("pretraining", {})
    if not isinstance(own_pre, dict) or not all(isinstance(v, dict) for v in own_pre.values()):
        raise JcountError(f"{where}: [pretraining.NAME] tables set fields of the shared "
                          f"pre-training's stages, got {own_pre!r}")

    def build(scale, main):
        d = pretraining_config(scale).to_dict()
        stages = {st["name"]: st for st in d["pretraining"]}
        for name, fields in own_pre.items():
            if name not in stages:
                raise JcountError(f"{where}: [pretraining.{name}]: no such pre-training "
                                  f"stage; known: {', '.join(stages)}")
            stages[name].update(fields)
        d.update({k: v for k, v in data.items()
                  if k not in ("study", "description", "main", "quick", "network",
                               "pretraining")})
        d["network"].update(data.get("network", {}))
        d.update(study=number, main=main)
        try:
            return from_dict(d)
        except JcountError as e:
            raise JcountError(f"{where}: {e}") from None

    # The file's own values are checked as written, at any scale: the quick table
    # shortens a valid study, it never hides an invalid one.
    cfg = build("paper", main)
    if check_scale(scale) == "quick":
        main["iterations"] = quick.get("main", main.get("iterations"))
        if isinstance(main.get("search"), dict) and main["search"].get("lengths"):
            main["search"] = {**main["search"], **{f: quick[f] for f in ("lengths", "refine")
                                                   if f in quick}}
        cfg = build("quick", main)
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


def scale_changes(study, scale: str) -> list[str]:
    """What ``scale`` changes of the study's values as written (its paper scale): one
    line per changed field, e.g. "main.iterations 2000 -> 800", so that no value a user
    set is replaced without a word."""
    if check_scale(scale) == "paper" or isinstance(study_file(study)[1].get("pretraining"),
                                                   list):
        return []
    paper, cfg = study_config(study, "paper"), study_config(study, scale)
    lines = []
    fmt = lambda v: str(list(v)) if isinstance(v, tuple) else str(v)
    for a, b in zip(paper.stages, cfg.stages):
        pairs = [("iterations", a, b)] + ([("search.lengths", a.search, b.search),
                                           ("search.refine", a.search, b.search)]
                                          if a.search and b.search else [])
        for f, x, y in pairs:
            old, new = getattr(x, f.split(".")[-1]), getattr(y, f.split(".")[-1])
            if old != new:
                lines.append(f"{a.name}.{f} {fmt(old)} -> {fmt(new)}")
    if paper.test_batches != cfg.test_batches:
        lines.append(f"test_batches {paper.test_batches} -> {cfg.test_batches}")
    return lines


def description(study) -> str:
    return study_file(study)[1].get("description", "")


def default_out(study, scale: str) -> str:
    """results/study<N> at the paper's scale, results/study<N>-quick at the quick one (a
    study file: its name instead of study<N>)."""
    name = Path(study).stem if isinstance(study, str) else f"study{study}"
    return f"results/{name}" + ("" if scale == "paper" else f"-{scale}")
