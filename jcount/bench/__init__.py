"""``jcount bench``: throughput of the main training (Study 2's batch of 60) and of the
evaluation, for 1 seed and for many seeds in one program, the fast paths ("local": plain
image + local corrections; "variants": 24 full encodings per layout) beside the plain
path, measured in one run. Prints a table (or JSON) with each program's distance to its
roofline (``cost.roofline``: its FLOPs and bytes per seed-iteration against the machine's
measured peak and memory bandwidth), and the projected wall time of Study 2 at the paper's
scale, and of the whole paper (``jcount paper``)."""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from jcount import studies
from jcount.engine import cost, data, programs
from jcount.engine.cost import flops_per_iteration
from jcount.scene import render


def _time_chunk(cfg, stage, n_seeds: int, path: str, repeats: int,
                seed_batch: int | None = None) -> tuple[float, float]:
    """(compile + first call seconds, seconds per chunk of ``cfg.eval_every`` iterations)."""
    keys = data.seed_keys(range(n_seeds))
    params = data.init_params(cfg, keys)
    train = data.training_sets(cfg, keys)
    scene = render.scene_of(cfg)
    chunk = programs.make_chunk(programs.program(cfg, stage, encoder=path, batch=seed_batch))
    opt_state = programs.init_opt_state(cfg, params)
    values = programs.run_values(cfg, stage, n_seeds)
    call = lambda out, start: chunk(out[0], out[1], values, scene, train, keys.schedule,
                                    jnp.int32(start))
    t = time.perf_counter()
    out = call((params, opt_state), 0)
    jax.block_until_ready(out)
    first = time.perf_counter() - t
    # The first chunk's output params are sharded over the devices, so the second call
    # compiles once more (as in a run); time from the third.
    out = call(out, cfg.eval_every)
    jax.block_until_ready(out)
    t = time.perf_counter()
    for r in range(repeats):
        out = call(out, (r + 2) * cfg.eval_every)
    jax.block_until_ready(out)
    return first, (time.perf_counter() - t) / repeats


def _time_eval(cfg, n_seeds: int, repeats: int) -> float:
    keys = data.seed_keys(range(n_seeds))
    params = data.init_params(cfg, keys)
    tests = data.test_sets(cfg, keys, 0)["all"]
    scene = render.scene_of(cfg)
    evaluate = programs.make_evaluate(cfg)
    mask = jnp.ones((n_seeds,), bool)
    net_values = programs.net_values(cfg, n_seeds)
    images = programs.render_tests()(scene, tests)       # once per stage in a run
    jax.block_until_ready(evaluate(params, scene, tests, images, mask, net_values))
    t = time.perf_counter()
    for _ in range(repeats):
        out = evaluate(params, scene, tests, images, mask, net_values)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / repeats


def peak_gflops(n: int = 2048, repeats: int = 3) -> float:
    """The machine's practical float32 peak: an n^3 matmul on every device at once (one
    per core, as a run uses them), in JAX."""
    devices = jax.devices()
    mesh = jax.sharding.Mesh(np.asarray(devices), ("d",))
    spec = jax.sharding.PartitionSpec("d")
    f = jax.jit(jax.shard_map(lambda a: a[0][None] @ a[0], mesh=mesh, in_specs=spec,
                              out_specs=spec))
    a = jax.random.normal(jax.random.key(0), (len(devices), n, n), jnp.float32)
    a = jax.device_put(a, jax.sharding.NamedSharding(mesh, spec))
    jax.block_until_ready(f(a))
    t = time.perf_counter()
    for _ in range(repeats):
        out = f(a)
    jax.block_until_ready(out)
    return 2.0 * n ** 3 * len(devices) * repeats / (time.perf_counter() - t) / 1e9


