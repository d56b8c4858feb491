"""Where the calibrated main training's time goes (issue 34): Study 2's main training at
the paper's scale (batch 60, Adam per loss, teacher-forced frames), many seeds in one
program as a run has them, profiled op by op, and beside it two programs that are not
the algorithm but bound what a cut could win: the backward pass pulled once (for the
losses' sum) instead of once per loss, and no Adam (the gradients applied as they are).
And the algorithm with its two pulls stacked (``jax.vmap`` over the pull), and whether
its first chunk's parameters are bit-identical to the two pulls'. It changes no default.

    python experiments/profile_main.py [--seeds 30] [--iterations 8] [--rounds 4]

writes ``results/evidence/profile-main.json``: each program's seed-iterations/s (the
median of ``--rounds`` chunks, the programs taking turns, so the machine's drift falls on
each alike), and the base program's core time per seed-iteration by part (forward,
backward, the rest: Adam and the loop) with its costliest operations (XLA's names, shapes
and what they compute, from the profiler's trace and the compiled program). Also the
fast path's Hidden 3 cotangent in its earlier form (``local.times_transposed``).
``--profile NAME``: profile that program op by op instead of the base one."""
from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import glob
import gzip
import json
import os
import platform
import re
import tempfile
import time

import jcount

jcount.configure()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jcount import studies  # noqa: E402
from jcount.bench import _cpu_name, peak_gflops  # noqa: E402
from jcount.engine import data, learning, optim, programs  # noqa: E402
from jcount.model.encoders import local  # noqa: E402
from jcount.scene import render  # noqa: E402

from _common import write_result  # noqa: E402


@contextlib.contextmanager
def _patched(module, name: str, value):
    """``module.name`` is ``value`` inside the block (read when a program is traced)."""
    orig = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, orig)


def _one_pull_gradients(loss, params, etas, per_loss, train_number):
    """Both optimizers get the gradient of the losses' sum: one backward pass."""
    ls, pull = jax.vjp(loss, params)
    g, = pull(learning.Losses(jnp.ones(()), jnp.ones(())))
    return (g, g), ls


_GRADIENTS = learning.gradients      # the algorithm's, whatever a variant patches in


def _stacked_gradients(loss, params, etas, per_loss, train_number):
    """The algorithm, its two cotangents pulled at once (``jax.vmap`` over the pull)."""
    if not (per_loss and train_number):
        return _GRADIENTS(loss, params, etas, per_loss, train_number)
    ls, pull = jax.vjp(loss, params)
    g, = jax.vmap(pull)(learning.Losses(jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0])))
    return (jax.tree.map(lambda a: a[0], g), jax.tree.map(lambda a: a[1], g)), ls


# "no adam": each loss's gradient taken as its direction, no moments read or written;
# "cotangent as ct @ W3.T": Hidden 3's input cotangent in the form before
# ``local.times_transposed`` (the same bits, slower)
VARIANTS = {
    "calibrated": contextlib.nullcontext,
    "cotangent as ct @ W3.T": lambda: _patched(local, "times_transposed",
                                               lambda a, w: a @ w.T),
    "one pull": lambda: _patched(learning, "gradients", _one_pull_gradients),
    "no adam": lambda: _patched(optim, "adam_direction", lambda state, g, t: (g, state)),
    "stacked pulls (vmap)": lambda: _patched(learning, "gradients", _stacked_gradients)}


def _fresh(state):
    """A copy of a chunk's (params, opt_state): a chunk takes its inputs' arrays (donated),
    and each variant and round starts from the same state."""
    return jax.block_until_ready(jax.tree.map(jnp.copy, state))


def _programs(seeds: int, iterations: int):
    paper = studies.study_config(2, "paper")
    cfg = dataclasses.replace(paper, eval_every=iterations)
    keys = data.seed_keys(range(seeds))
    params = data.init_params(cfg, keys)
    train = data.training_sets(cfg, keys)
    scene = render.scene_of(cfg)
    values = programs.run_values(cfg, cfg.main, seeds)
    state = (params, programs.init_opt_state(cfg, params))
    made = {}
    for name, variant in VARIANTS.items():
        with variant():
            programs.make_chunk.cache_clear()
            chunk = programs.make_chunk(programs.program(cfg, cfg.main))
            call = (lambda s, start, chunk=chunk:
                    chunk(s[0], s[1], values, scene, train, keys.schedule, jnp.int32(start)))
            out = call(_fresh(state), 0)    # compiles (inside the patch: it is traced now)
            out = call(out[:2], iterations)  # and the sharded inputs' second compile
            jax.block_until_ready(out)
            made[name] = (chunk, call, out[:2])
    ref = jax.tree.leaves(made["calibrated"][2][0])
    same = {name: all(np.array_equal(a, b) for a, b in zip(ref, jax.tree.leaves(m[2][0])))
            for name, m in made.items() if name != "calibrated"}
    programs.make_chunk.cache_clear()
    return made, (values, scene, train, keys.schedule), same


