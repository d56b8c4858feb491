"""``jcount bench``: throughput of the main training (Study 2's batch of 60) and of the
evaluation, for 1 seed and for many seeds in one program, the fast paths ("local": plain
image + local corrections; "variants": 24 full encodings per layout) beside the plain
path, measured in one run. Prints a table (or JSON) and the projected wall time of Study 2 at
the paper's scale."""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import time

import jax
import jax.numpy as jnp

from jcount import run, studies
from jcount.scene import render


def _time_chunk(cfg, stage, n_seeds: int, path: str, repeats: int,
                seed_batch: int | None = None) -> tuple[float, float]:
    """(compile + first call seconds, seconds per chunk of ``cfg.eval_every`` iterations)."""
    keys = run.seed_keys(range(n_seeds))
    params = run.init_params(cfg, keys)
    train = run.training_sets(cfg, keys)
    scene = render.make_scene()
    chunk = run.make_chunk(cfg, stage, path, seed_batch)
    etas = jnp.full((n_seeds, 2), 1e-3, jnp.float32)
    sched = jnp.zeros((2, 3), jnp.float32)
    t = time.perf_counter()
    out = chunk(params, scene, train, jnp.int32(0), etas, keys.schedule, sched)
    jax.block_until_ready(out)
    first = time.perf_counter() - t
    t = time.perf_counter()
    for r in range(repeats):
        out = chunk(out[0], scene, train, jnp.int32((r + 1) * cfg.eval_every), etas,
                    keys.schedule, sched)
    jax.block_until_ready(out)
    return first, (time.perf_counter() - t) / repeats


def _time_eval(cfg, n_seeds: int, repeats: int) -> float:
    keys = run.seed_keys(range(n_seeds))
    params = run.init_params(cfg, keys)
    tests = run.test_sets(cfg, keys, 0)["all"]
    scene = render.make_scene()
    evaluate = run.make_evaluate(cfg)
    jax.block_until_ready(evaluate(params, scene, tests))
    t = time.perf_counter()
    for _ in range(repeats):
        out = evaluate(params, scene, tests)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / repeats


def _encoder_macs(net, h: int, w: int) -> int:
    """Multiply-adds of conv + Hidden 3 for an h x w image region."""
    ch, cw = h - net.kernel + 1, w - net.kernel + 1
    cells = (ch // net.pool) * (cw // net.pool)
    return ch * cw * net.filters * net.kernel ** 2 + cells * net.filters * net.hidden3


def flops_per_iteration(cfg, n_sequences: int, path: str) -> float:
    """FLOPs (2 x multiply-adds; backward counted as 2x forward) of one SGD iteration,
    from the shapes: the encoder and the recurrent part."""
    from jcount import network
    from jcount.scene import camera
    net = cfg.network
    full = _encoder_macs(net, camera.HEIGHT, camera.WIDTH)
    if path == "plain":
        enc = n_sequences * 15 * full
    elif path == "variants":
        enc = 10 * 24 * full
    else:
        line_box, hand_boxes, joint = network.variant_boxes(net)
        k, p = net.kernel, net.pool
        region = lambda b: 2 * _encoder_macs(  # noqa: E731  (with and without overlay)
            net, (b[1] - b[0]) * p + k - 1, (b[3] - b[2]) * p + k - 1)
        boxes = [line_box, *hand_boxes] + [b for _, b in joint]
        enc = 10 * (full + sum(region(b) for b in boxes if b is not None))
    rec = n_sequences * 15 * (net.hidden4 * (net.hidden3 + 2 + net.hidden4 + 11 + 7))
    return 2.0 * 3.0 * (enc + rec)


def bench(many: int = 30, iterations: int = 4, plain: bool = True) -> dict:
    """Measure; ``iterations`` per timed chunk (small: the plain path is slow)."""
    cfg = studies.study_config(2, "paper")
    cfg = dataclasses.replace(cfg, eval_every=iterations,
                              main=dataclasses.replace(cfg.main, iterations=iterations))
    stage = cfg.main
    batch = stage.n_sub_batches * 10
    cases = [("local", 1, None), ("variants", 1, None)]
    if plain:
        cases.append(("plain", 1, None))
    cases += [("local", many, None), ("local", many, many), ("variants", many, None)]
    if plain:
        cases.append(("plain", many, None))
    rows = []
    for path, n_seeds, seed_batch in cases:
        first, per_chunk = _time_chunk(cfg, stage, n_seeds, path, repeats=2,
                                       seed_batch=seed_batch)
        rate = n_seeds * iterations / per_chunk
        gflop = flops_per_iteration(cfg, batch, path) / 1e9
        rows.append({"path": path, "seeds": n_seeds,
                     "batching": "vmap" if seed_batch else "lax.map",
                     "seed_it_per_s": round(rate, 2), "first_call_s": round(first, 1),
                     "gflop_per_seed_it": round(gflop, 3),
                     "gflop_per_s": round(rate * gflop, 1)})
    ev1 = _time_eval(studies.study_config(2, "paper"), 1, 2)
    evn = _time_eval(studies.study_config(2, "paper"), many, 1)
    fast_many = next(r for r in rows if r["path"] == "local" and r["seeds"] == many)
    paper = studies.study_config(2, "paper")
    iters = sum(s.iterations for s in paper.stages)
    points = sum(s.iterations // paper.eval_every + 1 for s in paper.stages)
    extra = 2 * len(paper.stages)  # close and far at each stage's last point
    projected = iters * many / fast_many["seed_it_per_s"] + (points + extra) * evn
    return {
        "machine": {"cpu": platform.processor() or platform.machine(),
                    "cores": os.cpu_count(),
                    "devices": [str(d) for d in jax.devices()], "jax": jax.__version__},
        "batch": batch, "iterations_per_chunk": iterations,
        "training": rows,
        "evaluation_s": {"1": round(ev1, 2), str(many): round(evn, 2)},
        "study2_paper_projection_s": {"seeds": many, "iterations": iters,
                                      "evaluations": points + extra,
                                      "seconds": round(projected)},
    }


def format_table(result: dict) -> str:
    lines = ["| path | seeds | batching | seed-it/s | GFLOP/seed-it | GFLOP/s | first call s |",
             "|---|---|---|---|---|---|---|"]
    for r in result["training"]:
        lines.append(f"| {r['path']} | {r['seeds']} | {r['batching']} | "
                     f"{r['seed_it_per_s']} | {r['gflop_per_seed_it']} | {r['gflop_per_s']} "
                     f"| {r['first_call_s']} |")
    ev = result["evaluation_s"]
    p = result["study2_paper_projection_s"]
    lines += ["", "evaluation (3000 test sequences): " +
              ", ".join(f"{k} seed(s) {v} s" for k, v in ev.items()),
              "(first call: compile + one timed chunk)",
              (f"projected Study 2, paper scale, {p['seeds']} seeds: {p['iterations']} "
               f"iterations + {p['evaluations']} evaluations = {p['seconds'] / 3600:.2f} h")]
    return "\n".join(lines)


def main(as_json: bool = False, many: int = 30, iterations: int = 4,
         out: str | None = "results/bench") -> None:
    result = bench(many, iterations)
    if out:
        from pathlib import Path

        from jcount.io import atomic_path
        Path(out).mkdir(parents=True, exist_ok=True)
        with atomic_path(Path(out) / "bench.json") as tmp:
            tmp.write_text(json.dumps(result, indent=2) + "\n")
        with atomic_path(Path(out) / "bench.md") as tmp:
            tmp.write_text(format_table(result) + "\n")
    print(json.dumps(result, indent=2) if as_json else format_table(result))