def stream_gbps(n_devices: int | None = None, n: int = 1 << 24, repeats: int = 5) -> float:
    """The machine's practical memory bandwidth, GB/s: STREAM's triad, ``a = 0.5 a +
    1.5 b`` over arrays of ``n`` float32 (64 MiB, beyond any cache) on ``n_devices``
    devices at once (all by default), two arrays read and one written per element. ``a``
    is donated, so the result is written over it, as a training chunk writes its state:
    a fresh 64 MiB output would time the kernel's first touch of new pages instead (about
    a fifth of the rate on this project's machine)."""
    devices = jax.devices()[:n_devices]
    mesh = jax.sharding.Mesh(np.asarray(devices), ("d",))
    spec = jax.sharding.PartitionSpec("d")
    f = jax.jit(jax.shard_map(lambda a, b: 0.5 * a + 1.5 * b, mesh=mesh,
                              in_specs=(spec, spec), out_specs=spec), donate_argnums=0)
    shard = jax.sharding.NamedSharding(mesh, spec)
    a = jax.device_put(jnp.ones((len(devices), n), jnp.float32), shard)
    b = jax.device_put(jnp.ones((len(devices), n), jnp.float32), shard)
    a = jax.block_until_ready(f(a, b))
    best = float("inf")
    for _ in range(repeats):           # the best of the repeats: the machine's, not its noise
        t = time.perf_counter()
        a = jax.block_until_ready(f(a, b))
        best = min(best, time.perf_counter() - t)
    return 3 * cost.FLOAT_BYTES * n * len(devices) / best / 1e9


def roofline_columns(row: dict, cfg, batch: int, peak: float, bandwidth: dict) -> dict:
    """A training row's bytes per seed-iteration and its distance to the roofline: the
    machine's peak and bandwidth on the devices the row runs on (``bandwidth``: GB/s on
    one device and on all; the peak shared evenly among the devices)."""
    n_dev = len(jax.devices())
    used = max(1, min(n_dev, row["seeds"])) if row["path"] in ("local", "variants", "plain") \
        else n_dev
    gb = cost.bytes_per_iteration(cfg, batch, "plain" if row["path"].startswith("pytorch")
                                  else row["path"]) / 1e9
    roof = cost.roofline(row["gflop_per_seed_it"] * 1e9, gb * 1e9, peak * 1e9 * used / n_dev,
                         bandwidth["1" if used == 1 else "all"] * 1e9)
    return {"gb_per_seed_it": round(gb, 4), "flop_per_byte": round(roof["flop_per_byte"], 2),
            "roofline_seed_it_per_s": round(roof["it_per_s"], 1), "bound": roof["bound"],
            "of_roofline": round(row["seed_it_per_s"] / roof["it_per_s"], 3)}


def _torch_rows(cfg, iterations: int) -> list[dict]:
    """The PyTorch loop of the same algorithm (``bench_torch``) in each layout of the
    cores: one process on all of them, or one single-threaded process per core; Adam
    both in torch's default form and fused."""
    from jcount.bench import bench_torch
    if not bench_torch.available():
        return []
    bench_torch.verify(cfg)
    cores = os.cpu_count() or 1
    gflop = flops_per_iteration(cfg, cfg.main.n_sub_batches * 10, "plain") / 1e9
    rows = []
    for fused in ((False, True) if cfg.optimizer == "adam" else (False,)):
        for procs, threads in ((1, cores), (cores, 1)):
            rate = bench_torch.seed_it_per_s(cfg, iterations, procs, threads, fused)
            rows.append({"path": "pytorch loop" + (" fused adam" if fused else ""),
                         "seeds": procs, "batching": f"{procs} proc x {threads} thread",
                         "seed_it_per_s": round(rate, 2), "first_call_s": None,
                         "gflop_per_seed_it": round(gflop, 3),
                         "gflop_per_s": round(rate * gflop, 1)})
    return rows


def _torch_check(cfg) -> dict:
    """``bench_torch.check`` of the config at its scale (the fast path's step), rounded."""
    from jcount.bench import bench_torch
    r = bench_torch.check(cfg)
    return {"number_loss": float(f"{r['number_loss']:.2g}"),
            "gesture_loss": float(f"{r['gesture_loss']:.2g}"),
            "step": float(f"{max(r['step'].values()):.2g}")}


