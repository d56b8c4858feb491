"""The late loss spikes of the pre-training (decisions.md "Calibration"): how many, where,
and what Adam does before one.

    python experiments/loss_spikes.py count DIR [DIR ...]
    python experiments/loss_spikes.py trace [--seeds 10 26] [--conv-bias-init -0.2]
                                            [--iterations 1300]
    python experiments/loss_spikes.py around --seed 101 --spike 947

A spike: an iteration past 300 whose loss is more than 8x the median of the 50 before it
(each loss of each stage on its own). ``count`` reads the per-iteration losses of runs
(``DIR/metrics.npz``) and sweeps (``DIR/groups/g*.npz``, per point), and gives, per
point and stage, the seeds with a spike and the iterations. ``trace`` trains seeds'
gesture pre-training alone, one iteration at a time with the project's own update
(``learning.train_step``), recording per iteration the loss and, per layer, the
gradient's norm, the Adam step's RMS over the weights' RMS, the median per-weight rate
eta / (sqrt(v_hat) + eps) and the gradient's RMS over sqrt(v)'s RMS before the step (how
far the gradient stands above what Adam has come to expect); then, for every spike of
that run, those figures over the 20 iterations before it beside the run's median.

Writes ``results/evidence/loss-spikes.json`` (``--out``)."""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jcount
from jcount import studies
from jcount.config import before_phase5
from jcount.engine import data, learning, optim, programs
from jcount.scene.skills import SKILLS
from jcount.scene import layouts as layouts_mod
from jcount.scene import render

from _common import write_result

AFTER, WINDOW, FACTOR = 300, 50, 8.0


def spikes(loss: np.ndarray) -> list[int]:
    """The spike iterations of one loss curve [T]."""
    return [t for t in range(max(AFTER, WINDOW), len(loss))
            if loss[t] > FACTOR * np.median(loss[t - WINDOW:t])]


def _count_arrays(z, stages, seeds, name: str) -> list[dict]:
    out = []
    for stage in stages:
        key = f"{stage}/loss"
        if key not in z:
            continue
        loss = z[key]                                              # [R, T, 2]
        for which, col in (("number", 0), ("gesture", 1)):
            per_run = [spikes(loss[r, :, col]) for r in range(loss.shape[0])]
            hit = {int(seeds[r % len(seeds)]): its for r, its in enumerate(per_run) if its}
            out.append({"where": name, "stage": stage, "loss": which,
                        "runs": int(loss.shape[0]), "runs_with_spikes": len(hit),
                        "spikes": hit})
    return out


def _ratio(loss: np.ndarray) -> np.ndarray:
    """Each iteration's loss over the median of the WINDOW before it (NaN before)."""
    r = np.full(len(loss), np.nan)
    for t in range(WINDOW, len(loss)):
        r[t] = loss[t] / np.median(loss[t - WINDOW:t])
    return r


def same_batches(d: Path, stage: str = "gesture_pretraining", batches: int = 1000) -> dict:
    """Is a spike its batch? A sweep's points train each seed on the same batches (the
    data depend on the seed alone), so at a spike's iteration the other points' loss
    ratio says whether that batch is hard for every network; the same point's ratio on
    the same batch ``batches`` iterations away (its other pass) says whether it stays
    hard once learned. Beside them, how often any iteration's ratio exceeds 2 and 8."""
    curves = {}
    for g in sorted((d / "groups").glob("g*.npz")):
        if ".checkpoint" in g.name:
            continue
        z = np.load(g)
        points, seeds = z["points"].tolist(), z["seeds"].tolist()
        loss = z[f"{stage}/loss"]
        for pi, p in enumerate(points):
            for si, seed in enumerate(seeds):
                curves[(p, seed)] = _ratio(loss[pi * len(seeds) + si, :, 1])
    points = sorted({p for p, _ in curves})
    other, again = [], []
    for (p, seed), r in curves.items():
        for t in range(AFTER, len(r)):
            if r[t] > FACTOR:
                other += [curves[(q, seed)][t] for q in points if q != p]
                u = t + batches if t + batches < len(r) else t - batches
                if u >= WINDOW:
                    again.append(r[u])
    every = np.concatenate([r[AFTER:] for r in curves.values()])
    share = lambda a, x: float(np.mean(np.asarray(a) > x))
    return {"where": str(d), "stage": stage,
            "other_points_at_a_spike": {"n": len(other), "median": float(np.median(other)),
                                        "above_2": share(other, 2), "above_8": share(other, 8)},
            "same_batch_other_pass": {"n": len(again), "median": float(np.median(again)),
                                      "above_2": share(again, 2), "above_8": share(again, 8)},
            "every_iteration": {"above_2": share(every, 2), "above_8": share(every, 8)}}


