"""What a new user hits first: the README's commands on a pristine clone, and bad input
that must be refused (exit 2) or worded honestly, with nothing written or lost."""
import io
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jcount import JcountError, cli, studies, sweep
from jcount.engine import training
from jcount.findings import analysis, report
from jcount.io import atomic_path, load_npz
from jcount.studies import run
from jcount.sweep import spec as sweep_spec

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    """The indented set-up commands of the README's "Set up on a fresh machine"."""
    text = (ROOT / "README.md").read_text()
    part = text.split("## Set up on a fresh machine", 1)[1].split("\n## ", 1)[0]
    return [line.strip() for line in part.splitlines() if line.startswith("    ")]


def test_readme_has_the_two_commands_and_ci_runs_both_in_order():
    main, tests = _readme_commands()
    assert main.startswith("pip install -e . && jcount ")
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines()
          if line.startswith("pip ")]
    assert ci == [main, tests]


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(),
                    reason="needs the git repository")
def test_main_command_on_a_pristine_clone_writes_nowhere_committed(tmp_path):
    main, _ = _readme_commands()
    argv = shlex.split(main.split("&&", 1)[1])
    assert argv[0] == "jcount"
    args = cli.make_parser().parse_args(argv[1:])       # its arguments parse
    out = args.out or studies.default_out(args.study, args.scale)
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    listed = subprocess.run(["git", "-C", str(clone), "ls-files", "--", out],
                            capture_output=True, text=True, check=True).stdout
    assert listed == "", f"{out} is committed: {listed}"
    assert not (clone / out).exists()
    ignored = subprocess.run(["git", "-C", str(clone), "check-ignore", "-q", f"{out}/x"])
    assert ignored.returncode == 0, f"{out} is not ignored by git: a run could be committed"
    # the study's own check before any compile accepts the folder
    cfg = studies.study_config(args.study, args.scale)
    run.check_out_dir(clone / out, cfg, list(range(args.seeds)), resume=False)


