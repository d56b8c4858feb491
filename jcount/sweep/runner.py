"""A sweep run: each group's program trained (resumable, checkpointed), its scores and
metrics saved when it ends, then the outputs written: ``points.csv``, ``points.json``,
``best.toml``, ``summary.json`` and ``figures/`` (this module writes each of them)."""
from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError
from jcount import config as config_mod
from jcount.engine import cache, checkpoints, data, programs, training
from jcount.engine.memory import check_memory
from jcount.io import atomic_path, code_commit, exclusive, json_safe, load_npz, save_npz
from jcount.model import padding
from jcount.sweep.figures import figures as draw_figures
from jcount.sweep.groups import Group, _group_config, run_config
from jcount.sweep.results import (best_point, importance, point_scores, point_table)
from jcount.sweep.spec import SCORES, Sweep, load_sweep

SWEEP_FORMAT = 1

def group_values(sweep: Sweep, g: Group) -> dict[str, programs.RunValues]:
    """Each stage's traced values of a group's runs: each point's own
    (``programs.run_values`` of its config), point-major (each point's seeds)."""
    n = len(sweep.seeds)
    cfgs = [run_config(sweep.configs[i], len(g.config.stages)) for i in g.points]
    return {stage.name: programs.concat_values(
                [programs.run_values(c, c.stages[si], n) for c in cfgs])
            for si, stage in enumerate(g.config.stages)}


def group_params(sweep: Sweep, g: Group):
    """Each run's initial network: its point's own (narrow) initialisation from its seed,
    placed into the group's padded arrays."""
    keys = data.seed_keys(sweep.seeds)
    pad = jax.jit(jax.vmap(lambda q: padding.pad_params(q, g.config.network)))
    per_point = []
    for i in g.points:
        p = data.init_params(sweep.configs[i], keys)
        if "widths" in g.traced:
            p = pad(p)
        per_point.append(p)
    return jax.tree.map(lambda *a: jnp.concatenate(a), *per_point)



def shares_pretraining(sweep: Sweep, g: Group) -> bool:
    """Whether the group's points differ only after the pre-training (e.g. in the main
    training's rates): then each seed is pre-trained once, from the cache every study
    uses, and only the main training runs per point."""
    cfgs = [sweep.configs[i] for i in g.points]
    return (g.config.main is not None and bool(g.config.pretraining)
            and len({c.pretraining_key() for c in cfgs}) == 1)


def cached_pretraining(sweep: Sweep, g: Group) -> bool:
    """Whether the group's points take their pre-trainings from the cache (each distinct
    one trained there once, all seeds as one program, and shared with every group and
    study that has it) and only the main training runs in the group's program: where
    they share one, or where the sweep file asks for it (``pretraining = "cache"``)."""
    return shares_pretraining(sweep, g) or (
        sweep.pretraining == "cache" and g.config.main is not None
        and bool(g.config.pretraining))


def pretraining_configs(sweep: Sweep, g: Group) -> list:
    """The group's distinct pre-trainings, in the order its points first have them: a
    config of each."""
    first = {}
    for i in g.points:
        first.setdefault(sweep.configs[i].pretraining_key(), sweep.configs[i])
    return list(first.values())


def run_group(sweep: Sweep, g: Group, ckpt_path: Path, digest: str, *,
              on_chunk=None, stop_after: int | None = None):
    """Train a group's runs through the sweep's stages; returns its metrics."""
    runs = [s for _ in g.points for s in sweep.seeds]
    values = group_values(sweep, g)
    stages, offset = g.config.stages, 0
    if cached_pretraining(sweep, g):
        n, pres = len(sweep.seeds), pretraining_configs(sweep, g)
        loaded = [cache.pretrain(c, sweep.seeds, progress=False) for c in pres]
        if on_chunk is not None:
            on_chunk(len(pres) * sum(s.iterations for s in g.config.pretraining)
                     / len(g.points))
        which = [next(j for j, c in enumerate(pres) if c.pretraining_key()
                      == sweep.configs[i].pretraining_key()) for i in g.points]
        params = jax.tree.map(lambda *a: jnp.concatenate(a), *[p for p, _ in loaded])
        rows = np.concatenate([j * n + np.arange(n) for j in which])   # each point's seeds
        pre = {name: {key: v if key == "iterations" else
                      np.concatenate([loaded[j][1][name][key] for j in which])
                      for key, v in m.items()} for name, m in loaded[0][1].items()}
        stages, offset = (g.config.main,), len(g.config.pretraining)
    else:
        params, pre, rows = group_params(sweep, g), {}, None
    resume = (checkpoints.read_checkpoint(ckpt_path, digest, runs, g.config, stages)
              if ckpt_path.exists() else None)
    _, metrics = training.run_stages(g.config, stages, offset, runs, params,
                                     ckpt_path=ckpt_path, digest=digest, resume=resume,
                                     progress=False, values=values, traced=g.traced,
                                     on_chunk=on_chunk, rows=rows,
                                     stop_after=stop_after)
    return {**pre, **metrics}


