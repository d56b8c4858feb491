"""What happens to skills 1-3 in the main training's first iterations (the "main-start
dip", decisions.md "Calibration"): an instrumented run of Study 2's main training from the
seeds' pre-trained networks (the pre-training cache is used or filled), one seed at a
time, one iteration at a time, with the project's own update (``learning.train_step``)
on the main training's own data.

    python experiments/main_dip.py [--seeds 0 1 2 3] [--iterations 100]
        [--conv-bias-init -0.2] [--trigger-init-scale 1.0]
        [--variant defaults|one-state|epsilon-1e-3|...]

At each probe iteration (0, 1, 2, 3, 5, 10, 20, 30, 50, 75, 100, ...):
- skills 1-3 in the closed loop on 100 fixed test layouts (per sequence, as evaluated:
  ``number`` all 15 words right, ``gesture`` all 15 postures right, per skill);
- pointing's errors: at each pointing sequence's first wrong step, whether the network
  pointed at base (stopped early), a column one off, another column, or pointed where
  the target is base (went on);
- Hidden 3 and Hidden 4 on the pointing sequences (closed loop): the fraction of units
  stuck (|tanh| > 0.95, or the sigmoid outside 0.05..0.95, on > 95 % of steps), and how
  far Hidden 4 has moved from iteration 0's states on the same sequences (RMS);
- the gesture output's distance to the target posture at the ball steps.
At every iteration: each loss of each sub-batch, and per layer and per loss the
gradient's norm and the Adam step's RMS over the weights' RMS (each loss its own state,
as the defaults train).

Writes ``results/evidence/main-dip.json`` (``--out``)."""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import jcount
from jcount import studies
from jcount.config import NetworkConfig, before_phase5
from jcount.engine import cache, data, learning, optim, programs
from jcount.engine.evaluation import batch_correct
from jcount.model import network
from jcount.scene.skills import SKILLS, nearest_posture
from jcount.scene import layouts as layouts_mod
from jcount.scene import render

from _common import write_result

KEPT = ("do_nothing", "pointing", "recitation")
PROBES = (0, 1, 2, 3, 5, 10, 20, 30, 50, 75, 100, 150, 200, 300, 400, 500)


def _config(conv_bias_init: float, scale: str = "paper", trigger_init_scale: float = 1.0):
    cfg = before_phase5(studies.study_config(2, scale))   # what it measured (see main-dip.md)
    return dataclasses.replace(cfg, network=dataclasses.replace(
        cfg.network, conv_bias_init=conv_bias_init, trigger_init_scale=trigger_init_scale))


def _states(params, net: NetworkConfig, scene, balls, seqs):
    """The plain path's closed loop, keeping Hidden 3 (after tanh) and Hidden 4 of every
    step: ([B, 15, h3], [B, 15, h4], gesture [B, 15, 7], own hand [B, 15])."""
    tg = seqs.targets
    hands = network.hands_of(tg, "closed")

    def advance(h4, own, puppet):
        frames = render.compose(scene, balls[seqs.layout], tg.visual[:, None, None], own,
                                puppet)
        pre3 = network.encode(params, net, frames)
        h4, _, gesture = network._elman_step(params, net, h4, pre3,
                                              network.trigger_input(net, tg.trigger))
        return h4, gesture, (network.activate(net.hidden3_activation, pre3), h4, gesture)

    h0 = jnp.zeros((seqs.layout.shape[0], net.hidden4), jnp.float32)
    h3, h4, gesture, own = network.gesture_loop(
        advance, h0, hands, scene.gestures, lambda h, own, extra, seen: (*extra, own))
    swap = lambda a: jnp.swapaxes(a, 0, 1)
    return swap(h3), swap(h4), swap(gesture), swap(own)