def test_quick_scale_never_hides_an_invalid_value(tmp_path, capsys):
    mine = tmp_path / "mine.toml"
    text = (ROOT / "jcount" / "studies" / "study2.toml").read_text()
    mine.write_text(text.replace("iterations = 2000", "iterations = 0"))
    assert cli.main(["study", str(mine), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "mine.toml" in err and "main (main).iterations" in err and "got 0" in err
    assert not (tmp_path / "out").exists()
    with pytest.raises(JcountError, match="iterations"):
        studies.study_config(mine, "paper")


def test_quick_scale_says_what_it_changes(tmp_path):
    assert studies.scale_changes(2, "quick") == [
        "gesture_pretraining.iterations 2000 -> 800",
        "recitation_pretraining.iterations 1000 -> 400",
        "main.iterations 2000 -> 800", "test_batches 50 -> 20"]
    assert studies.scale_changes(3, "quick")[2:5] == [
        "main.iterations 2000 -> 800",
        "main.search.lengths [250, 500, 750, 1000, 1250, 1500, 1750, 2000] -> [200, 400, 600, 800]",
        "main.search.refine 50 -> 100"]
    assert studies.scale_changes(2, "paper") == []
    # a file without a [quick] table keeps its own length at the quick scale
    mine = tmp_path / "mine.toml"
    mine.write_text('study = 1\n[main]\nskills = ["do_nothing", "count_point"]\n'
                    'iterations = 300\neta_num = 0.001\neta_gest = 0.002\n')
    assert studies.study_config(mine, "quick").main.iterations == 300
    assert "main.iterations" not in " ".join(studies.scale_changes(mine, "quick"))


def _copy_run(tmp_path) -> Path:
    out = tmp_path / "run"
    out.mkdir()
    for name in ("config.toml", "metrics.npz"):
        shutil.copy(ROOT / "results" / "study1" / name, out / name)
    return out


def test_report_of_a_corrupt_summary_or_metrics_is_a_clear_error(tmp_path, capsys):
    out = _copy_run(tmp_path)
    (out / "summary.json").write_text('{"study": 1, "seeds": ')
    assert cli.main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "summary file" in err and "summary.json is not valid JSON" in err
    assert "Traceback" not in err
    assert (out / "summary.json").read_text() == '{"study": 1, "seeds": '
    data = (out / "metrics.npz").read_bytes()
    (out / "metrics.npz").write_bytes(data[: len(data) // 2])
    assert cli.main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "metrics file" in err and "cut short" in err and "rerun" in err
    assert "delete it to start over" not in err
    assert sorted(os.listdir(out)) == ["config.toml", "metrics.npz", "summary.json"]


def test_a_garbage_npz_does_not_quote_numpys_unsafe_advice(tmp_path):
    pickled = tmp_path / "objects.npz"
    np.savez(pickled, a=np.array([{"x": 1}], dtype=object))
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x93NUMPY garbage")
    for path in (pickled, garbage):
        with pytest.raises(JcountError) as e:
            load_npz(path, "checkpoint")
        text = str(e.value)
        assert "checkpoint" in text and "delete it to start over" in text
        assert "pickle" not in text.lower() and "unsafe" not in text.lower()


def _sweep_file(tmp_path, axes: str) -> Path:
    path = tmp_path / "big.toml"
    path.write_text(f'base = 2\nseeds = 2\nstages = "recitation_pretraining"\n[axes]\n{axes}')
    return path


def test_a_huge_grid_is_refused_before_its_points_are_built(tmp_path, monkeypatch, capsys):
    build = sweep_spec._build

    def base_only(where, d):
        assert "[overrides]" in where, "a point was built"
        return build(where, d)
    monkeypatch.setattr(sweep_spec, "_build", base_only)
    values = lambda n, scale: "[" + ", ".join(f"{scale * (i + 1):.6g}" for i in range(n)) + "]"
    # 10^6 points: over the cap
    path = _sweep_file(tmp_path, f"gesture_pretraining.eta_gest = {values(100, 1e-4)}\n"
                                 f"network.hidden3 = {list(range(10, 110))}\n"
                                 f"network.filters = {list(range(1, 101))}\n")
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "1,000,000 points (100 x 100 x 100)" in err and "more than 10,000" in err
    # 10^4 points that all share one program: over the memory there is
    path = _sweep_file(tmp_path, f"gesture_pretraining.eta_gest = {values(100, 1e-4)}\n"
                                 f"recitation_pretraining.eta_num = {values(100, 1e-4)}\n")
    with pytest.raises(JcountError, match="10,000 points share one program"):
        sweep.load_sweep(path, memory_limit=4 << 30)
    assert sorted(os.listdir(tmp_path)) == ["big.toml"]


def test_resumed_progress_bar_rates_only_the_new_iterations():
    bar = training._progress(1000, "main", True, initial=600)
    bar.fp = io.StringIO()
    time.sleep(0.05)
    bar.update(1)
    d = bar.format_dict
    assert d["n"] == 601
    assert d["rate"] is None or d["rate"] < 100      # 1 iteration in >= 0.05 s, not 601
    bar.close()


def test_degenerate_statistics_are_worded_for_what_they_are():
    same = [0.5] * 30
    t = analysis.t_test(same, same)                      # no variance, equal means
    assert np.isnan(t["p"]) and report._not_significant(t["p"])
    assert "undefined" in report._fmt_t(t) and "n/a" not in report._fmt_t(t)
    f = analysis.anova({"a": [0.1] * 30, "b": [0.2] * 30, "c": [0.3] * 30})
    text = report.fmt_stat("F(2, 87)", f["F"], f["p"], f["df"][1])
    assert np.isinf(f["F"]) and "inf" in text and "no variance" in text and "p <" not in text
    one = analysis.anova({"a": [0.1], "b": [0.2], "c": [0.3]})
    assert "one seed per group" in report.fmt_stat("F(2, 0)", one["F"], one["p"], 0)


def test_results_get_the_users_umask(tmp_path):
    old = os.umask(0o027)
    try:
        with atomic_path(tmp_path / "a.txt") as tmp:
            tmp.write_text("x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o640


def test_import_changes_no_process_setting():
    """`import jcount` (and its modules) leaves XLA_FLAGS and JAX's device count alone;
    `jcount.configure()` sets them, and says so."""
    code = ("import os, jax\n"
            "import jcount, jcount.studies.run, jcount.sweep, jcount.cli\n"
            "assert 'XLA_FLAGS' not in os.environ, os.environ.get('XLA_FLAGS')\n"
            "assert jax.config.jax_num_cpu_devices == -1\n"
            "done = jcount.configure(devices=3)\n"
            "assert done['devices'] == 3 and done['threefry_unrolled']\n"
            "assert 'xla_cpu_multi_thread_eigen=false' in os.environ['XLA_FLAGS']\n"
            "assert len(jax.devices()) == 3\n"
            "import warnings\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    jcount.configure(devices=3)\n"
            "    assert not w\n"
            "    jcount.configure(devices=2)\n"
            "    assert 'already running with 3 device(s)' in str(w[-1].message)\n")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JCOUNT_DEVICES")}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)


def _hold(lock_file) -> subprocess.Popen:
    """Another process that holds ``lock_file`` until killed."""
    code = ("import sys, time; from jcount.io import exclusive\n"
            "with exclusive(sys.argv[1], 'x'):\n    print('held', flush=True); time.sleep(600)")
    p = subprocess.Popen([sys.executable, "-c", code, str(lock_file)], stdout=subprocess.PIPE,
                         text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_run_folder_has_one_writer_and_a_killed_ones_lock_is_stale(tmp_path, capsys):
    from jcount.io import exclusive
    out = tmp_path / "run"
    out.mkdir()
    holder = _hold(out)
    try:
        for argv in (["study", "2", "--out", str(out), "--quiet"],
                     ["study", "1", "--out", str(out), "--resume", "--quiet"]):
            (out / "config.toml").write_text("")           # its writer's, no checkpoint yet
            start = time.perf_counter()
            code = cli.main(argv)
            assert time.perf_counter() - start < 5
            err = capsys.readouterr().err
            if "--resume" not in argv:
                assert code == 2 and f"in use by process {holder.pid}" in err
            assert (out / "config.toml").read_text() == ""    # nothing replaced
        (out / "config.toml").unlink()
    finally:
        holder.kill()
        holder.wait()
    assert os.listdir(out) == []                              # the lock wrote nothing
    with exclusive(out, "the run"):                           # a killed holder's: free
        pass


def test_the_cache_trains_a_seed_set_in_one_process(tmp_path, monkeypatch):
    from jcount.engine import cache
    monkeypatch.setenv("JCOUNT_CACHE", str(tmp_path))
    cfg = studies.pretraining_config("quick")
    lock = (cache.seed_file(cfg, 0).parent
            / f"checkpoint-{cache.digest_of(cfg.pretraining_key(), [0, 1])}.lock")
    holder = _hold(lock)
    try:
        with pytest.raises(JcountError, match=f"pre-training of seeds 0-1 .* process "
                                              f"{holder.pid}"):
            cache.pretrain(cfg, [0, 1], progress=False)
        # a study refused so leaves its new folder as it found it (no lone config.toml)
        out = tmp_path / "study"
        study_cfg = studies.study_config(2, "quick")
        with pytest.raises(JcountError, match=f"process {holder.pid}"):
            run.run_study(study_cfg, [0, 1], out, progress=False)
        assert not out.exists()
        out.mkdir()
        (out / "notes.txt").write_text("mine")
        with pytest.raises(JcountError, match=f"process {holder.pid}"):
            run.run_study(study_cfg, [0, 1], out, progress=False)
        assert os.listdir(out) == ["notes.txt"]
    finally:
        holder.kill()
        holder.wait()


def test_report_of_a_run_in_progress_says_so(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    shutil.copy(ROOT / "results" / "study2" / "config.toml", out / "config.toml")
    holder = _hold(out)
    try:
        assert cli.main(["report", str(out)]) == 2
        err = capsys.readouterr().err
        assert "holds a run in progress" in err and f"process {holder.pid}" in err
    finally:
        holder.kill()
        holder.wait()
    assert cli.main(["report", str(out)]) == 2
    assert "did not finish (metrics.npz is missing)" in capsys.readouterr().err


def test_report_refuses_a_folder_whose_files_are_of_two_runs(tmp_path, capsys):
    run_dir = tmp_path / "mixed"
    shutil.copytree(ROOT / "results" / "study1", run_dir)
    shutil.copy(ROOT / "results" / "study2" / "config.toml", run_dir / "config.toml")
    assert cli.main(["report", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert "not of one run" in err


@pytest.mark.parametrize("argv", [["study", "2", "--seeds", "100000"],
                                  ["paper", "--seeds", "100000"]])
def test_too_many_seeds_are_refused_before_anything_is_written(tmp_path, capsys, argv):
    start = time.perf_counter()
    assert cli.main(argv + ["--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert time.perf_counter() - start < 5
    err = capsys.readouterr().err
    assert "100000 seeds" in err and "GB" in err and "--seeds" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name, what", [("config.toml", "the run's config"),
                                        ("metrics.npz", "the run's metrics")])
def test_a_full_disk_is_one_line_naming_the_file(tmp_path, monkeypatch, name, what):
    """A write the disk refuses (ENOSPC while writing, or on making the temporary file)
    is a JcountError naming the file, what it is and --resume; what was there before
    stays, and no temporary file is left."""
    import errno
    from jcount import JcountError, io
    path = tmp_path / name
    path.write_text("before")

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")
    with pytest.raises(JcountError) as e:
        with io.atomic_path(path) as tmp:
            tmp.write_text("half")
            full()
    message = str(e.value)
    assert "\n" not in message and str(path) in message and what in message
    assert "--resume" in message and "No space left on device" in message
    assert path.read_text() == "before" and sorted(tmp_path.iterdir()) == [path]
    monkeypatch.setattr(io.tempfile, "mkstemp", full)
    with pytest.raises(JcountError, match="the disk is full"):
        io.save_npz(tmp_path / "final" / "abc" / "seed-0.npz", {"a": np.zeros(2)})
    # any other error is not called a full disk
    monkeypatch.undo()
    with pytest.raises(PermissionError):
        with io.atomic_path(path):
            raise PermissionError(errno.EACCES, "Permission denied")


@pytest.mark.parametrize("case", ["study1 config", "shorter main", "digest"])
def test_report_refuses_metrics_of_another_config_without_a_summary(tmp_path, capsys, case):
    """No summary.json to compare: the metrics themselves say what made them (their
    digest where they carry one; every file's evaluation points and sub-batches)."""
    import dataclasses
    from jcount.runfolder import files
    run_dir = tmp_path / "mixed"
    shutil.copytree(ROOT / "results" / "study2", run_dir)
    (run_dir / "summary.json").unlink()
    cfg, seeds = files.read_run_config(run_dir / "config.toml")
    z = dict(np.load(run_dir / "metrics.npz"))
    if case != "digest":          # a metrics file from before the digest: its shapes tell
        z.pop("config_digest", None)
        np.savez(run_dir / "metrics.npz", **z)
    if case == "study1 config":
        other = dataclasses.replace(cfg, main=studies.study_config(1, "paper").main)
        want = "trains 6 sub-batches in main, config.toml 4"
    elif case == "shorter main":
        other = dataclasses.replace(cfg, main=dataclasses.replace(cfg.main, iterations=200))
        want = "41 evaluations of main, config.toml's 200 iterations every 50 make 5"
    else:
        other = cfg
        z["config_digest"] = np.array("0123456789abcdef")
        np.savez(run_dir / "metrics.npz", **z)
        want = "metrics.npz is of config 0123456789abcdef"
    (run_dir / "config.toml").write_text(files.run_config_toml(other, seeds))
    assert cli.main(["report", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert "not of one run" in err and want in err