def group_iterations(sweep: Sweep, g: Group) -> int:
    """Run-iterations the group computes (the progress bar's unit); a shared
    pre-training counts once per seed."""
    n = len(sweep.seeds)
    if cached_pretraining(sweep, g):
        return n * (len(pretraining_configs(sweep, g))
                    * sum(s.iterations for s in g.config.pretraining)
                    + len(g.points) * g.config.main.iterations)
    return len(g.points) * n * sum(s.iterations for s in g.config.stages)


def checkpointed_iterations(sweep: Sweep, gi: int, out: Path) -> int:
    """Run-iterations a group's checkpoint holds (0 without one), in
    ``group_iterations``' unit: a resumed sweep's progress starts where it stopped. Read
    from the checkpoint's position alone (``read_checkpoint`` checks it on resume)."""
    path = out / "groups" / f"g{gi}.checkpoint.npz"
    if not path.exists():
        return 0
    g = sweep.groups[gi]
    with np.load(path) as z:
        stage, chunks = int(z["stage"]), int(z["chunks"])
    n = len(sweep.seeds)
    if cached_pretraining(sweep, g):      # its checkpoint is the main stage's alone
        return n * (len(pretraining_configs(sweep, g))
                    * sum(s.iterations for s in g.config.pretraining)
                    + len(g.points) * chunks * g.config.eval_every)
    stages = g.config.stages
    done = sum(s.iterations for s in stages[:stage]) + chunks * g.config.eval_every
    return len(g.points) * n * done


# ---------------------------------------------------------------------------------------
# The sweep

def describe(sweep: Sweep) -> dict:
    """What identifies a sweep's results (checked on --resume)."""
    return {"format": SWEEP_FORMAT, "name": sweep.name, "base": sweep.base,
            "seeds": sweep.seeds, "stages": [s.name for s in sweep.configs[0].stages
                                             [:sweep.stages]],
            "score": sweep.score, "axes": sweep.axes,
            "points": [c.digest() for c in sweep.configs],
            "groups": [g.points for g in sweep.groups],
            **({"pretraining": sweep.pretraining} if sweep.pretraining != "program" else {})}


def _group_digest(sweep: Sweep, gi: int) -> str:
    return config_mod.hash_of([describe(sweep), gi])


def run_sweep(path: str | Path, out: str | Path, *, resume: bool = False,
              progress: bool = True, one_by_one: bool = False,
              stop_after: int | None = None, memory_limit: int | None = None,
              cluster=None, on_poll=None) -> dict:
    """Run every point of the sweep file ``path`` for its seeds and write the table, the
    best point and the figures to ``out``. ``one_by_one``: every point its own program
    (as running them one after another would), for comparison. ``stop_after`` chunks,
    raise ``training.RunInterrupted`` (a test seam). ``cluster``
    (``jcount.cluster.Cluster``): each group a Ray task, with the same outputs
    (``on_poll``: its test seam)."""
    if cluster is not None:
        cluster.require()
        if stop_after is not None:
            raise JcountError("stop_after is the in-process sweep's test seam")
    sweep = load_sweep(path, memory_limit)
    if one_by_one:
        sweep = sweep._replace(groups=[Group([i], *_group_config(
            [run_config(sweep.configs[i], sweep.stages)])) for i in range(len(sweep.points))])
    check_memory(sweep, memory_limit)
    out = Path(out)
    _check_out(out, sweep, resume)
    (out / "groups").mkdir(parents=True, exist_ok=True)
    with exclusive(out, f"--out {out}"):      # one writer at a time
        _check_out(out, sweep, resume)
        return _run_sweep(sweep, out, progress, one_by_one, stop_after, cluster, on_poll)


