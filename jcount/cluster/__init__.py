"""Sweeps and studies on a Ray cluster (architecture.md "Ray"; ``--ray [ADDRESS]``).

Ray (an optional extra, ``pip install -e '.[ray]'``) schedules, retries and moves the
results; jcount's programs are unchanged. One Ray task per group of runs: a sweep's
compiled group (``sweep.runner.run_group``), or a study's shard of seeds (its pre-training,
then each program of its main training: the whole stage, or one program of a length
search's lengths). Each task runs today's batched program on its worker's CPU devices
(``jcount.configure(devices=task_cpus)``), checkpoints where a local run does, and
returns its metrics; the driver writes exactly the outputs a local run writes.

- Faults: Ray retries a task whose worker dies (``MAX_RETRIES``); the retry resumes from
  the task's checkpoint, so it ends as an uninterrupted task would. A driver killed and
  restarted with ``--resume`` keeps every finished task's results (a sweep's group files,
  a study shard's kept parts) and resumes the others from their checkpoints.
- Files: the tasks read and write the pre-training cache (``$JCOUNT_CACHE``) and the
  checkpoints by path, so on a cluster of several nodes those paths (the cache and a
  sweep's ``--out``) must be on a file system every node sees; a local cluster shares
  this machine's.
- Progress: the tasks report each chunk to a small actor; the driver's one bar counts the
  runs' iterations over all tasks.
"""
from __future__ import annotations

import os
import socket
from pathlib import Path
from typing import NamedTuple

import numpy as np

import jcount
from jcount import JcountError, io
from jcount.cluster import reaper
from jcount.engine import cache, checkpoints
from jcount.engine.cache import cache_dir, digest_of
from jcount.runfolder.metrics import merge_parts, merge_runs
from jcount.studies import run
from jcount.studies.search import length_search, phase_programs, search_in_programs
from jcount.sweep.runner import run_group

INSTALL = "pip install -e '.[ray]'"
MAX_RETRIES = 3          # a task whose worker dies is run again (from its checkpoint)


class Cluster(NamedTuple):
    """Where to run: ``address`` None starts a local Ray cluster of ``local_cpus`` CPUs
    (None: all of this machine's); else the address of a running cluster ("auto", or
    "HOST:PORT"). Each task holds ``task_cpus`` CPUs, one JAX device each."""
    address: str | None = None
    task_cpus: int = 1
    local_cpus: int | None = None

    # The executor a study and a sweep are handed (by the CLI, or a test): they call
    # these and import nothing of Ray's.
    def require(self):
        return require_ray()

    def study(self, cfg, seeds, out: Path, **kw):
        return study_on_ray(self, cfg, seeds, out, **kw)

    def run_groups(self, sweep, groups: dict, on_result, bar=None, on_poll=None):
        return run_groups(self, sweep, groups, on_result, bar, on_poll)