def count(dirs) -> list[dict]:
    rows = []
    for d in map(Path, dirs):
        if (d / "metrics.npz").exists():
            z = np.load(d / "metrics.npz")
            rows += _count_arrays(z, [str(s) for s in z["stages"]], z["seeds"], str(d))
        for g in sorted((d / "groups").glob("g*.npz")) if (d / "groups").exists() else ():
            if ".checkpoint" in g.name:
                continue
            z = np.load(g)
            points, seeds = z["points"].tolist(), z["seeds"].tolist()
            stages = sorted({k.split("/")[0] for k in z.files if k.endswith("/loss")})
            for pi, p in enumerate(points):
                sub = {k: z[k][pi * len(seeds):(pi + 1) * len(seeds)] for k in z.files
                       if k.endswith("/loss")}
                rows += _count_arrays(sub, stages, seeds, f"{d} point {p}")
    return rows


def _pretraining_config(conv_bias_init: float | None):
    """The paper-scale pre-training, its conv biases from ``conv_bias_init`` (None: the
    default)."""
    cfg = before_phase5(studies.pretraining_config("paper"))   # what it measured
    if conv_bias_init is None:
        return cfg
    return dataclasses.replace(cfg, network=dataclasses.replace(
        cfg.network, conv_bias_init=conv_bias_init))


def _stats_fn(cfg, scene, skills, etas):
    net = cfg.network
    b1, b2, eps = optim.ADAM

    def stats(params, state, batch):
        loss = lambda p: learning.losses(p, net, scene, batch, cfg.reduction, "local",
                                         cfg.feedback)[0].gesture
        g = jax.grad(loss)(params)
        s = state["gesture"]
        t = (state["step"] + 1).astype(jnp.float32)
        d, new = optim.adam_direction(s, g, state["step"] + 1)
        rms = lambda a: jnp.sqrt(jnp.mean(a ** 2))
        out = {}
        for layer in params:
            if layer == "number":
                continue
            for leaf in params[layer]:
                name = f"{layer}.{leaf}"
                v_hat = new["v"][layer][leaf] / (1 - b2 ** t)
                out[f"{name}/grad_norm"] = jnp.sqrt(jnp.sum(g[layer][leaf] ** 2))
                out[f"{name}/step_over_weight"] = rms(etas[1] * d[layer][leaf]) / (
                    rms(params[layer][leaf]) + 1e-12)
                out[f"{name}/median_rate"] = jnp.median(
                    etas[1] / (jnp.sqrt(v_hat) + eps))
                out[f"{name}/surprise"] = rms(g[layer][leaf]) / (
                    jnp.sqrt(jnp.mean(s["v"][layer][leaf])) + 1e-30)
        return out

    step = lambda p, s, b: learning.train_step(p, s, net, scene, b, etas, learning.Step(
        train_number=False, optimizer=cfg.optimizer, feedback=cfg.feedback))
    return jax.jit(step), jax.jit(stats)


def trace(seeds, conv_bias_init: float | None, iterations: int | None = None) -> dict:
    cfg = _pretraining_config(conv_bias_init)
    conv_bias_init = cfg.network.conv_bias_init
    stage = cfg.pretraining[0]
    if iterations is not None:          # stop early, past the spikes one is after
        stage = dataclasses.replace(stage, iterations=iterations)
    scene = render.scene_of(cfg)
    keys = data.seed_keys(seeds)
    params_all = data.init_params(cfg, keys)
    train = data.training_sets(cfg, keys)
    skills = jnp.asarray([SKILLS.index(s) for s in stage.skills], jnp.int32)
    etas = jnp.asarray(programs.stage_etas(cfg, stage), jnp.float32)
    step, stats = _stats_fn(cfg, scene, stage.skills, etas)
    result = {"seeds": list(seeds), "conv_bias_init": conv_bias_init,
              "stage": stage.name, "per_seed": []}
    for i, seed in enumerate(seeds):
        params = jax.tree.map(lambda a: a[i], params_all)
        state = learning.init_opt_state(params, learning.Step(optimizer=cfg.optimizer))
        losses, rows = [], []
        for it in range(stage.iterations):
            b = it % cfg.train_batches
            batch = learning.Batch(layouts_mod.Layouts(train.columns[i, b],
                                                       train.keys[i, b]), skills)
            rows.append(jax.tree.map(float, stats(params, state, batch)))
            params, state, ls = step(params, state, batch)
            losses.append(float(ls.gesture))
        losses = np.asarray(losses)
        found = spikes(losses)
        keys_ = sorted(rows[0])
        table = {k: np.asarray([r[k] for r in rows]) for k in keys_}
        median = {k: float(np.median(v[AFTER:])) for k, v in table.items()}
        before = [{"iteration": t, "loss": float(losses[t]),
                   "loss_median_before": float(np.median(losses[t - WINDOW:t])),
                   "max_over_20_before": {k: float(v[t - 20:t + 1].max())
                                          for k, v in table.items()}}
                  for t in found]
        result["per_seed"].append({"seed": seed, "spikes": found, "median": median,
                                   "before_spikes": before, "loss": losses.tolist(),
                                   "per_iteration": {k: v.tolist()
                                                     for k, v in table.items()}})
        print(f"seed {seed}: spikes at {found}", flush=True)
    return result


