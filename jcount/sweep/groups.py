"""Which points of a sweep share one program (architecture.md "Sweeps"): traced values never
split a group; Hidden 3 / Hidden 4 widths are padded where the cost model says the
padding costs less than the compiles it saves; anything else that decides a shape gets
a program of its own."""
from __future__ import annotations

import dataclasses
import json
from typing import NamedTuple

from jcount.config import INIT_ONLY, LABELS, Config
from jcount.engine import cost
from jcount.engine.programs import ACTIVATION_FIELDS, VALUE_FIELDS, WIDTH_FIELDS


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
    """What decides a program's shapes and everything it computes but each run's values
    (``programs.VALUE_FIELDS``), what only the initialisation reads and the labels;
    ``widths``: Hidden 3 / Hidden 4 widths are shapes too."""
    d = cfg.to_dict()
    for f in VALUE_FIELDS["network"] + tuple(INIT_ONLY) + (() if widths else WIDTH_FIELDS):
        d["network"].pop(f, None)
    for s in list(d["pretraining"]) + ([d["main"]] if d["main"] else []):
        for f in VALUE_FIELDS["stage"]:
            s.pop(f, None)
    for f in VALUE_FIELDS["config"] + LABELS:
        d.pop(f, None)
    return json.dumps(d, sort_keys=True, default=list)


def _group_config(cfgs: list[Config]) -> tuple[Config, frozenset]:
    """The program of points ``cfgs`` (same shape key): widest widths, longest stages."""
    first = cfgs[0]
    net = dataclasses.replace(first.network,
                              hidden3=max(c.network.hidden3 for c in cfgs),
                              hidden4=max(c.network.hidden4 for c in cfgs))
    traced = set()
    if len({tuple(getattr(c.network, f) for f in ACTIVATION_FIELDS) for c in cfgs}) > 1:
        traced.add("activations")
    if len({tuple(getattr(c.network, f) for f in WIDTH_FIELDS) for c in cfgs}) > 1:
        traced.add("widths")
    stages = []
    for i, s in enumerate(first.stages):
        longest = max(c.stages[i].iterations for c in cfgs)
        if len({c.stages[i].iterations for c in cfgs}) > 1:
            traced.add("lengths")
        # a warm-up in any point ramps the group's program (each run its own lengths,
        # 0 for none: ``programs.Program.ramped``)
        warmups = {f: max(getattr(c.stages[i], f) for c in cfgs)
                   for f in ("shared_warmup", "head_warmup")}
        stages.append(dataclasses.replace(s, iterations=longest, **warmups))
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


