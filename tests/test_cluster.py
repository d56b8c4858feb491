"""Sweeps and studies through Ray (``--ray``; jcount/cluster/), on a local cluster of 2
worker CPUs: the same outputs as in one process, bit for bit, also when a worker is
killed mid-task; and a clear error where Ray is absent."""
import os
import signal
import sys

import numpy as np
import pytest

from jcount import JcountError, cli, sweep
from jcount.cluster import Cluster, shards_of
from jcount.studies import run

from helpers import searching, tiny, write as _write

# the slow tier (an integration module): `pytest -m "not slow"` leaves it out
pytestmark = pytest.mark.slow

# Two groups (filter counts) of gesture pre-training only, long enough (20 chunks) for a
# worker to be killed mid-task (tests/test_sweep.py's count of compiles empties the
# program caches first, so this module's programs, in whichever order, do not touch it).
SWEEP = """
base = 2
scale = "quick"
seeds = [1]
score = "pointing"
stages = "gesture_pretraining"

[overrides]
network.hidden3 = 7
network.hidden4 = 5
eval_every = 2
train_batches = 6
test_batches = 2
gesture_pretraining.iterations = 40

[axes]
network.filters = [2, 3]
gesture_pretraining.eta_gest = [0.004, 0.008]
"""

ray = pytest.importorskip("ray")
LOCAL = Cluster(local_cpus=2)


@pytest.fixture(scope="module")
def cluster(cache):
    """A local Ray cluster of 2 CPUs (one task each), its workers seeing the module's
    cache."""
    from jcount import cluster as cluster_mod
    cluster_mod.connect(LOCAL)
    yield LOCAL
    ray.shutdown()


def _npz(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _same_arrays(a: dict, b: dict):
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def in_process(cache, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("local")
    path = _write(tmp, SWEEP)
    sweep.run_sweep(path, tmp / "out", progress=False)
    return path, tmp / "out"


def _same_sweep(a, b):
    assert (a / "points.csv").read_text() == (b / "points.csv").read_text()
    for g in ("g0.npz", "g1.npz"):
        _same_arrays(_npz(a / "groups" / g), _npz(b / "groups" / g))


def test_a_sweep_through_ray_equals_it_in_process(cluster, in_process, tmp_path):
    """Each group a task; group 0's worker is killed (SIGKILL, from here) once it has
    written its first checkpoint, and Ray runs the task again, which resumes from it;
    group 1 runs undisturbed. Both end as in one process, bit for bit."""
    path, local = in_process
    killed = {}

    def kill_group_0(pids, done):
        ckpt = tmp_path / "ray" / "groups" / "g0.checkpoint.npz"
        if "group 0" in pids and not killed and ckpt.exists():
            killed["group 0"] = pids["group 0"]
            os.kill(pids["group 0"], signal.SIGKILL)

    summary = sweep.run_sweep(path, tmp_path / "ray", progress=False, cluster=cluster,
                              on_poll=kill_group_0)
    assert killed and summary["ray"] and summary["groups_run_now"] == 2
    _same_sweep(tmp_path / "ray", local)
    assert not list((tmp_path / "ray" / "groups").glob("*.checkpoint.npz"))


def test_a_study_in_shards_equals_the_one_process_study(cluster, cache, tmp_path):
    """Study 3's length search in programs (one length each), keeping the chosen
    length's curves alone: 2 shards x (2 programs, then the chosen length again), the
    pre-training in 2 shards too; the seeds and runs put back in one order. (Two seeds,
    so that each worker's program is a shape the one process also compiles.)"""
    cfg = tiny()
    cfg = searching(cfg, per_program=1, curves="chosen")
    os.environ["JCOUNT_CACHE"] = str(tmp_path / "one")  # this process's cache, not the
    try:                                                  # workers': both pre-train
        one = run.run_study(cfg, [0, 1], tmp_path / "one", progress=False)
    finally:
        os.environ["JCOUNT_CACHE"] = str(cache)
    two = run.run_study(cfg, [0, 1], tmp_path / "ray", progress=False, cluster=cluster)
    _same_arrays(_npz(tmp_path / "ray" / "metrics.npz"), _npz(tmp_path / "one" / "metrics.npz"))
    for k in ("final_number_accuracy", "statistics", "length"):
        assert two[k] == one[k]
    assert not list((cache / "runs").rglob("*.npz"))                 # parts cleared


def test_a_local_clusters_workers_are_not_niced(cluster):
    """Ray starts its workers at niceness 15: beside any other work on the machine they
    would all but stop. A local cluster's are at the driver's."""
    def niceness():
        return os.nice(0)
    assert ray.get(ray.remote(num_cpus=0)(niceness).remote()) == os.nice(0)


def test_shards_cover_the_seeds_in_order():
    assert shards_of(range(5), 2) == [[0, 1], [2, 3, 4]]
    assert sum(shards_of(range(30), 4), []) == list(range(30))
    assert shards_of([3, 4], 8) == [[3], [4]]


def test_without_ray_the_flag_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)          # import ray -> ImportError
    path = _write(tmp_path, SWEEP)
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "o"), "--ray"]) == 2
    assert "pip install -e '.[ray]'" in capsys.readouterr().err
    assert cli.main(["study", "2", "--ray", "--out", str(tmp_path / "s")]) == 2
    assert "--ray needs Ray" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() and not (tmp_path / "s").exists()
    with pytest.raises(JcountError, match="optional extra"):
        sweep.run_sweep(path, tmp_path / "o", progress=False, cluster=LOCAL)


