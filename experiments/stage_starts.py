"""Both stage starts instrumented (calibration phase 5's mechanism probes): the recitation
pre-training's start (a Number head never trained, a new large loss) and the main
training's (the first batches that part the visual line from the gesture trigger), one
seed at a time and one iteration at a time with the project's own update
(``learning.train_step``, with the stage's head-first start ``shared_warmup``), under a
variant of the calibration's knobs given as config fields (``--set``), every other value
the defaults.

    python experiments/stage_starts.py --variant trigger-10 [--seeds 5100 ... 5105]
        [--iterations 200] [--set network.trigger_value=10 ...]

Per variant: the gesture pre-training of the seeds (the pre-training cache: a config of
that stage alone), the recitation pre-training's first ``iterations`` instrumented from
it, then both pre-trainings at the paper's lengths (the cache; their evaluations every
50 iterations are kept), and the main training's (Study 2's) first ``iterations``
instrumented from that. At each probe iteration (0, 1, 2, 5, 10, 20, 50, 100, 200), on
100 fixed test layouts, closed loop, per sequence:
- every skill's words and gesture (all 15 steps right); counting without pointing's
  gesture at base is whether the network reads the gesture trigger (a diagnostic);
- the cues' reach into Hidden 4: the gesture trigger's (its row times the on-value, RMS
  over Hidden 4) against the visual line's (the line's change of Hidden 3, through
  Hidden 4's weights, mean over layouts, RMS), and the trigger's share of the two.
At each iteration up to 20, then at the probes: the applied step of each layer (RMS of
the change over the weights' RMS), each loss's gradient norm per layer, and the share of
the gesture gradient on the shared layers that comes from the sub-batches that show the
line and ask for base (counting without pointing, the puppet: none before the main
training), with its cosine to the whole.

Writes ``results/evidence/stage-starts/VARIANT.json`` (``--out``)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import jcount
from jcount import config as config_mod
from jcount import studies
from jcount.engine import cache, data, learning, programs
from jcount.engine.evaluation import batch_correct
from jcount.model import network
from jcount.scene.skills import SKILLS
from jcount.scene import layouts as layouts_mod
from jcount.scene import render

from _common import write_result

PROBES = (0, 1, 2, 5, 10, 20, 50, 100, 150, 200, 300, 500)
DENSE = 20          # every iteration's step statistics up to here, then at the probes
SEEDS = (5100, 5101, 5102, 5103, 5104, 5105)   # used by no study, sweep or probe before
# every variant names both knobs, so that it means the same whatever the defaults are
# ("defaults": those before calibration phase 5)
_BEFORE5 = {"network.trigger_value": 1.0, "recitation_pretraining.shared_warmup": 0}
VARIANTS = {
    "defaults": dict(_BEFORE5),
    "trigger-3": {**_BEFORE5, "network.trigger_value": 3.0},
    "trigger-10": {**_BEFORE5, "network.trigger_value": 10.0},
    "warmup-300": {**_BEFORE5, "recitation_pretraining.shared_warmup": 300},
    "trigger-10+warmup-300": {"network.trigger_value": 10.0,
                              "recitation_pretraining.shared_warmup": 300},
    # the main start's first steps: the whole network's rate warmed up there
    "trigger-10+warmup-300+main-warmup-50": {
        "network.trigger_value": 10.0, "recitation_pretraining.shared_warmup": 300,
        "main.shared_warmup": 50, "main.head_warmup": 50},
    "trigger-10+warmup-300+main-warmup-200": {
        "network.trigger_value": 10.0, "recitation_pretraining.shared_warmup": 300,
        "main.shared_warmup": 200, "main.head_warmup": 200},
}
# the sub-batches whose line is drawn while their gesture target is base
CONFLICT = ("count_nopoint", "puppet")
SHARED = [layer for layer in ("conv", "hidden3", "hidden4")]


def with_fields(cfg: config_mod.Config, fields: dict) -> config_mod.Config:
    """``cfg`` with dotted fields set: ``network.F``, ``STAGE.F`` (a stage's name) or a
    top-level ``F``."""
    d = cfg.to_dict()
    stages = {s["name"]: s for s in list(d["pretraining"]) + [d["main"]]}
    for name, value in fields.items():
        head, _, field = name.rpartition(".")
        (d["network"] if head == "network" else stages[head] if head else d)[field] = value
    return config_mod.from_dict(d)


def _parse_set(items) -> dict:
    out = {}
    for item in items:
        k, _, v = item.partition("=")
        try:
            out[k] = int(v)
        except ValueError:
            out[k] = float(v)
    return out


def _rms(a):
    return jnp.sqrt(jnp.mean(jnp.square(a)))


def _probe_fn(cfg, scene):
    """A jitted probe of one seed's params on its fixed test layouts (and their ball
    images): every skill's accuracy and the two cues' reach into Hidden 4."""
    net = cfg.network

    def probe(params, test, balls):
        acc = batch_correct(params, net, scene, test, balls)              # [6, L, 5]
        none = jnp.full(balls.shape[:1], render.NO_HAND, jnp.int32)
        frames = [render.compose(scene, balls, jnp.full(balls.shape[:1], v)[:, None, None],
                                 none, none) for v in (0.0, 1.0)]
        a3 = [network.activate(net.hidden3_activation, network.encode(params, net, f))
              for f in frames]
        w4 = params["hidden4"]["w"]
        line = jnp.mean((a3[1] - a3[0]) @ w4[:net.hidden3], axis=0)         # [h4]
        trig = network.trigger_input(net, jnp.asarray([[1.0, 0.0]])) @ w4[net.hidden3:]
        line_rms, trig_rms = _rms(line), _rms(trig)
        return {"number": acc[:, :, 0].mean(1), "gesture": acc[:, :, 2].mean(1),
                "line_reach": line_rms, "trigger_reach": trig_rms,
                "trigger_share": trig_rms / (trig_rms + line_rms)}
    return jax.jit(probe)


def _step_fns(cfg, stage, scene):
    """The stage's update (the project's ``train_step``) and its statistics."""
    net = cfg.network
    skills = jnp.asarray([SKILLS.index(s) for s in stage.skills], jnp.int32)
    etas = jnp.asarray(programs.stage_etas(cfg, stage), jnp.float32)
    step_cfg = programs.program(cfg, stage).step
    per_seq = len(stage.skills)
    conflict = jnp.asarray([s in CONFLICT for s in stage.skills], jnp.float32)

    def update(params, state, lay, it):
        batch = learning.Batch(lay, skills)
        warmup = (stage.shared_warmup, stage.head_warmup)
        scales = learning.ramp(warmup, it) if any(warmup) else None   # as the chunk's
        return learning.train_step(params, state, net, scene, batch, etas, step_cfg,
                                   scales=scales)

    def stats(params, new, lay):
        batch = learning.Batch(lay, skills)
        seqs = learning.sequences(batch)

        def parts(p):
            out = learning.losses(p, net, scene, batch, cfg.reduction, "local",
                                  cfg.feedback)[1]
            ce, sse = learning.sequence_losses(out, seqs.targets, scene)
            w = jnp.repeat(conflict, ce.shape[0] // per_seq)
            return jnp.stack([ce.sum(), sse.sum(), (sse * w).sum()]), (ce, sse)

        ls, pull, (ce, sse) = jax.vjp(parts, params, has_aux=True)
        g = [pull(jnp.eye(3)[i])[0] for i in range(3)]
        out = {"loss_number": ls[0], "loss_gesture": ls[1],
               "sub_number": ce.reshape(per_seq, -1).sum(1),
               "sub_gesture": sse.reshape(per_seq, -1).sum(1)}
        for layer in params:
            for leaf in params[layer]:
                w, d = params[layer][leaf], new[layer][leaf] - params[layer][leaf]
                out[f"step/{layer}.{leaf}"] = _rms(d) / (_rms(w) + 1e-12)
                out[f"grad_number/{layer}.{leaf}"] = jnp.sqrt(jnp.sum(g[0][layer][leaf] ** 2))
                out[f"grad_gesture/{layer}.{leaf}"] = jnp.sqrt(jnp.sum(g[1][layer][leaf] ** 2))
        flat = lambda t: jnp.concatenate([t[l][k].ravel() for l in SHARED for k in t[l]])
        whole, part = flat(g[1]), flat(g[2])
        out["conflict_share"] = jnp.linalg.norm(part) / (jnp.linalg.norm(whole) + 1e-12)
        out["conflict_cosine"] = part @ whole / (jnp.linalg.norm(part)
                                                 * jnp.linalg.norm(whole) + 1e-12)
        return out
    return jax.jit(update), jax.jit(stats)


def _lists(tree):
    return jax.tree.map(lambda a: np.asarray(a).round(6).tolist(), tree)


def instrument_start(cfg, stage, params_all, seeds, iterations: int) -> list[dict]:
    """``stage``'s first ``iterations`` from ``params_all`` (a seed axis), per seed."""
    scene = render.scene_of(cfg)
    train = data.training_sets(cfg, data.seed_keys(seeds))
    update, stats = _step_fns(cfg, stage, scene)
    probe = _probe_fn(cfg, scene)
    probes = [p for p in PROBES if p <= iterations]
    rows = []
    for i, seed in enumerate(seeds):
        t0 = time.time()
        params = jax.tree.map(lambda a: a[i], params_all)
        state = learning.init_opt_state(params, programs.program(cfg, stage).step)
        test = layouts_mod.dataset(jax.random.fold_in(jax.random.PRNGKey(10_000 + seed), 0),
                                   10)
        test = layouts_mod.Layouts(test.columns.reshape(-1, 11), test.keys.reshape(-1, 2))
        balls = learning.ball_images(scene, test)
        at, per_it = [], []
        for it in range(iterations + 1):
            if it in probes:
                at.append(_lists(probe(params, test, balls)))
            if it == iterations:
                break
            b = it % cfg.train_batches
            lay = layouts_mod.Layouts(train.columns[i, b], train.keys[i, b])
            new, state, _ = update(params, state, lay, it)
            if it < DENSE or it in probes:
                per_it.append({"iteration": it, **_lists(stats(params, new, lay))})
            params = new
        rows.append({"seed": seed, "probes": at, "steps": per_it,
                     "wall_s": round(time.time() - t0, 1)})
        g = SKILLS.index("pointing")
        print(f"  {stage.name} seed {seed}: pointing "
              + " ".join(f"{p}:{r['gesture'][g]:.2f}" for p, r in zip(probes, at)),
              flush=True)
    return rows