def _rates(made, seeds: int, iterations: int, rounds: int) -> dict:
    rates = {name: [] for name in made}
    for r in range(rounds):
        for name, (_, call, state) in made.items():
            state = _fresh(state)
            t = time.perf_counter()
            jax.block_until_ready(call(state, (r + 2) * iterations))
            rates[name].append(seeds * iterations / (time.perf_counter() - t))
    base = float(np.median(rates["calibrated"]))
    return {name: {"seed_it_per_s": round(float(np.median(v)), 1),
                   "vs_calibrated": round(float(np.median(v)) / base, 3),
                   "rounds": [round(x, 1) for x in v]} for name, v in rates.items()}


SKIP = ("ThunkExecutor", "$", "Slinky", "while", "conditional", "PjitFunction")


def _part(op_name: str) -> str:
    if "transpose(jvp" in op_name:
        return "backward"
    return "forward" if "jvp(" in op_name else "the rest"


def _profile(made, args, seeds: int, iterations: int, top: int,
             name: str = "calibrated") -> dict:
    """Core time per seed-iteration by part and by operation, from one traced chunk of
    the program ``name``."""
    chunk, call, state = made[name]
    hlo = chunk.lower(*state, *args, jnp.int32(0)).compile().as_text()
    info = {}
    for m in re.finditer(r"^\s*(?:ROOT )?%?([\w.\-]+) = (\S+) .*$", hlo, re.M):
        name = re.search(r'op_name="([^"]*)"', m.group(0))
        info[m.group(1)] = (m.group(2).split("{")[0], name.group(1) if name else "")
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            jax.block_until_ready(call(_fresh(state), 10 * iterations))
        path = glob.glob(os.path.join(tmp, "**", "*.trace.json.gz"), recursive=True)[0]
        events = json.load(gzip.open(path))["traceEvents"]
    per_op, calls = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith(SKIP):
            per_op[e["name"]] += e["dur"]
            calls[e["name"]] += 1
    n = seeds * iterations
    ms = lambda us: round(us / 1e3 / n, 3)
    parts = collections.Counter()
    for name, us in per_op.items():
        parts[_part(info.get(name, ("", ""))[1])] += us
    total = sum(per_op.values())
    return {
        "core_ms_per_seed_it": ms(total),
        "parts_ms": {k: ms(v) for k, v in parts.most_common()},
        "operations": len(per_op),
        "top": [{"op": name, "ms": ms(us), "calls_per_seed_it": round(calls[name] / n, 2),
                 "shape": info.get(name, ("?", ""))[0], "part": _part(info.get(name, ("", ""))[1]),
                 "what": info.get(name, ("", ""))[1].split("/")[-1]}
                for name, us in per_op.most_common(top)],
        "top_share": round(sum(us for _, us in per_op.most_common(top)) / total, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--out", default="results/evidence/profile-main.json")
    ap.add_argument("--profile", default="calibrated", choices=list(VARIANTS),
                    help="the program profiled op by op [calibrated]")
    a = ap.parse_args()
    made, args, same = _programs(a.seeds, a.iterations)
    result = {"seeds": a.seeds, "iterations_per_chunk": a.iterations,
              "machine": {"cpu": _cpu_name(), "cores": os.cpu_count(),
                          "python": platform.python_version(), "jax": jax.__version__,
                          "peak_gflop_per_s": round(peak_gflops(), 1)},
              "rates": _rates(made, a.seeds, a.iterations, a.rounds),
              "params_bit_identical_after_two_chunks": same,
              "profiled": a.profile,
              "profile": _profile(made, args, a.seeds, a.iterations, a.top, a.profile)}
    write_result(a.out, result)
    print(json.dumps({k: result[k] for k in ("machine", "rates",
                                             "params_bit_identical_after_two_chunks")}))
    p = result["profile"]
    print("core ms per seed-iteration:", p["core_ms_per_seed_it"], p["parts_ms"])
    for row in p["top"]:
        print(f"{row['ms']:7.3f} {row['part']:9s} {row['shape']:22s} {row['what']}")


if __name__ == "__main__":
    main()
