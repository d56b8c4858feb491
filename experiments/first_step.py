"""Which layer's first step takes pointing away at a stage's start: from each seed's
network before the stage (a variant of ``stage_starts.py``, from the cache it filled),
the stage's first update (the project's ``learning.train_step``, a fresh Adam)
applied to one layer at a time, to all layers but one, and to all, then pointing probed
on the same 100 test layouts, closed loop (per sequence); and the first update of each
loss alone (its Adam direction at its rate).

    python experiments/first_step.py --variant defaults [--seeds 5100 ... 5105]
        [--stage main|recitation_pretraining]

Writes ``results/evidence/stage-starts/first-step-[STAGE-]VARIANT.json`` (no STAGE for
the main training)."""
from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jcount
from jcount import studies
from jcount.engine import cache, data, learning, optim, programs
from jcount.engine.evaluation import batch_correct
from jcount.scene.skills import SKILLS
from jcount.scene import layouts as layouts_mod
from jcount.scene import render

from _common import write_result
from stage_starts import SEEDS, VARIANTS, with_fields

LAYERS = ("conv", "hidden3", "hidden4", "number", "gesture")


def run(variant: str, seeds, stage_name: str = "main") -> dict:
    cfg = with_fields(studies.study_config(2, "paper"), VARIANTS[variant])
    scene = render.scene_of(cfg)
    stage = next(s for s in cfg.stages if s.name == stage_name)
    before = cfg.stages[:cfg.stages.index(stage)]
    params_all, _ = cache.pretrain(dataclasses.replace(cfg, pretraining=before, main=None),
                                   seeds, progress=False)
    train = data.training_sets(cfg, data.seed_keys(seeds))
    skills = jnp.asarray([SKILLS.index(s) for s in stage.skills], jnp.int32)
    etas = jnp.asarray(programs.stage_etas(cfg, stage), jnp.float32)
    step_cfg = programs.program(cfg, stage).step
    net = cfg.network

    @jax.jit
    def first(params, lay):
        batch = learning.Batch(lay, skills)
        state = learning.init_opt_state(params, step_cfg)
        new, _, _ = learning.train_step(params, state, net, scene, batch, etas, step_cfg)
        loss = lambda p: learning.losses(p, net, scene, batch, cfg.reduction, "local",
                                         cfg.feedback)[0]
        ls, pull = jax.vjp(loss, params)
        one = jnp.ones(())
        per = {}
        for i, name in enumerate(("number", "gesture")):
            g, = pull(learning.Losses(one * (i == 0), one * (i == 1)))
            d, _ = optim.adam_direction(state[name], g, jnp.int32(1))
            per[name] = jax.tree.map(lambda p, x: p - etas[i] * x, params, d)
        return new, per

    @jax.jit
    def pointing(params, test, balls):
        acc = batch_correct(params, net, scene, test, balls)
        return acc[:, :, 2].mean(1), acc[:, :, 0].mean(1)

    cases = (["none", "all"] + [f"only {l}" for l in LAYERS] + [f"all but {l}" for l in LAYERS]
             + ["number loss alone", "gesture loss alone"])
    rows = {c: [] for c in cases}
    for i, seed in enumerate(seeds):
        params = jax.tree.map(lambda a: a[i], params_all)
        test = layouts_mod.dataset(jax.random.fold_in(jax.random.PRNGKey(10_000 + seed), 0),
                                   10)
        test = layouts_mod.Layouts(test.columns.reshape(-1, 11), test.keys.reshape(-1, 2))
        balls = learning.ball_images(scene, test)
        lay = layouts_mod.Layouts(train.columns[i, 0], train.keys[i, 0])
        new, per = first(params, lay)
        mixes = {"none": params, "all": new,
                 **{f"only {l}": {**params, l: new[l]} for l in LAYERS},
                 **{f"all but {l}": {**new, l: params[l]} for l in LAYERS},
                 "number loss alone": per["number"], "gesture loss alone": per["gesture"]}
        for c in cases:
            g, w = pointing(mixes[c], test, balls)
            rows[c].append({"pointing": float(g[SKILLS.index("pointing")]),
                            "count_nopoint_at_base": float(g[SKILLS.index("count_nopoint")]),
                            "recitation": float(w[SKILLS.index("recitation")]),
                            "do_nothing": float(w[SKILLS.index("do_nothing")])})
        print(f"seed {seed}: " + ", ".join(f"{c} {rows[c][-1]['pointing']:.2f}" for c in cases),
              flush=True)
    mean = {c: {k: round(float(np.mean([r[k] for r in rows[c]])), 3) for k in rows[c][0]}
            for c in cases}
    return {"variant": variant, "fields": VARIANTS[variant], "seeds": list(seeds),
            "stage": stage_name, "mean": mean, "per_seed": rows}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", default="defaults", choices=tuple(VARIANTS))
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    p.add_argument("--stage", default="main", choices=("main", "recitation_pretraining"))
    p.add_argument("--out", default=None)
    args = p.parse_args()
    jcount.configure()
    result = run(args.variant, args.seeds, args.stage)
    tag = "" if args.stage == "main" else "recitation-"
    out = args.out or f"results/evidence/stage-starts/first-step-{tag}{args.variant}.json"
    write_result(out, result)
    for c, m in result["mean"].items():
        print(f"{c:22s} {m}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