def require_ray():
    """The ``ray`` module, or a clear error naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise JcountError(f"--ray needs Ray, an optional extra: {INSTALL}") from None
    return ray


def connect(cluster: Cluster):
    """Join (or start) the cluster; the tasks see this process's ``$JCOUNT_CACHE`` and
    ``PYTHONPATH``; a local cluster's workers run at this process's priority (not Ray's
    default niceness of 15). Reuses a connection this process already holds."""
    ray = require_ray()
    if cluster.task_cpus < 1:
        raise JcountError(f"--task-cpus must be >= 1, got {cluster.task_cpus}")
    if not ray.is_initialized():
        env = {"JCOUNT_CACHE": str(cache_dir().resolve())}
        if os.environ.get("PYTHONPATH"):
            env["PYTHONPATH"] = os.environ["PYTHONPATH"]
        kw = dict(runtime_env={"env_vars": env}, include_dashboard=False,
                  logging_level="ERROR", log_to_driver=False)
        # "local" starts a cluster of this machine's even where $RAY_ADDRESS names
        # another (Ray would join that one); an address is probed first, since Ray
        # retries a dead one for ever
        address = "local" if cluster.address is None else cluster.address
        if address != "local":
            _probe(address)
        if address == "local":
            # Ray starts its workers at niceness 15, below everything else on the
            # machine; a local cluster's tasks are the run itself (a user's own
            # $RAY_worker_niceness wins)
            os.environ.setdefault("RAY_worker_niceness", "0")
        try:
            if address == "local":
                ray.init(address="local", num_cpus=cluster.local_cpus, **kw)
            else:
                ray.init(address=address, **kw)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise JcountError(f"--ray {cluster.address or ''}: cannot reach a Ray "
                              f"cluster ({e})") from None
        if address == "local":
            reaper.reap_with_this_process()
    slots = int(ray.cluster_resources().get("CPU", 0)) // cluster.task_cpus
    if slots < 1:
        raise JcountError(f"the Ray cluster has fewer CPUs than --task-cpus "
                          f"{cluster.task_cpus}")
    return ray


CONNECT_TIMEOUT_S = 5.0


def _probe(address: str) -> None:
    """Refuse at once a cluster address ("HOST:PORT", or "auto": ``$RAY_ADDRESS``) where
    nothing listens, naming where the address came from."""
    source = f"--ray {address}"
    if address == "auto":
        address = os.environ.get("RAY_ADDRESS", "")
        if not address:
            return                      # Ray looks for a cluster started on this machine
        source = f"--ray auto: $RAY_ADDRESS={address}"
    address = address.removeprefix("ray://")
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise JcountError(f"{source}: not HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise JcountError(f"{source}: no Ray cluster answers at {host}:{port} "
                          f"({e.strerror or e}); start one (ray start --head), or leave "
                          f"ADDRESS out for a local cluster") from None


def _setup(task_cpus: int) -> None:
    """A worker's first step: jcount's process settings, one CPU device per CPU held."""
    jcount.configure(devices=task_cpus)


def _progress_actor(ray):
    @ray.remote(num_cpus=0)
    class Progress:
        """What the tasks have done: run-iterations, and each task's worker pid. Each
        try of a task counts on its own (a retry resumes from the task's checkpoint and
        counts again from there); a task's progress is its furthest try's, so the
        iterations a retry trains again are not counted twice."""
        def __init__(self):
            self.counts, self.pids = {}, {}

        def add(self, task, pid, k):
            tries = self.counts.setdefault(task, {})
            tries[pid] = tries.get(pid, 0.0) + k

        def started(self, task, pid):
            self.pids[task] = pid

        def poll(self):
            done = sum(max(tries.values()) for tries in self.counts.values())
            return done, dict(self.pids)
    return Progress.remote()


def run_tasks(ray, cluster: Cluster, fn, jobs: dict, on_result, bar=None, on_poll=None):
    """Run ``fn(progress, *args)`` as a Ray task for every ``jobs[key] = args``;
    ``on_result(key, value)`` on the driver as each ends (in the order they end).
    ``on_poll(pids, done)`` every poll (a test seam: the tasks' worker pids by key). A
    task that fails after its retries stops the run with its error (the finished ones'
    results are already written)."""
    if not jobs:
        return
    progress = _progress_actor(ray)
    remote = ray.remote(num_cpus=cluster.task_cpus, max_retries=MAX_RETRIES)(fn)
    refs = {remote.remote(progress, key, cluster.task_cpus, *args): key
            for key, args in jobs.items()}
    shown = 0.0
    try:
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
            done, pids = ray.get(progress.poll.remote())
            if bar is not None and done > shown:
                bar.update(min(round(done - shown), max(bar.total - bar.n, 0)))
                shown = done
            if on_poll is not None:
                on_poll(pids, done)
            for r in ready:
                key = refs.pop(r)
                try:
                    value = ray.get(r)
                except ray.exceptions.RayError as e:
                    raise JcountError(f"Ray task {key!r} failed: {e}") from None
                on_result(key, value)
    finally:
        for r in refs:
            ray.cancel(r, force=True)
        ray.kill(progress)


# ---------------------------------------------------------------------------------------
# A sweep: one task per group

def _sweep_group(progress, key, task_cpus, sweep, gi, ckpt, digest):
    _setup(task_cpus)
    progress.started.remote(key, os.getpid())
    g = sweep.groups[gi]
    n = len(g.points) * len(sweep.seeds)
    return run_group(sweep, g, Path(ckpt), digest,
                     on_chunk=lambda k: progress.add.remote(key, os.getpid(), k * n))


def run_groups(cluster: Cluster, sweep, groups: dict, on_result, bar=None, on_poll=None):
    """Train a sweep's ``groups`` ({gi: (checkpoint path, digest)}) as Ray tasks;
    ``on_result(gi, metrics)`` as each ends."""
    ray = connect(cluster)
    jobs = {f"group {gi}": (sweep, gi, str(ckpt), digest)
            for gi, (ckpt, digest) in groups.items()}
    run_tasks(ray, cluster, _sweep_group, jobs,
              lambda key, m: on_result(int(key.split()[1]), m), bar, on_poll)


# ---------------------------------------------------------------------------------------
# A study: shards of seeds

def shards_of(seeds, n_shards: int) -> list[list[int]]:
    """``seeds`` in ``n_shards`` contiguous shards as even as they go (none empty)."""
    seeds = list(seeds)
    n_shards = max(1, min(n_shards, len(seeds)))
    bounds = np.linspace(0, len(seeds), n_shards + 1).round().astype(int)
    return [seeds[a:b] for a, b in zip(bounds[:-1], bounds[1:])]


def _pretrain_shard(progress, key, task_cpus, cfg, seeds):
    _setup(task_cpus)
    progress.started.remote(key, os.getpid())
    cache.pretrain(cfg, seeds, progress=False,
                   on_chunk=lambda k: progress.add.remote(key, os.getpid(), k * len(seeds)))
    return True


def _main_part(progress, key, task_cpus, cfg, seeds, stage, part, ckpt, digest):
    """One shard's runs of one main-training program (``stage``: the main stage, or a
    length search's program of lengths), kept in ``part`` when it ends."""
    _setup(task_cpus)
    progress.started.remote(key, os.getpid())
    part, ckpt = Path(part), Path(ckpt)
    if part.exists():       # a retry of a task that ended but did not report
        return io.load_npz(part, "kept main-training metrics", "delete it to train again")
    runs = run.study_runs(stage, seeds)
    resume = (checkpoints.read_checkpoint(ckpt, digest, runs, cfg, (stage,))
              if ckpt.exists() else None)
    params, _ = cache.load_pretrained(cfg, seeds)
    m = run.train_main(cfg, stage, seeds, params, ckpt, digest, resume, progress=False,
                       on_chunk=lambda k: progress.add.remote(key, os.getpid(), k * len(runs)))
    io.save_npz(part, m)
    ckpt.unlink(missing_ok=True)
    return m


def _shard_folder(out: Path, cfg, shard) -> Path:
    return cache_dir() / "runs" / digest_of(out.resolve(), cfg.digest(), list(shard), "ray")


def clear_study(out: Path, cfg, seeds, n_shards: int) -> None:
    """Remove a study's kept shard parts and checkpoints (a fresh, not resumed, run; and
    the end of one)."""
    for shard in shards_of(seeds, n_shards):
        folder = _shard_folder(out, cfg, shard)
        for f in (sorted(folder.glob("*.npz")) if folder.is_dir() else []):
            f.unlink(missing_ok=True)


def study_shards(cluster: Cluster, ray) -> int:
    """How many shards a study's seeds are split into: one per task slot."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)) // cluster.task_cpus)


def study_on_ray(cluster: Cluster, cfg, seeds, out: Path, *, resume: bool,
                 progress: bool = True, on_poll=None):
    """A study's pre-training and main training as Ray tasks over shards of its seeds;
    returns ``(pre-training metrics, main-training metrics)`` as ``run_study``'s one
    process would, and the function that removes the kept shard parts (once the run's
    metrics are written). Each program of the main training (``search.length_programs``; a length
    search's fine lengths chosen from all seeds' coarse means) is one task per shard; the
    shards' runs are put back in the one-process order (seed-major within a program)."""
    from tqdm import tqdm

    ray = connect(cluster)
    n_shards = study_shards(cluster, ray)
    shards = shards_of(seeds, n_shards)
    if not resume:
        clear_study(out, cfg, seeds, n_shards)
    stage = cfg.main
    missing = [s for s in seeds if not cache.seed_file(cfg, s).exists()]
    pre_its = sum(s.iterations for s in cfg.pretraining)
    search = search_in_programs(stage)
    # a bisection's lengths are chosen as it goes: none known before its first
    coarse = (() if stage.search and stage.search.strategy == "bisect"
              else stage.run_lengths if search else (stage.iterations,))
    total = pre_its * len(missing) + len(seeds) * (sum(coarse) if search else
                                                  sum(stage.run_lengths))
    bar = tqdm(total=total, desc=f"study {cfg.study} on Ray ({len(shards)} shards)",
               unit="run-it", disable=not progress, dynamic_ncols=True, smoothing=0.3)
    try:
        pre_shards = [sh for sh in shards_of(missing, n_shards) if sh]
        run_tasks(ray, cluster, _pretrain_shard,
                  {f"pretrain {sh[0]}-{sh[-1]}": (cfg, sh) for sh in pre_shards},
                  lambda key, value: None, bar, on_poll)
        _, pre_metrics = cache.load_pretrained(cfg, seeds)

        def phase(name: str, lengths, curves: str | None = None) -> dict:
            """Every program of ``lengths`` (the main stage itself when no search) for
            every shard; the programs' metrics merged as the one process merges them."""
            if name not in ("main", "coarse"):    # lengths the search chose as it went
                bar.total += len(seeds) * sum(lengths)
                bar.refresh()
            results, jobs, where = {}, {}, {}
            by_shard = []                  # each shard's programs, in its own cache folder
            for shard in shards:
                folder = _shard_folder(out, cfg, shard)
                folder.mkdir(parents=True, exist_ok=True)
                by_shard.append(phase_programs(stage, folder, name, lengths, curves, search))
            programs = by_shard[0]
            for i in range(len(programs)):
                for j, shard in enumerate(shards):
                    p = by_shard[j][i]
                    if resume and p.part.exists():
                        results[(i, j)] = io.load_npz(p.part, "kept main-training metrics",
                                                      "delete it to train again")
                        bar.update(len(shard) * sum(p.stage.run_lengths))
                        continue
                    key = f"{name} program {i} shard {j}"
                    where[key] = (i, j)
                    jobs[key] = (cfg, shard, p.stage, str(p.part), str(p.checkpoint),
                                 p.digest)
            run_tasks(ray, cluster, _main_part, jobs,
                      lambda key, m: results.__setitem__(where[key], m), bar, on_poll)
            parts = []
            for i in range(len(programs)):
                m = results[(i, 0)]
                for j in range(1, len(shards)):
                    m = merge_runs(m, results[(i, j)])
                parts.append(m)
            return merge_parts(parts)

        main = (length_search(cfg, seeds, phase, progress=progress) if search
                else phase("main", coarse))
    finally:
        bar.close()
    return pre_metrics, main, lambda: clear_study(out, cfg, seeds, n_shards)