def _probe_fn(net, scene, test):
    """A jitted probe of one seed's params on its fixed test layouts."""
    pointing = learning.Batch(test, jnp.asarray([SKILLS.index("pointing")], jnp.int32))
    seqs = learning.sequences(pointing)
    balls = learning.ball_images(scene, test)

    def probe(params, h4_ref):
        acc = batch_correct(params, net, scene, test, balls)           # [6, L, 5]
        h3, h4, gesture, _ = _states(params, net, scene, balls, seqs)
        tg = seqs.targets.gesture                                      # [B, 15]
        pointed = nearest_posture(gesture, scene.gestures)
        wrong = pointed != tg
        first = jnp.argmax(wrong, axis=1)
        any_wrong = wrong.any(axis=1)
        rows = jnp.arange(tg.shape[0])
        t, p = tg[rows, first], pointed[rows, first]
        base = render.NO_HAND
        kinds = jnp.stack([
            any_wrong & (t != base) & (p == base),                          # stopped early
            any_wrong & (t != base) & (p != base) & (jnp.abs(p - t) == 1),  # a column off
            any_wrong & (t != base) & (p != base) & (jnp.abs(p - t) > 1),   # another column
            any_wrong & (t == base)], axis=-1)                              # went on
        ball_steps = tg != base
        dist = jnp.sqrt(jnp.sum((gesture - scene.gestures[tg]) ** 2, -1))
        stuck3 = (jnp.abs(h3) > 0.95).reshape(-1, h3.shape[-1]).mean(0) > 0.95
        sat4 = ((h4 < 0.05) | (h4 > 0.95)).reshape(-1, h4.shape[-1]).mean(0) > 0.95
        moved = jnp.sqrt(jnp.mean((h4 - h4_ref) ** 2))
        return {"number": acc[:, :, 0].mean(1),                           # [6] words
                "gesture": acc[:, :, 2].mean(1),                          # [6] points
                "pointing_errors": kinds.mean(0),                          # [4]
                "hidden3_stuck": stuck3.mean(), "hidden4_stuck": sat4.mean(),
                "hidden4_moved": moved,
                "gesture_distance_ball_steps": (dist * ball_steps).sum()
                / ball_steps.sum()}, h4
    return jax.jit(probe)


VARIANTS = ("defaults", "one-state", "epsilon-1e-3", "epsilon-1e-5")


def _step_fn(cfg, scene, skills, etas, variant: str = "defaults"):
    net = cfg.network

    def stats(params, state, batch):
        loss = lambda p: learning.losses(p, net, scene, batch, cfg.reduction, "local",
                                         cfg.feedback)[0]
        (ls, pull) = jax.vjp(loss, params)
        one = jnp.ones(())
        grads = {"number": pull(learning.Losses(one, 0 * one))[0],
                 "gesture": pull(learning.Losses(0 * one, one))[0]}
        t = state["step"] + 1
        out = {}
        for i, name in enumerate(("number", "gesture")):
            d, _ = optim.adam_direction(state[name], grads[name], t, cfg.adam)
            for layer in params:
                for leaf in params[layer]:
                    w = params[layer][leaf]
                    g = grads[name][layer][leaf]
                    step = etas[i] * d[layer][leaf]
                    rms = lambda a: jnp.sqrt(jnp.mean(a ** 2))
                    out[f"{name}/{layer}.{leaf}/grad_norm"] = jnp.sqrt(jnp.sum(g ** 2))
                    out[f"{name}/{layer}.{leaf}/step_over_weight"] = rms(step) / (
                        rms(w) + 1e-12)
        # each sub-batch's own losses (the summed loss's parts)
        out_l = learning.losses(params, net, scene, batch, cfg.reduction, "local",
                                cfg.feedback)[1]
        ce, sse = learning.sequence_losses(out_l, learning.sequences(batch).targets, scene)
        out["sub_number"] = ce.reshape(len(skills), -1).sum(1)
        out["sub_gesture"] = sse.reshape(len(skills), -1).sum(1)
        return out

    step = lambda p, s, b: learning.train_step(p, s, net, scene, b, etas, learning.Step(
        optimizer=cfg.optimizer, feedback=cfg.feedback, adam=cfg.adam))
    if variant == "one-state":
        def step(p, s, b):
            """One Adam state for the summed update: Adam of eta_num/eta_gest * g_num +
            g_gest at the gesture rate (the rates' ratio kept as the losses' weights)."""
            loss = lambda q: learning.losses(q, net, scene, b, cfg.reduction, "local",
                                             cfg.feedback)[0]
            ls, pull = jax.vjp(loss, p)
            w = etas[0] / etas[1]
            g, = pull(learning.Losses(w, jnp.ones(())))
            t = s["step"] + 1
            d, new = optim.adam_direction(s["gesture"], g, t, cfg.adam)
            p = jax.tree.map(lambda a, x: a - etas[1] * x, p, d)
            return p, {"number": s["number"], "gesture": new, "step": t}, ls
    return jax.jit(step), jax.jit(stats)