def summary(rows: list[dict], probes) -> dict:
    """Mean over seeds at each probe: skills 1-3, counting without pointing's base, the
    trigger's share; and each shared layer's step at iterations 0, 1, 2, 10."""
    idx = {s: SKILLS.index(s) for s in SKILLS}
    mean = lambda f: [round(float(np.mean([f(r["probes"][j]) for r in rows])), 3)
                      for j in range(len(probes))]
    out = {"probes": list(probes),
           "pointing": mean(lambda p: p["gesture"][idx["pointing"]]),
           "recitation": mean(lambda p: p["number"][idx["recitation"]]),
           "do_nothing_words": mean(lambda p: p["number"][idx["do_nothing"]]),
           "count_nopoint_gesture_at_base": mean(lambda p: p["gesture"][idx["count_nopoint"]]),
           "trigger_share": mean(lambda p: p["trigger_share"])}
    steps = {}
    for it in (0, 1, 2, 10):
        for key in rows[0]["steps"][0]:
            if key.startswith("step/"):
                vals = [s[key] for r in rows for s in r["steps"] if s["iteration"] == it]
                if vals:
                    steps.setdefault(key[5:], []).append(round(float(np.mean(vals)), 4))
    out["step_over_weight_at_0_1_2_10"] = steps
    shares = [s.get("conflict_share") for r in rows for s in r["steps"] if s["iteration"] < 3]
    out["conflict_share_first_3"] = round(float(np.mean(shares)), 3)
    return out