def around(seed: int, spike: int, before: int = 5, after: int = 4,
           conv_bias_init: float | None = None) -> dict:
    """Is a spike the batch or the network? Train ``seed``'s gesture pre-training to
    ``spike - before``, then for each iteration up to ``spike + after`` the loss of the
    current parameters on a panel of batches (those of iterations spike - before ..
    spike + after), before that iteration's update: a row high on every batch says the
    parameters went bad; a column high on every row says the batch is hard."""
    cfg = _pretraining_config(conv_bias_init)
    stage = cfg.pretraining[0]
    scene = render.scene_of(cfg)
    keys = data.seed_keys([seed])
    params = jax.tree.map(lambda a: a[0], data.init_params(cfg, keys))
    train = data.training_sets(cfg, keys)
    skills = jnp.asarray([SKILLS.index(s) for s in stage.skills], jnp.int32)
    etas = jnp.asarray(programs.stage_etas(cfg, stage), jnp.float32)
    step, _ = _stats_fn(cfg, scene, stage.skills, etas)
    net = cfg.network
    loss_of = jax.jit(lambda p, b: learning.losses(p, net, scene, b, cfg.reduction, "local",
                                                   cfg.feedback)[0].gesture)
    batch = lambda it: learning.Batch(layouts_mod.Layouts(
        train.columns[0, it % cfg.train_batches], train.keys[0, it % cfg.train_batches]),
        skills)
    state = learning.init_opt_state(params, learning.Step(optimizer=cfg.optimizer))
    panel = list(range(spike - before, spike + after + 1))
    rows, own = [], []
    for it in range(spike + after + 1):
        if it >= spike - before:
            rows.append([float(loss_of(params, batch(b))) for b in panel])
        params, state, ls = step(params, state, batch(it))
        own.append(float(ls.gesture))
    print(f"seed {seed}: own losses {np.round(own[spike - before:], 3).tolist()}", flush=True)
    return {"seed": seed, "spike": spike, "iterations": panel, "batches": panel,
            "loss": rows, "own_loss": own[spike - before:],
            "conv_bias_init": cfg.network.conv_bias_init}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="mode", required=True)
    c = sub.add_parser("count")
    c.add_argument("dirs", nargs="+")
    t = sub.add_parser("trace")
    t.add_argument("--seeds", type=int, nargs="+", default=[10, 26])
    t.add_argument("--conv-bias-init", type=float, default=None,
                   help="the conv biases' start (default: the config's)")
    t.add_argument("--iterations", type=int, default=None,
                   help="stop the gesture pre-training after this many")
    a = sub.add_parser("around")
    a.add_argument("--seed", type=int, required=True)
    a.add_argument("--spike", type=int, required=True)
    a.add_argument("--conv-bias-init", type=float, default=None)
    p.add_argument("--out", default="results/evidence/loss-spikes.json")
    args = p.parse_args()
    jcount.configure()
    if args.mode == "count":
        rows = count(args.dirs)
        for r in rows:
            print(f"{r['where']} {r['stage']} {r['loss']}: {r['runs_with_spikes']} of "
                  f"{r['runs']} runs spike")
        same = [same_batches(Path(d)) for d in args.dirs if (Path(d) / "groups").exists()]
        for x in same:
            print(f"{x['where']}: at a spike, the other points' ratio "
                  f"{x['other_points_at_a_spike']}; the same batch's other pass "
                  f"{x['same_batch_other_pass']}; every iteration {x['every_iteration']}")
        result = {"mode": "count", "rule": f"loss > {FACTOR} x the median of the "
                  f"{WINDOW} iterations before, past iteration {AFTER}", "rows": rows,
                  "same_batches": same}
    elif args.mode == "around":
        result = {"mode": "around", **around(args.seed, args.spike,
                                             conv_bias_init=args.conv_bias_init)}
    else:
        result = {"mode": "trace", **trace(args.seeds, args.conv_bias_init,
                                             args.iterations)}
    write_result(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
