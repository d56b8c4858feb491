"""``jcount scene``: the sheet, and clear errors with no partial file on bad input."""
import os
import subprocess
import sys

import pytest

from jcount import cli, studies


def test_scene_writes_png(tmp_path):
    out = tmp_path / "sub" / "sheet.png"
    assert cli.main(["scene", "--out", str(out), "--seed", "3"]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert os.listdir(out.parent) == ["sheet.png"]  # no temporary file left behind


def test_unwritable_out_is_a_clear_error_and_writes_nothing(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert cli.main(["scene", "--out", str(blocker / "scene.png")]) == 2
    err = capsys.readouterr().err
    assert "--out path" in err and "not writable" in err and str(blocker) in err
    assert blocker.read_text() == "not a folder"
    assert cli.main(["scene", "--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["a_file"]


def test_failed_render_keeps_the_old_file(tmp_path, monkeypatch):
    out = tmp_path / "scene.png"
    out.write_bytes(b"old results")
    from jcount.scene import sheet

    def boom(seed):
        raise RuntimeError("render failed")
    monkeypatch.setattr(sheet, "sheet_images", boom)
    with pytest.raises(RuntimeError):
        sheet.write_sheet(out)
    assert out.read_bytes() == b"old results"
    assert os.listdir(tmp_path) == ["scene.png"]


def test_bad_seed_is_rejected_by_the_parser():
    r = subprocess.run([sys.executable, "-m", "jcount.cli", "scene", "--seed", "-1"],
                       check=False, capture_output=True, text=True)
    assert r.returncode == 2 and "--seed" in r.stderr and "must be >= 0" in r.stderr


def test_atomic_path_replaces_only_on_success(tmp_path):
    from jcount.io import atomic_path
    out = tmp_path / "metrics.txt"
    out.write_text("old")
    with pytest.raises(ValueError), atomic_path(out) as tmp:
        tmp.write_text("half written")
        raise ValueError("killed mid-write")
    assert out.read_text() == "old" and os.listdir(tmp_path) == ["metrics.txt"]
    with atomic_path(out) as tmp:
        tmp.write_text("new")
    assert out.read_text() == "new" and os.listdir(tmp_path) == ["metrics.txt"]


def test_save_npz_writes_arrays_and_makers_one_at_a_time(tmp_path):
    """``save_npz`` writes numpy and JAX arrays (sharded over the devices or not) and
    functions that make arrays, in ``np.load``'s format, deflated or not; a JAX array's
    host copy is not left on it (a checkpoint would hold one of every run's state)."""
    import jax.numpy as jnp
    import numpy as np
    from jcount.engine.devices import place_runs
    from jcount.io import host_array, load_npz, save_npz
    sharded = place_runs(jnp.arange(12.0).reshape(4, 3))
    made = []
    arrays = {"a": np.arange(5), "sharded": sharded, "scalar": jnp.float32(2.5),
              "made": lambda: made.append(1) or np.full((2, 2), 7, np.int8),
              "digest": np.str_("abc")}
    for compress in (False, True):
        save_npz(tmp_path / "x.npz", arrays, compress=compress)
        z = load_npz(tmp_path / "x.npz", "test file")
        assert list(z) == list(arrays)
        np.testing.assert_array_equal(z["a"], np.arange(5))
        np.testing.assert_array_equal(z["sharded"], np.arange(12.0).reshape(4, 3))
        assert z["sharded"].dtype == np.float32 and z["scalar"] == np.float32(2.5)
        np.testing.assert_array_equal(z["made"], np.full((2, 2), 7, np.int8))
        assert str(z["digest"]) == "abc"
    assert made == [1, 1] and os.listdir(tmp_path) == ["x.npz"]
    assert sharded._npy_value is None                 # no host copy kept on the array
    np.testing.assert_array_equal(host_array(sharded), np.asarray(sharded))


@pytest.mark.parametrize("argv, message", [
    (["study", "4"], "unknown study '4'"),
    (["study", "2", "--seeds", "0"], "--seeds: must be >= 1"),
    (["study", "2", "--scale", "huge"], "invalid choice: 'huge'"),
    (["pretrain", "--seeds", "-2"], "must be >= 0"),
])
def test_bad_run_arguments_are_rejected(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_study_refuses_to_overwrite_or_resume_nothing(tmp_path, capsys):
    """Both are caught before anything is compiled or written."""
    (tmp_path / "summary.json").write_text('{"old": "results"}')
    assert cli.main(["study", "1", "--out", str(tmp_path), "--quiet"]) == 2
    assert "already holds a complete run" in capsys.readouterr().err
    assert cli.main(["study", "1", "--out", str(tmp_path), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "complete run" in err and "choose another --out" in err and "pass --resume" not in err
    assert (tmp_path / "summary.json").read_text() == '{"old": "results"}'
    assert cli.main(["study", "1", "--out", str(tmp_path / "new"), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()


def test_study_file_and_report_errors_name_the_problem(tmp_path, capsys):
    bad = tmp_path / "mine.toml"
    bad.write_text('study = 2\n[main]\nskills = ["do_nothing", "juggling"]\niterations = 100\n'
                   'eta_num = 0.001\neta_gest = 0.002\n')
    assert cli.main(["study", str(bad), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert "unknown skill 'juggling'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert cli.main(["report", str(tmp_path)]) == 2
    assert "holds no run: config.toml is missing" in capsys.readouterr().err
    assert studies.default_out(3, "paper") == "results/study3"
    assert studies.default_out(2, "quick") == "results/study2-quick"
    assert studies.default_out("sweeps/mine.toml", "quick") == "results/mine-quick"


def test_sweep_errors_before_compiling(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('base = 2\n[axes]\nnetwork.hidden3 = []\n')
    assert cli.main(["sweep", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "network.hidden3 is empty" in err and str(bad) in err
    assert cli.main(["sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["bad.toml"]


def test_first_seed_sets_the_seeds_and_the_rerun_command(tmp_path, monkeypatch):
    """--first-seed K --seeds N runs seeds K..K+N-1; the study file and first seed are
    what a report's rerun command names."""
    from jcount import studies
    from jcount.findings import analysis, report
    from jcount.studies import run
    seen = {}

    def fake(cfg, seeds, out, **kw):
        seen.update(seeds=list(seeds), source=kw["source"])
        raise SystemExit(0)
    monkeypatch.setattr(run, "run_study", fake)
    with pytest.raises(SystemExit):
        cli.main(["study", "jcount/studies/study2_bright.toml", "--seeds", "2",
                  "--first-seed", "30", "--out", str(tmp_path / "x"), "--quiet"])
    assert seen == {"seeds": [30, 31], "source": "jcount/studies/study2_bright.toml"}
    r = analysis.Run(tmp_path, studies.study_config(2), [30, 31], {},
                     {"seed_list": [30, 31], "source": "jcount/studies/study2_bright.toml"})
    assert report.rerun_command(r, 2) == ("jcount study jcount/studies/study2_bright.toml "
                                          "--seeds 2 --first-seed 30 --scale paper")
    r = analysis.Run(tmp_path, studies.study_config(2), [0], {}, {"seed_list": [0]})
    assert report.rerun_command(r, 1) == "jcount study 2 --seeds 1 --scale paper"


NOWHERE = "/proc/jcount-nowhere/out"       # /proc refuses new files, even to root


@pytest.mark.parametrize("argv", [
    ["pretrain", "--out", NOWHERE],
    ["study", "2", "--out", NOWHERE],
    ["paper", "--out", NOWHERE],
    ["report", NOWHERE],
    ["beyond", "results/study2", "--out", NOWHERE],
    ["show", "results/study2", "--out", NOWHERE],
    ["robustness", "results/study2", "results/study2-seeds30", "--out", NOWHERE],
    ["sweep", "sweeps/quick.toml", "--out", NOWHERE],
    ["bench", "--out", NOWHERE],
    ["scene", "--out", NOWHERE + ".png"],
])
def test_every_out_is_checked_writable_before_any_work(argv, capsys):
    import time
    start = time.perf_counter()
    assert cli.main(argv) == 2
    assert time.perf_counter() - start < 5
    err = capsys.readouterr().err
    assert "not writable" in err and "/proc" in err


@pytest.mark.parametrize("line, message", [
    ("extends = 2.7", "extends: unknown study 2.7"),
    ("extends = true", "extends: unknown study True"),
    ('extends = "mine.toml"', "extends: unknown study 'mine.toml'"),
])
def test_extends_takes_a_study_number_only(tmp_path, capsys, line, message):
    path = tmp_path / "mine.toml"
    path.write_text(line + "\n")
    assert cli.main(["study", str(path), "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", ["2.5", "true", '"2"'])
def test_a_study_number_is_an_integer(tmp_path, capsys, value):
    path = tmp_path / "mine.toml"
    path.write_text(f"study = {value}\n[main]\nskills = [\"pointing\"]\niterations = 100\n"
                    f"eta_num = 0.001\neta_gest = 0.002\n")
    assert cli.main(["study", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "study: unknown study" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, quick_main", [
    ("[main]\niterations = 150\n", 150),                     # its own value wins
    ("[main]\neta_num = 0.002\n", 800),                      # unset: the inherited quick
    ("[main]\niterations = 150\n[quick]\nmain = 100\n", 100), # its own quick wins
])
def test_a_study_files_own_values_win_over_the_inherited_quick(tmp_path, text, quick_main):
    from jcount import studies
    path = tmp_path / "mine.toml"
    path.write_text("extends = 2\n" + text)
    assert studies.study_config(str(path), "quick").main.iterations == quick_main
    paper = studies.study_config(str(path), "paper").main.iterations
    assert paper == (150 if "iterations" in text else 2000)
    assert studies.study_config(str(path), "quick").pretraining[0].iterations == 800


def test_extends_of_no_study_names_no_file():
    from jcount import JcountError, studies
    with pytest.raises(JcountError) as e:
        studies.check_study(7, "mine.toml: extends")
    assert str(e.value).endswith("known: 1, 2, 3")
    with pytest.raises(JcountError, match=r"\(or a study \.toml file\)"):
        studies.check_study("7")


def test_a_study_file_sets_a_pretraining_stages_fields(tmp_path):
    from jcount import JcountError, studies
    path = tmp_path / "mine.toml"
    path.write_text("extends = 2\n[pretraining.recitation_pretraining]\nshared_warmup = 50\n")
    for scale in ("paper", "quick"):
        cfg = studies.study_config(str(path), scale)
        assert [s.shared_warmup for s in cfg.pretraining] == [0, 50]
        assert cfg.pretraining_key() != studies.study_config(2, scale).pretraining_key()
    path.write_text("extends = 2\n[pretraining.recitation]\nshared_warmup = 50\n")
    with pytest.raises(JcountError, match=r"\[pretraining.recitation\]: no such pre-training "
                                          r"stage; known: gesture_pretraining"):
        studies.study_config(str(path))
    path.write_text("extends = 2\n[pretraining.recitation_pretraining]\nwarmup = 50\n")
    with pytest.raises(JcountError, match=r"unknown field\(s\) \['warmup'\]"):
        studies.study_config(str(path))