def _run_sweep(sweep: Sweep, out: Path, progress: bool, one_by_one: bool,
               stop_after: int | None, cluster, on_poll) -> dict:
    spec = describe(sweep)
    if not (out / "sweep.json").exists():
        with atomic_path(out / "sweep.json") as tmp:
            tmp.write_text(json.dumps(spec, indent=1) + "\n")

    t0 = time.time()
    total = sum(group_iterations(sweep, g) for g in sweep.groups)
    done_groups = [gi for gi in range(len(sweep.groups)) if (out / "groups" /
                                                            f"g{gi}.npz").exists()]
    from tqdm import tqdm
    initial = sum(group_iterations(sweep, sweep.groups[gi]) for gi in done_groups)
    initial += sum(checkpointed_iterations(sweep, gi, out) for gi in range(len(sweep.groups))
                   if gi not in done_groups)
    bar = tqdm(total=total, desc=f"sweep {sweep.name}", unit="run-it", disable=not progress,
               dynamic_ncols=True, smoothing=0.3, initial=initial)
    scores = {gi: _read_group(out, sweep, gi)[1] for gi in done_groups}
    groups_run = 0

    def note():
        done = sum(len(sweep.groups[gi].points) for gi in scores)
        best = _best_so_far(sweep, scores)
        text = f"points {done}/{len(sweep.points)}"
        if best is not None:
            text += f" · best {sweep.score} {best[1]:.3f} (point {best[0]})"
        bar.set_postfix_str(text)

    note()

    def finished(gi: int, metrics: dict) -> None:
        scores[gi] = _write_group(out, sweep, gi, metrics)
        (out / "groups" / f"g{gi}.checkpoint.npz").unlink(missing_ok=True)
        note()

    try:
        if cluster is not None:
            todo = {gi: (out / "groups" / f"g{gi}.checkpoint.npz", _group_digest(sweep, gi))
                    for gi in range(len(sweep.groups)) if gi not in scores}
            cluster.run_groups(sweep, todo, finished, bar, on_poll)
            groups_run = len(todo)
        for gi, g in enumerate(sweep.groups):
            if gi in scores:
                continue
            ckpt = out / "groups" / f"g{gi}.checkpoint.npz"
            n_runs = len(g.points) * len(sweep.seeds)
            metrics = run_group(sweep, g, ckpt, _group_digest(sweep, gi),
                                on_chunk=lambda k, n=n_runs: bar.update(round(k * n)),
                                stop_after=stop_after)
            groups_run += 1
            finished(gi, metrics)
    finally:
        bar.close()
    table = point_table(sweep, scores, {gi: _read_group(out, sweep, gi)[0]
                                        for gi in range(len(sweep.groups))})
    compiled = sweep_programs(sweep)
    summary = {"sweep": sweep.name, "description": sweep.description, "base": sweep.base,
               "score": sweep.score, "score_label": SCORES[sweep.score].label,
               "seeds": sweep.seeds, "points": len(sweep.points),
               "groups": len(sweep.groups), "groups_run_now": groups_run,
               "programs": len(compiled),
               "compiles": sum(getattr(f, "_cache_size", lambda: 0)() for f in compiled),
               "traced": [sorted(g.traced) for g in sweep.groups],
               "one_by_one": one_by_one, "wall_s": round(time.time() - t0, 1),
               **({"ray": True} if cluster is not None else {}),
               "runs": len(sweep.points) * len(sweep.seeds), "commit": code_commit()}
    summary["points_x_seeds_per_hour"] = (round(3600 * summary["runs"] / summary["wall_s"], 1)
                                          if not done_groups and summary["wall_s"] else None)
    return write_outputs(out, sweep, table, summary)


def sweep_programs(sweep: Sweep) -> list:
    """The distinct jitted programs (training chunks, evaluation) the sweep's groups run:
    one per stage and shape, whatever the rates, activations, widths or lengths."""
    seen = {}
    for g in sweep.groups:
        if cached_pretraining(sweep, g):   # the cached pre-trainings' own programs
            chunks = [(c, s, frozenset()) for c in pretraining_configs(sweep, g)
                      for s in c.pretraining]
            chunks.append((g.config, g.config.main, g.traced))
        else:
            chunks = [(g.config, s, g.traced) for s in g.config.stages]
        for cfg, stage, traced in chunks:
            f = programs.make_chunk(programs.program(cfg, stage, traced=traced))
            seen[id(f)] = f
        f = programs.make_evaluate(g.config, None, g.traced)
        seen[id(f)] = f
    return list(seen.values())