def bench(many: int = 30, iterations: int = 4, plain: bool = True,
          torch: bool = True, study=2, protocol: bool = True) -> dict:
    """Measure; ``iterations`` per timed chunk (small: the plain path is slow). ``study``:
    whose config and main training (a number or a study file, e.g.
    ``jcount/studies/uncalibrated2.toml`` to time the values before the calibration on
    the same machine)."""
    paper = studies.study_config(study, "paper")
    cfg = paper
    cfg = dataclasses.replace(cfg, eval_every=iterations,
                              main=dataclasses.replace(cfg.main, iterations=iterations))
    stage = cfg.main
    batch = stage.n_sub_batches * 10
    peak = peak_gflops()
    bandwidth = {"1": round(stream_gbps(1), 1), "all": round(stream_gbps(), 1)}
    rows = _torch_rows(cfg, max(iterations, 3)) if torch else []
    check = _torch_check(paper) if rows else None
    cases = [("local", 1, None), ("variants", 1, None)]
    if plain:
        cases.append(("plain", 1, None))
    cases += [("local", many, None), ("local", many, many)]
    if plain:
        cases.append(("plain", many, None))
    for path, n_seeds, seed_batch in cases:
        reps = 1 if path == "plain" else 3
        first, per_chunk = _time_chunk(cfg, stage, n_seeds, path, repeats=reps,
                                       seed_batch=seed_batch)
        rate = n_seeds * iterations / per_chunk
        gflop = flops_per_iteration(cfg, batch, path) / 1e9
        rows.append({"path": path, "seeds": n_seeds,
                     "batching": ("vmap" if seed_batch else "lax.map") +
                                 f" on {min(len(jax.devices()), n_seeds)} device(s)",
                     "seed_it_per_s": round(rate, 2), "first_call_s": round(first, 1),
                     "gflop_per_seed_it": round(gflop, 3),
                     "gflop_per_s": round(rate * gflop, 1)})
    rows = [{**r, **roofline_columns(r, cfg, batch, peak, bandwidth)} for r in rows]
    ev1 = _time_eval(paper, 1, 2)
    evn = _time_eval(paper, many, 1)
    fast_many = max((r for r in rows if r["path"] == "local" and r["seeds"] == many),
                    key=lambda r: r["seed_it_per_s"])
    torch_best = max((r["seed_it_per_s"] for r in rows
                      if r["path"].startswith("pytorch loop")), default=None)
    iters = sum(s.iterations for s in paper.stages)
    points = sum(s.iterations // paper.eval_every + 1 for s in paper.stages)
    extra = 2 * len(paper.stages)  # close and far at each stage's last point
    # Each stage at its own batch (pre-training trains 2 and 3 skills, 20 and 30
    # sequences; the encoder's work, per layout, is the same in every stage).
    stages = {}
    for st in paper.stages:
        if st.name == paper.main.name:
            rate = fast_many["seed_it_per_s"]
        else:
            short = dataclasses.replace(st, iterations=iterations)
            rate = many * iterations / _time_chunk(cfg, short, many, "local", repeats=3)[1]
        stages[st.name] = {"iterations": st.iterations, "batch": st.n_sub_batches * 10,
                           "seed_it_per_s": round(rate, 2),
                           "seconds": round(st.iterations * many / rate)}
    train_s = sum(v["seconds"] for v in stages.values())
    whole = ({"paper_projection_s": protocol_projection(many, iterations, evn)}
             if protocol else {})
    return {**whole,
        "machine": {"cpu": _cpu_name(), "cores": os.cpu_count(),
                    "devices": [str(d) for d in jax.devices()], "jax": jax.__version__,
                    "xla_flags": os.environ.get("XLA_FLAGS", ""),
                    "peak_gflop_per_s": round(peak, 1), "bandwidth_gb_per_s": bandwidth},
        "study": str(study), "training_values": {
            f: getattr(paper, f) for f in ("feedback", "targets", "optimizer", "momentum",
                                           "rate_scale", "reduction")},
        "batch": batch, "iterations_per_chunk": iterations,
        "training": rows,
        "pytorch_check": check,
        "fast_vs_pytorch": (round(fast_many["seed_it_per_s"] / torch_best, 1)
                            if torch_best else None),
        "evaluation_s": {"1": round(ev1, 2), str(many): round(evn, 2)},
        "study2_paper_projection_s": {"seeds": many, "iterations": iters,
                                      "stages": stages,
                                      "evaluations": points + extra,
                                      "training": round(train_s),
                                      "evaluation": round((points + extra) * evn),
                                      "seconds": round(train_s + (points + extra) * evn)},
    }


def protocol_projection(many: int, iterations: int, evaluation_s: float) -> dict:
    """The whole paper (``jcount paper``) at the paper's scale with ``many`` seeds,
    projected from measured rates: each stage's chunk timed at its own batch (the
    pre-trainings, the three studies' main trainings), times its seed-iterations (Study
    3: the coarse lengths' sum; its fine phase, at most 4 more lengths, not counted;
    with ``search.curves = "chosen"`` the chosen length again, counted as the longest,
    the most it can be), plus one evaluation of ``many`` seeds (``evaluation_s``, one
    test set) per point and test set evaluated. Compiles, rendering and writing not
    counted."""
    pre = studies.pretraining_config("paper")
    stages, total = {}, {"training": 0.0, "evaluation": 0.0}
    work = [(s.name, pre, s, [s.iterations]) for s in pre.pretraining]
    for n in (1, 2, 3):
        cfg = studies.study_config(n, "paper")
        work.append((f"study{n}", cfg, cfg.main, list(cfg.main.run_lengths)))
    for name, cfg, stage, lengths in work:
        short = dataclasses.replace(stage, iterations=iterations, search=None)
        # (the stage alone: the study's lengths need not be multiples of the chunk)
        timing = dataclasses.replace(cfg, eval_every=iterations, pretraining=(), main=short)
        rate = many * iterations / _time_chunk(timing, short, many, "local", repeats=3)[1]
        sets = lambda L: (3 * (L // cfg.eval_every + 1) if stage.extra_sets_every_point
                          else L // cfg.eval_every + 1 + 2)
        if stage.search and stage.search.curves == "chosen":            # the ends, then the chosen again
            again = max(lengths)
            seed_its = (sum(lengths) + again) * many
            evals = 3 * len(lengths) + sets(again)
        else:
            seed_its = sum(lengths) * many
            evals = sum(sets(L) for L in lengths)      # of all ``many`` seeds at once
        train_s, eval_s = seed_its / rate, evals * evaluation_s
        stages[name] = {"lengths": lengths, "batch": stage.n_sub_batches * 10,
                        "seed_it_per_s": round(rate, 2), "training_s": round(train_s),
                        "evaluations": evals, "evaluation_s": round(eval_s)}
        total["training"] += train_s
        total["evaluation"] += eval_s
    return {"seeds": many, "stages": stages,
            **{k: round(v) for k, v in total.items()},
            "seconds": round(sum(total.values()))}


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def format_table(result: dict) -> str:
    peak = result["machine"]["peak_gflop_per_s"]
    lines = [("| path | seeds | batching | seed-it/s | GFLOP/seed-it | GFLOP/s | % of peak "
              "| GB/seed-it | FLOP/B | roofline seed-it/s | of roofline | first call s |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["training"]:
        first = "" if r["first_call_s"] is None else r["first_call_s"]
        roof = (f"{r['gb_per_seed_it']} | {r['flop_per_byte']} | "
                f"{r['roofline_seed_it_per_s']} ({r['bound']}) | {r['of_roofline']:.2f}"
                if "of_roofline" in r else " | | | ")   # (a bench from before the roofline)
        lines.append(f"| {r['path']} | {r['seeds']} | {r['batching']} | "
                     f"{r['seed_it_per_s']} | {r['gflop_per_seed_it']} | {r['gflop_per_s']} "
                     f"| {100 * r['gflop_per_s'] / peak:.1f} | {roof} | {first} |")
    ev = result["evaluation_s"]
    p = result["study2_paper_projection_s"]
    m = result["machine"]
    lines += ["", (f"machine: {m['cpu']}, {m['cores']} cores, {len(m['devices'])} JAX "
                   f"device(s); practical peak (2048^3 float32 matmul per device, all at "
                   f"once): {peak} GFLOP/s"
                   + (f"; memory bandwidth (STREAM triad, 64 MiB arrays): "
                      f"{m['bandwidth_gb_per_s']['1']} GB/s on one device, "
                      f"{m['bandwidth_gb_per_s']['all']} GB/s on all"
                      if "bandwidth_gb_per_s" in m else "")),
              ("roofline: the most seed-iterations a second the peak and the bandwidth "
               "allow the row's FLOPs and bytes (engine/cost.py: bytes a lower bound from "
               "the shapes), on the devices it uses; of roofline: its rate over that"),
              "evaluation (3000 test sequences): " +
              ", ".join(f"{k} seed(s) {v} s" for k, v in ev.items()),
              "(first call: compile + one timed chunk)"]
    c = result.get("pytorch_check")
    if c:
        lines.append(f"the PyTorch loop against jcount's step from the same parameters and "
                     f"batch: losses apart by {c['number_loss']:.2g} and "
                     f"{c['gesture_loss']:.2g} (relative), one update's step by at most "
                     f"{c['step']:.2g} of its layer's largest")
    if result.get("fast_vs_pytorch"):
        lines.append(f"fast path, {p['seeds']} seeds, against the best PyTorch loop: "
                     f"{result['fast_vs_pytorch']}x")
    per_stage = ", ".join(f"{name} {v['iterations']} at batch {v['batch']}, "
                          f"{v['seed_it_per_s']} seed-it/s ({v['seconds']} s)"
                          for name, v in p.get("stages", {}).items())
    if "training_values" in result:
        values = ", ".join(f"{k} {v}" for k, v in result["training_values"].items())
        lines.append(f"study {result['study']}'s config: {values}")
    lines.append(f"projected study {result.get('study', 2)}, paper scale, {p['seeds']} seeds: "
                 f"{p['iterations']} "
                 f"iterations ({p['training']} s: {per_stage}) + {p['evaluations']} "
                 f"evaluations ({p['evaluation']} s) = {p['seconds'] / 60:.1f} min "
                 f"(compiles and start-up not counted)")
    q = result.get("paper_projection_s")
    if q:
        parts = ", ".join(f"{k} {v['training_s'] / 60:.0f} + {v['evaluation_s'] / 60:.0f} min"
                          for k, v in q["stages"].items())
        lines.append(f"projected whole paper (jcount paper), {q['seeds']} seeds: training "
                     f"{q['training'] / 60:.0f} min + evaluation {q['evaluation'] / 60:.0f} "
                     f"min = {q['seconds'] / 60:.0f} min ({parts}; Study 3's coarse lengths "
                     f"and its chosen one again, counted as the longest; compiles and "
                     f"start-up not counted)")
        measured = measured_paper()
        if measured:
            lines.append(f"measured ({MEASURED_PAPER}): " + ", ".join(
                f"{k} {v / 60:.1f} min" for k, v in measured.items())
                + f", total {sum(measured.values()) / 60:.1f} min")
    return "\n".join(lines)


# the committed timed ``jcount paper --seeds 30`` (its README says how it was run)
MEASURED_PAPER = "results/bench/paper_e2e/paper.json"


def measured_paper(path: str | None = None) -> dict:
    """The wall time per stage of the timed ``jcount paper`` in ``path`` (default
    ``MEASURED_PAPER``), if any."""
    from pathlib import Path
    p = Path(path or MEASURED_PAPER)
    return json.loads(p.read_text()).get("wall_s", {}) if p.exists() else {}


def main(as_json: bool = False, many: int = 30, iterations: int = 4,
         out: str | None = "results/bench", torch: bool = True, plain: bool = True,
         study=2) -> None:
    result = bench(many, iterations, plain=plain, torch=torch, study=study)
    if out:
        from pathlib import Path

        from jcount.io import atomic_path
        Path(out).mkdir(parents=True, exist_ok=True)
        with atomic_path(Path(out) / "bench.json") as tmp:
            tmp.write_text(json.dumps(result, indent=2) + "\n")
        with atomic_path(Path(out) / "bench.md") as tmp:
            tmp.write_text(format_table(result) + "\n")
    print(json.dumps(result, indent=2) if as_json else format_table(result))
