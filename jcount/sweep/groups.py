"""Which points of a sweep share one program (design.md "Sweeps"): traced values never
split a group; Hidden 3 / Hidden 4 widths are padded where the cost model says the
padding costs less than the compiles it saves; anything else that decides a shape gets
a program of its own."""
from __future__ import annotations

import dataclasses
import json
from typing import NamedTuple

from jcount import cost
from jcount.config import INIT_ONLY, Config

# the stage fields and network fields a program traces (they never split a group)
_TRACED_STAGE = ("eta_num", "eta_gest", "iterations")
_ACT_FIELDS = ("conv_activation", "hidden3_activation", "hidden4_activation")


class Group(NamedTuple):
    """Points that run as one program."""
    points: list[int]
    config: Config                  # the program's config: padded widths, longest stages
    traced: frozenset               # which of programs.TRACED vary within the group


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
    for f in INIT_ONLY:                         # read by the initialisation alone
        d["network"].pop(f, None)
    if not widths:
        d["network"].pop("hidden3")
        d["network"].pop("hidden4")
    for s in list(d["pretraining"]) + ([d["main"]] if d["main"] else []):
        for f in _TRACED_STAGE:
            s.pop(f)
    d.pop("study")
    d.pop("scale")
    d.pop("rate_scale")         # traced: it multiplies the rates
    d.pop("closed_share", None)  # traced: a mix's share (Knobs)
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
    group, _ = _group_config(cfgs)
    flops = sum(cost.flops_per_iteration(group, s.n_sub_batches * 10, "local") * s.iterations
                for s in group.stages)
    return len(cfgs) * n_seeds * flops / cost.FLOPS_PER_S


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
            compile_s = cost.COMPILE_S_PER_STAGE * n_stages + cost.COMPILE_S_EVAL
            pad_here = padded - apart < compile_s * (len(parts) - 1)
        else:
            pad_here = bool(pad)
        for p in ([members] if pad_here else parts):
            cfg, traced = _group_config([cut[i] for i in p])
            groups.append(Group(p, cfg, traced))
    return groups