def instrument(seeds, iterations: int, conv_bias_init: float, scale: str = "paper",
               variant: str = "defaults", trigger_init_scale: float = 1.0) -> dict:
    cfg = _config(conv_bias_init, scale, trigger_init_scale)
    scene = render.scene_of(cfg)
    params_all, _ = cache.pretrain(cfg, seeds)
    if variant.startswith("epsilon-"):          # the main training's Adam epsilon alone
        cfg = dataclasses.replace(cfg, adam_epsilon=float(variant.split("-", 1)[1]))
    keys = data.seed_keys(seeds)
    train = data.training_sets(cfg, keys)
    skills = jnp.asarray([SKILLS.index(s) for s in cfg.main.skills], jnp.int32)
    etas = jnp.asarray(programs.stage_etas(cfg, cfg.main), jnp.float32)
    step, stats = _step_fn(cfg, scene, cfg.main.skills, etas, variant)
    probes = [p for p in PROBES if p <= iterations]
    result = {"seeds": list(seeds), "iterations": iterations, "scale": scale,
              "variant": variant, "adam": list(cfg.adam),
              "conv_bias_init": conv_bias_init, "trigger_init_scale": trigger_init_scale,
              "probes": probes, "skills": list(SKILLS),
              "pointing_error_kinds": ["stopped early (base)", "a column off",
                                       "another column", "went on (pointed at base)"],
              "per_seed": []}
    for i, seed in enumerate(seeds):
        t0 = time.time()
        params = jax.tree.map(lambda a: a[i], params_all)
        state = learning.init_opt_state(params, learning.Step(optimizer=cfg.optimizer))
        test_key = jax.random.fold_in(jax.random.PRNGKey(10_000 + seed), 0)
        test = layouts_mod.dataset(test_key, 10)
        test = layouts_mod.Layouts(test.columns.reshape(-1, 11), test.keys.reshape(-1, 2))
        probe = _probe_fn(cfg.network, scene, test)
        ref = probe(params, jnp.zeros((test.columns.shape[0], 15, cfg.network.hidden4)))[1]
        rows, per_it = [], []
        for it in range(iterations + 1):
            if it in probes:
                r, _ = probe(params, ref)
                rows.append(jax.tree.map(lambda a: np.asarray(a).tolist(), r))
            if it == iterations:
                break
            b = it % cfg.train_batches
            batch = learning.Batch(layouts_mod.Layouts(train.columns[i, b],
                                                       train.keys[i, b]), skills)
            per_it.append(jax.tree.map(lambda a: np.asarray(a).tolist(),
                                       stats(params, state, batch)))
            params, state, _ = step(params, state, batch)
        result["per_seed"].append({"seed": seed, "probes": rows, "iterations": per_it,
                                   "wall_s": round(time.time() - t0, 1)})
        print(f"seed {seed}: pointing "
              + " ".join(f"{p}:{r['gesture'][1]:.2f}" for p, r in zip(probes, rows))
              + "; recitation " + " ".join(f"{p}:{r['number'][2]:.2f}"
                                           for p, r in zip(probes, rows)), flush=True)
    return result


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--conv-bias-init", type=float, default=-0.2)
    p.add_argument("--trigger-init-scale", type=float, default=1.0,
                   help="a factor on Hidden 4's trigger rows at initialisation")
    p.add_argument("--scale", default="paper", choices=("quick", "paper"))
    p.add_argument("--variant", default="defaults", choices=VARIANTS,
                   help="the main training's optimizer: the defaults (Adam per loss, "
                        "fresh), one Adam state for the summed update, or another "
                        "epsilon")
    p.add_argument("--out", default="results/evidence/main-dip.json")
    args = p.parse_args()
    jcount.configure()
    write_result(args.out, instrument(args.seeds, args.iterations, args.conv_bias_init,
                                      args.scale, args.variant, args.trigger_init_scale))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