def run(variant: str, fields: dict, seeds, iterations: int, scale: str = "paper") -> dict:
    cfg = with_fields(studies.study_config(2, scale), fields)
    gesture_only = dataclasses.replace(cfg, pretraining=cfg.pretraining[:1], main=None)
    result = {"variant": variant, "fields": fields, "seeds": list(seeds), "scale": scale,
              "iterations": iterations, "skills": list(SKILLS),
              "config_digest": cfg.digest()}
    t0 = time.time()
    params, metrics = cache.pretrain(gesture_only, seeds)
    result["gesture_pretraining"] = _stage_curve(metrics, cfg.pretraining[0].name,
                                                 cfg.eval_every)
    rows = instrument_start(cfg, cfg.pretraining[1], params, seeds, iterations)
    probes = [p for p in PROBES if p <= iterations]
    result["recitation_start"] = {"summary": summary(rows, probes), "per_seed": rows}
    params, metrics = cache.pretrain(cfg, seeds)
    result["recitation_pretraining"] = _stage_curve(metrics, cfg.pretraining[1].name,
                                                    cfg.eval_every)
    rows = instrument_start(cfg, cfg.main, params, seeds, iterations)
    result["main_start"] = {"summary": summary(rows, probes), "per_seed": rows}
    result["wall_s"] = round(time.time() - t0, 1)
    return result