def _check_out(out: Path, sweep: Sweep, resume: bool) -> None:
    if out.exists() and not out.is_dir():
        raise JcountError(f"--out {out} is a file, not a folder")
    held = out / "sweep.json"
    if not resume:
        if held.exists():
            raise JcountError(f"--out {out} already holds a sweep (sweep.json); pass "
                              f"--resume to continue it, or choose another --out")
        return
    if not held.exists():
        raise JcountError(f"--resume: {out} holds no sweep (no sweep.json)")
    try:
        old = json.loads(held.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise JcountError(f"--resume: {held} is corrupt ({e})") from None
    new = json.loads(json.dumps(describe(sweep)))
    if old != new:
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        raise JcountError(f"--resume: {held} is a different sweep (differs in: "
                          f"{', '.join(diff)})")


def _write_group(out: Path, sweep: Sweep, gi: int, metrics: dict) -> np.ndarray:
    """Save a finished group's metrics and return its scores [points, seeds]."""
    g = sweep.groups[gi]
    stages = [s.name for s in g.config.stages]
    sc = point_scores(metrics, stages, g.config.eval_every, sweep.score)
    arrays = {f"{stage}/{k}": v for stage, m in metrics.items() for k, v in m.items()}
    arrays.update(points=np.asarray(g.points, np.int64),
                  seeds=np.asarray(sweep.seeds, np.int64), scores=sc.astype(np.float64),
                  **{f"score/{name}": point_scores(metrics, stages, g.config.eval_every,
                                                   name)
                     for name in SCORES})
    save_npz(out / "groups" / f"g{gi}.npz", arrays)
    return sc.reshape(len(g.points), len(sweep.seeds))


def _read_group(out: Path, sweep: Sweep, gi: int) -> tuple[dict, np.ndarray]:
    path = out / "groups" / f"g{gi}.npz"
    z = load_npz(path, "sweep group results",
                     "delete it and run the sweep with --resume to redo that group")
    g = sweep.groups[gi]
    if "scores" not in z or z["points"].tolist() != g.points:
        raise JcountError(f"{path} does not hold group {gi}'s points {g.points}; delete it "
                          f"to run the group again")
    return z, z["scores"].reshape(len(g.points), len(sweep.seeds))


def _best_so_far(sweep: Sweep, scores: dict):
    sign = 1 if SCORES[sweep.score].higher_is_better else -1
    best = None
    for gi, sc in scores.items():
        for i, point in enumerate(sweep.groups[gi].points):
            m = float(np.mean(sc[i]))
            if best is None or sign * m > sign * best[1]:
                best = (point, m)
    return best



def write_outputs(out: Path, sweep: Sweep, table: list[dict], summary: dict) -> dict:
    """Write the table, the best point's config, the figures and the summary."""
    axes = list(sweep.axes)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["point", "group", *axes, "mean", "ci_low", "ci_high",
                *[f"seed_{s}" for s in sweep.seeds]])
    for r in table:
        w.writerow([r["point"], r["group"], *[json.dumps(r[a]) if isinstance(r[a], list)
                                              else r[a] for a in axes],
                    r["mean"], r["ci_low"], r["ci_high"], *r["per_seed"]])
    with atomic_path(out / "points.csv") as tmp:
        tmp.write_text(buf.getvalue())
    with atomic_path(out / "points.json") as tmp:
        tmp.write_text(json.dumps(json_safe(table), indent=1) + "\n")
    best = best_point(table, sweep.score)
    cfg = sweep.configs[best["point"]]
    with atomic_path(out / "best.toml") as tmp:
        tmp.write_text(f"# The best point of sweep {sweep.name} ({SCORES[sweep.score].label} "
                       f"{best['mean']:.3f}, point {best['point']}: "
                       f"{ {a: best[a] for a in axes} }).\n"
                       f"# Run it: jcount study {out / 'best.toml'}\n"
                       + config_mod.to_toml(cfg))
    summary = {**summary, "best": best, "importance": importance(sweep, table)}
    summary["figures"] = draw_figures(sweep, table, out / "figures")
    summary = json_safe(summary)
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


