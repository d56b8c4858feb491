"""Is plain SGD what sets the pace of gesture pre-training? The paper's 2000 iterations
at its rate 0.004, once with jcount's SGD (decisions.md "Learning") and once with Adam (Kingma &
Ba 2015; beta1 0.9, beta2 0.999, epsilon 1e-7 as in Keras) at the same rate. The paper
names its learning rates but not its optimizer; 0.001-0.004 are typical Adam rates.
Everything else as in jcount (the same data, initialisation, losses, closed loop; the
Number output is not trained). Evidence for the pace question (docs/design.md,
"Pre-training at the paper's pace"); it changes no default and jcount trains with SGD.

    python experiments/optimizer.py [--seeds 4] [--iterations 2000]
        [--targets joint_limits]

``--targets``: the gesture targets' scaling (``experiments/targets.py``; the default
is jcount's, by the joint limits).

writes ``results/evidence/optimizer.json``: per optimizer, pointing's gesture accuracy
every 50 iterations (mean over the seeds), per seed at the end, and do-nothing's at the
end."""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import tqdm

import jcount
from jcount import studies
from jcount.config import UNCALIBRATED, before_phase5
from jcount.engine import data, devices, learning, programs
from jcount.scene.skills import skill_id
from jcount.scene import render
from jcount.scene.layouts import Layouts

from _common import write_result
from targets import gesture_summary, run_sgd, scalings, scene_with

ADAM = (0.9, 0.999, 1e-7)  # beta1, beta2, epsilon


def adam_chunk(cfg, stage, lr: float):
    """A jitted program: ``cfg.eval_every`` Adam iterations of ``stage`` for all seeds.
    ``(params, moments, train, start) -> (params, moments)``; moments = (m, v, step)."""
    if stage.train_number or stage.eta_num:
        raise ValueError("adam_chunk is for gesture pre-training (the gesture loss alone)")
    skills = jnp.asarray([skill_id(s) for s in stage.skills], jnp.int32)
    b1, b2, eps = ADAM

    def one(xs, scene):
        params, (m, v, t), train, start = xs

        def step(carry, i):
            params, m, v, t = carry
            b = (start + i) % cfg.train_batches
            batch = learning.Batch(Layouts(train.columns[b], train.keys[b]), skills)

            def objective(p):
                return learning.losses(p, cfg.network, scene, batch, cfg.reduction)[0].gesture
            g = jax.grad(objective)(params)
            g = {k: leaves for k, leaves in g.items() if k not in learning.NUMBER_LAYERS}
            t = t + 1
            m = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, m, g)
            v = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, v, g)
            c1, c2 = 1 - b1 ** t, 1 - b2 ** t
            new = dict(params)
            for k in g:
                new[k] = jax.tree.map(
                    lambda p, m, v: p - lr * (m / c1) / (jnp.sqrt(v / c2) + eps),
                    params[k], m[k], v[k])
            return (new, m, v, t), None

        (params, m, v, t), _ = jax.lax.scan(step, (params, m, v, t),
                                            jnp.arange(cfg.eval_every))
        return params, (m, v, t)

    return jax.jit(lambda params, moments, train, start, scene: devices.over_seeds(
        one, (params, moments, train, start), scene))


def train_adam(cfg, stage, seeds, lr: float, scene: render.Scene):
    """Adam on ``stage`` for ``seeds``; pointing's and do-nothing's gesture accuracy on
    the stage's standard test set at iteration 0 and every ``eval_every``: [seed, point,
    skill]."""
    keys = data.seed_keys(seeds)
    n = len(seeds)
    train = data.training_sets(cfg, keys)
    params = data.init_params(cfg, keys)
    zeros = {k: jax.tree.map(jnp.zeros_like, v) for k, v in params.items()
             if k not in learning.NUMBER_LAYERS}
    moments = (zeros, zeros, jnp.zeros((n,), jnp.float32))
    test = data.test_sets(cfg, keys, 0)["all"]
    images = programs.render_tests()(scene, test)
    evaluate = programs.make_evaluate(cfg)
    knobs = programs.net_values(cfg, n)
    on = jnp.ones((n,), bool)
    chunk = adam_chunk(cfg, stage, lr)
    gest = lambda p: np.asarray(evaluate(p, scene, test, images, on, knobs))[..., 2].mean(-1)
    acc = [gest(params)]
    for c in tqdm.trange(stage.iterations // cfg.eval_every, desc=f"adam {lr:g}"):
        start = jnp.full((n,), c * cfg.eval_every, jnp.int32)
        params, moments = chunk(params, moments, train, start, scene)
        acc.append(gest(params))
    return np.stack(acc, 1)                                        # [seed, point, skill]


def measure(seeds, iterations: int, targets: str = "joint_limits") -> dict:
    base = before_phase5(studies.pretraining_config("paper", **UNCALIBRATED))
    stage = dataclasses.replace(base.pretraining[0], iterations=iterations)
    cfg = dataclasses.replace(base, pretraining=(stage,))
    scene = scene_with(scalings()[targets])
    out = {"iterations": iterations, "seeds": list(seeds), "rate": stage.eta_gest,
           "targets": targets,
           "batch": 20, "adam_settings": dict(zip(("beta1", "beta2", "epsilon"), ADAM)),
           "evaluated_at": list(range(0, iterations + 1, cfg.eval_every))}
    for name in ("sgd", "adam"):
        t = time.time()
        acc = (run_sgd(cfg, stage, seeds, scene)[0] if name == "sgd"
               else train_adam(cfg, stage, seeds, stage.eta_gest, scene))
        out[name] = {**gesture_summary(acc), "wall_s": round(time.time() - t, 1)}
        print(f"{name}: pointing {out[name]['pointing_final_by_seed']}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--targets", default="joint_limits", choices=list(scalings()))
    ap.add_argument("--out", default="results/evidence/optimizer.json")
    args = ap.parse_args()
    jcount.configure()
    result = measure(range(args.seeds), args.iterations, args.targets)
    write_result(args.out, result)
    print(json.dumps({k: v for k, v in result.items() if k in ("sgd", "adam")}))


if __name__ == "__main__":
    main()