def _stage_curve(metrics, stage: str, eval_every: int) -> dict:
    """A cached stage's evaluations (standard test set, per sequence): pointing's gesture,
    recitation's and do-nothing's words, mean over seeds at each point, and per seed at
    the end."""
    from jcount.runfolder.metrics import select
    point = lambda s, m: select(metrics[stage]["accuracy"], metric=m)[
        :, :, SKILLS.index(s)].mean(-1)                                 # [S, P]
    curve = {"every": eval_every,
             "pointing": point("pointing", "gesture").mean(0).round(3).tolist(),
             "recitation": point("recitation", "number").mean(0).round(3).tolist(),
             "do_nothing": point("do_nothing", "number").mean(0).round(3).tolist(),
             "pointing_end_per_seed": point("pointing", "gesture")[:, -1].round(3).tolist()}
    return curve


def tables(folder: str = "results/evidence/stage-starts") -> str:
    """The probes' tables (Markdown) from every variant's JSON in ``folder``."""
    from pathlib import Path
    rows = [json.loads(p.read_text()) for p in sorted(Path(folder).glob("*.json"))
            if not p.name.startswith("first-step")]
    fmt = lambda xs, at: " / ".join(f"{xs[r['recitation_start']['summary']['probes'].index(i)]:.2f}"
                                    for i in at)
    at = (0, 1, 2, 5, 10, 50, 200)
    out = []
    for start in ("recitation_start", "main_start"):
        out += [f"### {start.replace('_', ' ')}: pointing at {' / '.join(map(str, at))}",
                "", "| variant | pointing | recitation | do-nothing's words | counting "
                "without pointing at base | the trigger's share of the cues' reach |",
                "|---|---|---|---|---|---|"]
        for r in rows:
            s = r[start]["summary"]
            out.append(f"| {r['variant']} | {fmt(s['pointing'], at)} | "
                       f"{fmt(s['recitation'], at)} | {fmt(s['do_nothing_words'], at)} | "
                       f"{fmt(s['count_nopoint_gesture_at_base'], (0, 1, 10))} | "
                       f"{fmt(s['trigger_share'], (0, 200))} |")
        out.append("")
    out += ["### The pre-trainings (the cache's runs at the paper's lengths, 50 test "
            "batches): pointing at the end of each, and its lowest in the recitation "
            "pre-training", "", "| variant | after the gesture pre-training (per seed) | "
            "recitation pre-training: lowest / end (per seed) | recitation / do-nothing "
            "at the end |", "|---|---|---|---|"]
    for r in rows:
        g, c = r["gesture_pretraining"], r["recitation_pretraining"]
        seeds = lambda xs: ", ".join(f"{x:.2f}" for x in xs)
        out.append(f"| {r['variant']} | {g['pointing'][-1]:.3f} ({seeds(g['pointing_end_per_seed'])}) | "
                   f"{min(c['pointing']):.2f} / {c['pointing'][-1]:.3f} "
                   f"({seeds(c['pointing_end_per_seed'])}) | "
                   f"{c['recitation'][-1]:.3f} / {c['do_nothing'][-1]:.3f} |")
    return "\n".join(out) + "\n"


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", default="defaults",
                   help=f"a name; its fields from --set, else one of {', '.join(VARIANTS)}")
    p.add_argument("--set", nargs="*", default=None, metavar="FIELD=VALUE")
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    p.add_argument("--iterations", type=int, default=200)
    p.add_argument("--scale", default="paper", choices=("quick", "paper"))
    p.add_argument("--out", default=None)
    p.add_argument("--tables", action="store_true",
                   help="print the tables of every variant's JSON instead of running one")
    args = p.parse_args()
    if args.tables:
        print(tables())
        return
    fields = _parse_set(args.set) if args.set is not None else VARIANTS[args.variant]
    jcount.configure()
    result = run(args.variant, fields, args.seeds, args.iterations, args.scale)
    out = args.out or f"results/evidence/stage-starts/{args.variant}.json"
    write_result(out, result)
    for start in ("recitation_start", "main_start"):
        s = result[start]["summary"]
        print(start, {k: v for k, v in s.items() if k != "step_over_weight_at_0_1_2_10"})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