def test_the_ray_flag_reads_as_a_cluster():
    parse = lambda *argv: cli._cluster(cli.make_parser().parse_args(list(argv)))
    assert parse("study", "2") is None
    assert parse("study", "2", "--ray") == Cluster(None, 1)
    assert parse("sweep", "f.toml", "--out", "o", "--ray", "head:6379",
                 "--task-cpus", "16") == Cluster("head:6379", 16)


@pytest.mark.parametrize("argv, env, named", [
    (["--ray", "127.0.0.1:1"], {}, "--ray 127.0.0.1:1"),
    (["--ray", "auto"], {"RAY_ADDRESS": "127.0.0.1:1"}, "$RAY_ADDRESS=127.0.0.1:1"),
])
def test_a_dead_address_is_refused_at_once_writing_nothing(tmp_path, argv, env, named):
    """In a process of its own, as from the command line (this one may hold a connection
    to the tests' cluster already, which ``connect`` reuses)."""
    import subprocess
    import time
    path = _write(tmp_path, SWEEP)
    for cmd in (["sweep", str(path), "--out", str(tmp_path / "o")],
                ["study", "2", "--out", str(tmp_path / "s")]):
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "jcount.cli", *cmd, *argv],
                              capture_output=True, text=True, cwd=tmp_path,
                              env={**os.environ, **env,
                                   "PYTHONPATH": os.pathsep.join(sys.path)})
        assert time.perf_counter() - start < 5 + 10      # the refusal, and Python's start
        assert done.returncode == 2, done.stderr
        assert named in done.stderr and "no Ray cluster answers" in done.stderr
    assert not (tmp_path / "o").exists() and not (tmp_path / "s").exists()


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs /proc (Linux)")
def test_a_killed_drivers_local_cluster_ends_with_it(tmp_path):
    """Ray's agents outlive a driver killed with SIGKILL (and ignore SIGTERM); the
    watchdog started beside a local cluster kills every process the cluster started."""
    import subprocess
    import time
    from jcount.cluster import reaper
    code = ("import time\nfrom jcount import cluster\n"
            "cluster.connect(cluster.Cluster(None, 1))\nprint('up', flush=True)\n"
            "time.sleep(600)")
    driver = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              text=True, cwd=tmp_path,
                              env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert driver.stdout.readline().strip() == "up"
    started = {p: reaper.proc_stat(p)[19] for p in reaper.descendants(driver.pid)}
    assert any("raylet" in open(f"/proc/{p}/cmdline").read() for p in started)
    driver.kill()
    driver.wait()
    alive = lambda: [p for p, t in started.items()
                     if (s := reaper.proc_stat(p)) is not None and s[19] == t
                     and s[0] != "Z"]
    deadline = time.time() + 30
    while alive() and time.time() < deadline:
        time.sleep(0.5)
    assert alive() == []


def test_a_retried_task_is_not_counted_twice():
    """Each try of a task counts on its own; the task counts as its furthest try."""
    from jcount.cluster import _progress_actor

    class FakeRay:                  # ray.remote(...)(cls).remote() -> an instance
        def remote(self, **_):
            return lambda cls: type("Remote", (), {"remote": staticmethod(cls)})

    p = _progress_actor(FakeRay())
    p.add("group 0", 101, 50)
    p.add("group 0", 101, 50)           # killed here, after 100
    p.add("group 0", 202, 50)           # its retry, resumed from a checkpoint at 50
    assert p.poll()[0] == 100
    p.add("group 0", 202, 100)
    p.add("group 1", 303, 20)
    assert p.poll()[0] == 150 + 20
