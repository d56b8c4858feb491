"""The run: seeds in one program, resume after a kill, determinism, the pre-training cache,
the Study 3 schedule, outputs and clear errors. One tiny config shared by all tests, so
each program compiles once."""
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcount import JcountError, reference, studies
from jcount.engine import checkpoints, data, programs, training
from jcount.engine import cache as cache_mod
from jcount.studies import run, search

from helpers import searching, tiny

# the slow tier (an integration module): `pytest -m "not slow"` leaves it out
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(cache, tmp_path_factory):
    """An uninterrupted tiny Study 3 of seeds 0 and 1, lengths 2 and 4: runs (seed, L)
    = (0, 2), (0, 4), (1, 2), (1, 4)."""
    out = tmp_path_factory.mktemp("uninterrupted")
    summary = run.run_study(tiny(), [0, 1], out, progress=False)
    return out, summary


def _metrics(path):
    with np.load(path / "metrics.npz") as z:
        return {k: z[k] for k in z.files}


def test_study_writes_its_files_and_summary(study):
    out, summary = study
    assert sorted(os.listdir(out)) == ["config.toml", "metrics.npz", "summary.json"]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == summary
    for key in ("study", "seeds", "scale", "iterations", "count_point", "count_nopoint",
                "puppet"):
        assert key in summary
    assert summary["study"] == 3 and summary["seeds"] == 2 and summary["iterations"] == 4
    assert summary["peak_rss_gb"] > 0 and summary["devices"] == len(jax.devices())
    m = _metrics(out)
    acc = m["main/accuracy"]                       # [run, point, set, skill, n, metric]
    assert acc.shape == (4, 3, 3, 6, 10, 5)
    assert m["main/iterations"].tolist() == [0, 2, 4]
    assert m["main/lengths"].tolist() == [2, 4, 2, 4]
    short, long = [0, 2], [1, 3]
    # Study 3 evaluates close and far at every point of each run up to its own length
    assert not np.isnan(acc[long]).any() and not np.isnan(acc[short, :2]).any()
    assert np.isnan(acc[short, 2]).all()
    pre = m["gesture_pretraining/accuracy"]
    assert pre.shape[0] == 2 and not np.isnan(pre[:, :, 0]).any()
    assert np.isnan(pre[:, :-1, 1:]).all() and not np.isnan(pre[:, -1, 1:]).any()
    # the summary is at the chosen length, at its own end
    L = summary["length"]
    assert L in (2, 4) and summary["statistics"]["chosen_length"] == L
    runs = short if L == 2 else long
    mean = float(np.mean(acc[runs, L // 2, 0, 3, :, 0]))
    assert summary["count_point"] == pytest.approx(mean, abs=1e-4)
    st = summary["statistics"]
    assert st["anova"]["df"] == [2, 3] and set(st["tukey"]) == {
        "count_point-count_nopoint", "count_point-puppet", "count_nopoint-puppet"}
    assert st["children"]["puppet"]["df"] == 20
    # a run past its length is frozen: no loss, no skills drawn
    loss = m["main/loss"]
    assert loss.shape == (4, 4, 2) and np.isfinite(loss[:, :2]).all()
    assert np.isnan(loss[short, 2:]).all() and np.isfinite(loss[long]).all()
    assert (m["main/skills"][short, 2:] == -1).all()
    # the memory model counts one run's metrics as the file holds them, every stage's
    from jcount.engine import memory
    cfg = tiny()
    for s in cfg.stages:
        held = sum(m[f"{s.name}/{k}"].nbytes // m[f"{s.name}/{k}"].shape[0]
                   for k in ("accuracy", "loss", "skills", "lengths"))
        assert memory.run_metrics_bytes(cfg, s) == held, s.name


def test_a_length_in_the_search_equals_that_length_alone(study, tmp_path):
    """The runs of L = 2 inside the search are the Study 3 of length 2, run alone: the
    schedule of each length spans that length."""
    out, _ = study
    run.run_study(tiny(lengths=(), main=2), [0, 1], tmp_path, progress=False)
    search, alone = _metrics(out), _metrics(tmp_path)
    short = [0, 2]
    np.testing.assert_array_equal(search["main/accuracy"][short, :2], alone["main/accuracy"])
    np.testing.assert_array_equal(search["main/skills"][short, :2], alone["main/skills"])
    np.testing.assert_allclose(search["main/loss"][short, :2], alone["main/loss"], rtol=1e-6)


def test_seed_in_a_batch_equals_seed_alone(study, cache, tmp_path):
    out, _ = study
    alone = run.run_study(tiny(), [1], tmp_path / "alone", progress=False)
    both, one = _metrics(out), _metrics(tmp_path / "alone")
    np.testing.assert_array_equal(both["recitation_pretraining/accuracy"][1],
                                  one["recitation_pretraining/accuracy"][0])
    for key in ("main/accuracy", "main/skills"):             # runs (1, 2) and (1, 4)
        np.testing.assert_array_equal(both[key][[2, 3]], one[key], err_msg=key)
    np.testing.assert_allclose(both["main/loss"][[2, 3]], one["main/loss"], rtol=1e-5)
    assert alone["seed_list"] == [1]


def test_resume_after_a_kill_equals_uninterrupted(study, tmp_path):
    out, summary = study
    cfg = tiny()
    with pytest.raises(training.RunInterrupted):
        run.run_study(cfg, [0, 1], tmp_path, progress=False, stop_after=1)
    assert sorted(os.listdir(tmp_path)) == ["config.toml"]  # no half-written results
    ckpt, _ = run._run_dir_checkpoint(tmp_path, cfg, [0, 1])
    assert ckpt.exists()
    with pytest.raises(JcountError, match="holds a run in progress.*pass --resume"):
        run.run_study(cfg, [0, 1], tmp_path, progress=False)
    resumed = run.run_study(cfg, [0, 1], tmp_path, resume=True, progress=False)
    a, b = _metrics(out), _metrics(tmp_path)
    assert sorted(a) == sorted(b)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    drop = lambda s: {k: v for k, v in s.items() if k not in ("wall_s", "peak_rss_gb",
                                                               "time_s")}
    assert drop(resumed) == drop(summary)
    assert not ckpt.exists()
    with pytest.raises(JcountError, match="already holds a complete run"):
        run.run_study(cfg, [0, 1], tmp_path, resume=True, progress=False)


def test_a_run_that_failed_before_training_can_be_rerun(cache, tmp_path, monkeypatch):
    """A failure before the first checkpoint leaves only config.toml: nothing trained,
    so a plain rerun may replace it (and one with another config too)."""
    def boom(*args, **kwargs):
        raise RuntimeError("out of memory while compiling")
    cfg = tiny()
    with monkeypatch.context() as m:
        m.setattr(run, "pretrain", boom)
        with pytest.raises(RuntimeError):
            run.run_study(cfg, [0, 1], tmp_path, progress=False)
    assert sorted(os.listdir(tmp_path)) == ["config.toml"]
    run.check_out_dir(tmp_path, cfg, [0, 1], resume=False)
    other = dataclasses.replace(cfg, main=dataclasses.replace(cfg.main, eta_num=0.5))
    run.check_out_dir(tmp_path, other, [0], resume=False)
    # with a checkpoint of that run, the folder holds a run in progress
    ckpt, _ = run._run_dir_checkpoint(tmp_path, cfg, [0, 1])
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    ckpt.write_bytes(b"a checkpoint")
    with pytest.raises(JcountError, match="in progress"):
        run.check_out_dir(tmp_path, cfg, [0, 1], resume=False)
    ckpt.unlink()


def test_same_seed_same_metrics_and_cache_reuse(study, monkeypatch, tmp_path):
    out, _ = study

    def no_training(*a, **k):
        raise AssertionError("pre-training should come from the cache")
    monkeypatch.setattr(cache_mod, "run_stages", no_training)
    params, metrics = cache_mod.pretrain(tiny(), [0, 1], progress=False)   # cached by `study`
    again, metrics2 = cache_mod.pretrain(tiny(), [1, 0], progress=False)   # in any order
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a[::-1], b)
    np.testing.assert_array_equal(metrics["gesture_pretraining"]["accuracy"][::-1],
                                  metrics2["gesture_pretraining"]["accuracy"])
    monkeypatch.undo()
    # A fresh run of seed 0 alone gives, bit for bit, the metrics seed 0 got in the
    # two-seed program (and the same again when repeated).
    keys = data.seed_keys([0])
    cfg = tiny()
    p0 = data.init_params(cfg, keys)
    stage = cfg.pretraining[0]
    ck = tmp_path / "ck.npz"
    _, m1 = training.run_stages(cfg, (stage,), 0, [0], p0, ckpt_path=ck, digest="d",
                                progress=False, every_s=0.0)
    assert ck.exists()
    ck.unlink()
    # the in-memory training (no checkpoint, no bar) is the same function of its inputs
    _, m2 = training.train(cfg, [0], p0, stages=(stage,))
    assert not list(tmp_path.iterdir())
    for k in m1[stage.name]:
        np.testing.assert_array_equal(m1[stage.name][k], m2[stage.name][k])
    np.testing.assert_array_equal(m1[stage.name]["accuracy"][0],
                                  _metrics(out)["gesture_pretraining/accuracy"][0])


def test_checkpoints_every_so_often(cache, tmp_path, monkeypatch):
    """A checkpoint after a chunk once ``every_s`` has passed since the last write (0:
    every chunk), from $JCOUNT_CHECKPOINT_EVERY_S by default; a bad value is named."""
    cfg = tiny()
    stage = cfg.pretraining[1]                                  # two chunks
    p0 = data.init_params(cfg, data.seed_keys([0, 1]))
    ck = tmp_path / "ck.npz"
    seen = []
    kw = dict(ckpt_path=ck, digest="d", progress=False,
              on_chunk=lambda n: (seen.append(ck.exists()), ck.unlink(missing_ok=True)))
    training.run_stages(cfg, (stage,), 1, [0, 1], p0, every_s=1e9, **kw)
    assert seen == [False, False]
    monkeypatch.setenv("JCOUNT_CHECKPOINT_EVERY_S", "0")
    training.run_stages(cfg, (stage,), 1, [0, 1], p0, **kw)
    assert seen == [False, False, True, True]
    monkeypatch.setenv("JCOUNT_CHECKPOINT_EVERY_S", "soon")
    with pytest.raises(JcountError, match=r"CHECKPOINT_EVERY_S must be seconds >= 0, got "
                                          r"'soon'"):
        training.run_stages(cfg, (stage,), 1, [0, 1], p0, **kw)


def test_vmapped_seeds_equal_mapped_seeds(cache, tmp_path):
    """The seed axis batched by jax.vmap gives what lax.map over seeds gives."""
    cfg = tiny()
    stage = cfg.pretraining[1]
    p0 = data.init_params(cfg, data.seed_keys([0, 1]))
    kw = dict(ckpt_path=tmp_path / "ck.npz", digest="d", progress=False)
    pm, mm = training.run_stages(cfg, (stage,), 1, [0, 1], p0, seed_batch=1, **kw)
    pv, mv = training.run_stages(cfg, (stage,), 1, [0, 1], p0, seed_batch=2, **kw)
    np.testing.assert_array_equal(mm[stage.name]["accuracy"], mv[stage.name]["accuracy"])
    np.testing.assert_allclose(mm[stage.name]["loss"], mv[stage.name]["loss"], rtol=1e-5)
    for a, b in zip(jax.tree.leaves(pm), jax.tree.leaves(pv)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_study3_schedule():
    sched = jnp.asarray(studies.study_config(3).main.schedule, jnp.float32)
    np.testing.assert_allclose(programs.schedule_probs(sched, 0, 1050), [0.4, 0.0, 0.6])
    np.testing.assert_allclose(programs.schedule_probs(sched, 1049, 1050), [0.81, 0.09, 0.10],
                               rtol=1e-6)
    np.testing.assert_allclose(programs.schedule_probs(sched, 1049 / 2, 1050),
                               [0.605, 0.045, 0.35], rtol=1e-6)


def test_study3_draws_counting_skills(study):
    out, _ = study
    skills = _metrics(out)["main/skills"][[1, 3]]         # [run, iteration, sub-batch]
    assert (skills[..., :3] == [0, 1, 2]).all()
    assert set(np.unique(skills[..., 3])) <= {3, 4, 5}


def test_schedule_draws_follow_the_probabilities():
    """Draws at a fixed progress follow schedule_probs (s = 0, 0.5, 1): 4000 draws each,
    every frequency within 4 standard errors."""
    sched = jnp.asarray(studies.study_config(3).main.schedule, jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(7), 4000)
    for it, length in ((0, 101), (50, 101), (100, 101)):
        draw = jax.vmap(lambda k: programs.draw_counting_skill(k, sched, it, length))(keys)
        freq = np.bincount(np.asarray(draw) - 3, minlength=3) / len(keys)
        p = np.asarray(programs.schedule_probs(sched, it, length))
        se = np.sqrt(p * (1 - p) / len(keys))
        assert np.all(np.abs(freq - p) <= 4 * se + 1e-9), (it, freq, p)


def test_resume_errors_name_the_problem(study, tmp_path):
    cfg = tiny()
    with pytest.raises(JcountError, match="nothing to resume"):
        run.run_study(cfg, [0], tmp_path / "none", resume=True, progress=False)
    # a mismatched config
    with pytest.raises(training.RunInterrupted):
        run.run_study(cfg, [0, 1], tmp_path / "r", progress=False, stop_after=1)
    other = dataclasses.replace(cfg, main=dataclasses.replace(cfg.main, eta_num=0.5))
    with pytest.raises(JcountError, match="different run.*main"):
        run.run_study(other, [0, 1], tmp_path / "r", resume=True, progress=False)
    with pytest.raises(JcountError, match="different run.*seeds"):
        run.run_study(cfg, [0, 1, 2], tmp_path / "r", resume=True, progress=False)
    # a corrupt checkpoint
    ckpt, _ = run._run_dir_checkpoint(tmp_path / "r", cfg, [0, 1])
    ckpt.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(JcountError, match="checkpoint .* corrupt"):
        run.run_study(cfg, [0, 1], tmp_path / "r", resume=True, progress=False)
    assert sorted(os.listdir(tmp_path / "r")) == ["config.toml"]
    # a checkpoint of another run
    params = data.init_params(cfg, data.seed_keys([0, 1]))
    checkpoints.write_checkpoint(ckpt, "someone-else", [0, 1],
                                 checkpoints.Checkpoint(0, 1, params, {}))
    with pytest.raises(JcountError, match="another config"):
        run.run_study(cfg, [0, 1], tmp_path / "r", resume=True, progress=False)


def test_bad_run_arguments(cache, tmp_path):
    with pytest.raises(JcountError, match="at least one seed"):
        run.run_study(tiny(), [], tmp_path, progress=False)
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    with pytest.raises(JcountError, match="is a file"):
        run.run_study(tiny(), [0], blocker, progress=False)
    assert blocker.read_text() == "keep me"


def test_report_of_a_study(study, tmp_path):
    import shutil

    from jcount.findings import report
    out = tmp_path / "run"
    shutil.copytree(study[0], out)
    path = report.write_report(out)
    text = path.read_text()
    for part in ("one-way ANOVA over skills 4-6 | F(2, 3)", "Tukey HSD: pointing vs puppet",
                 "vs children, puppet", "t(20) = ", "## Length search", "## At L = ",
                 "![children.png](figures/children.png)",
                 f"--scale quick --out {out.parent / 'run-rerun'}`"):
        assert part in text, part
    assert sorted(os.listdir(out / "figures")) == [
        "accuracy_L2.png", "accuracy_L4.png", "children.png", "distance.png",
        "length_search.png", "pretraining.png", "schedule.png", "set_size.png"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["statistics"]["chosen_length"] == summary["length"]
    assert json.loads((out / "statistics.json").read_text())["lengths"] == [2, 4]


def test_resume_with_adam_state_equals_uninterrupted(cache, tmp_path):
    """Adam's moments are in the checkpoint: a run killed inside the pre-training and one
    killed inside the main training resume bit-equal (teacher forcing, range targets)."""
    cfg = dataclasses.replace(tiny(study=2), optimizer="adam", feedback="teacher",
                              targets="range", rate_scale=2.0)
    whole = run.run_study(cfg, [0], tmp_path / "whole", progress=False)
    os.environ["JCOUNT_CACHE"] = str(tmp_path / "other-cache")
    try:
        with pytest.raises(training.RunInterrupted):
            cache_mod.pretrain(cfg, [0], progress=False, stop_after=1)  # mid gesture pre-training
        with pytest.raises(training.RunInterrupted):
            run.run_study(cfg, [0], tmp_path / "cut", progress=False, stop_after=1)
        resumed = run.run_study(cfg, [0], tmp_path / "cut", resume=True, progress=False)
    finally:
        os.environ["JCOUNT_CACHE"] = str(cache)
    a, b = _metrics(tmp_path / "whole"), _metrics(tmp_path / "cut")
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert resumed["final_number_accuracy"] == whole["final_number_accuracy"]
    assert not np.isnan(a["main/loss"]).any()


def test_refined_search_equals_the_plain_search(study, tmp_path, monkeypatch):
    """A coarse-then-fine search over coarse L = 2, 6 whose fine pick is L = 4: the fine
    runs, a program of their own, equal the runs of L = 4 in the plain search over 2 and
    4 (the same pre-trained networks, training and test sets); a kill in the fine phase
    keeps the coarse metrics and resumes to the same result; one length per program
    gives the same runs again."""
    from jcount.findings import lengths
    picked = []

    def pick(means, step):
        picked.append((sorted(means), step))
        return [4]
    monkeypatch.setattr(lengths, "refine_lengths", pick)
    cfg = tiny(lengths=(2, 6), main=6)
    cfg = searching(cfg, refine=2)
    with pytest.raises(training.RunInterrupted):     # the coarse phase is 3 chunks, then 1 fine
        run.run_study(cfg, [0, 1], tmp_path / "a", progress=False, stop_after=4)
    ckpt, _ = run._run_dir_checkpoint(tmp_path / "a", cfg, [0, 1])
    assert [f.name for f in run._search_files(ckpt)[1:]] == ["checkpoint-fine0.npz",
                                                             "part-coarse0.npz"]
    with pytest.raises(JcountError, match="holds a run in progress"):
        run.run_study(cfg, [0, 1], tmp_path / "a", progress=False)
    summary = run.run_study(cfg, [0, 1], tmp_path / "a", resume=True, progress=False)
    assert picked == [([2, 6], 2)] * 2
    assert not any(f.exists() for f in run._search_files(ckpt))
    m, plain = _metrics(tmp_path / "a"), _metrics(study[0])
    assert m["main/lengths"].tolist() == [2, 6, 2, 6, 4, 4]
    assert m["main/iterations"].tolist() == [0, 2, 4, 6]
    for L in (2, 4):
        a = np.flatnonzero(m["main/lengths"] == L)
        b = np.flatnonzero(plain["main/lengths"] == L)
        np.testing.assert_array_equal(m["main/accuracy"][a, :3], plain["main/accuracy"][b])
        np.testing.assert_array_equal(m["main/skills"][a, :4], plain["main/skills"][b])
        np.testing.assert_allclose(m["main/loss"][a, :4], plain["main/loss"][b], rtol=1e-6)
    assert np.isnan(m["main/accuracy"][4:, 3]).all() and (m["main/skills"][4:, 4:] == -1).all()
    assert summary["statistics"]["search"] == {"coarse": [2, 6], "refine": 2, "fine": [4]}
    # one length per program: the longest program's runs first, then the others in order
    one = searching(cfg, per_program=1)
    run.run_study(one, [0, 1], tmp_path / "b", progress=False)
    split = _metrics(tmp_path / "b")
    assert split["main/lengths"].tolist() == [6, 6, 2, 2, 4, 4]
    order = [1, 3, 0, 2, 4, 5]
    for key in ("main/accuracy", "main/skills"):
        np.testing.assert_array_equal(split[key], m[key][order], err_msg=key)
    np.testing.assert_allclose(split["main/loss"], m["main/loss"][order], rtol=1e-6)


def test_bisection_search_trains_its_lengths_one_program_each(study, tmp_path, monkeypatch):
    """``search.strategy = "bisect"`` over coarse L = 2, 6, fine every 2: the longest,
    the shortest, then the fine 4 (its means made to rise through the target), each
    length a program of its own; its runs of L = 2 and 4 are the plain search's; a kill
    after two programs keeps them and resumes to the same metrics."""
    from jcount.findings import analysis, lengths
    real = lengths.bisect_search
    said = {2: 0.5, 4: 0.72, 6: 0.9}         # what the search reads: 70 % between 2 and 6

    def rising(lengths, refine, measure, target=reference.CHILDREN_MEAN):
        return real(lengths, refine, lambda L: measure(L) * 0 + said[L], target)
    monkeypatch.setattr(lengths, "bisect_search", rising)
    cfg = searching(tiny(lengths=(2, 6), main=6), refine=2, strategy="bisect")
    with pytest.raises(training.RunInterrupted):     # L = 6 is 3 chunks, then L = 2
        run.run_study(cfg, [0, 1], tmp_path, progress=False, stop_after=4)
    ckpt, _ = run._run_dir_checkpoint(tmp_path, cfg, [0, 1])
    assert [f.name for f in run._search_files(ckpt)[1:]] == ["checkpoint-L2-0.npz",
                                                             "part-L6-0.npz"]
    summary = run.run_study(cfg, [0, 1], tmp_path, resume=True, progress=False)
    m, plain = _metrics(tmp_path), _metrics(study[0])
    assert m["main/lengths"].tolist() == [6, 6, 2, 2, 4, 4]
    for L in (2, 4):
        a = np.flatnonzero(m["main/lengths"] == L)
        b = np.flatnonzero(plain["main/lengths"] == L)
        np.testing.assert_array_equal(m["main/accuracy"][a, :3], plain["main/accuracy"][b])
        np.testing.assert_array_equal(m["main/skills"][a, :4], plain["main/skills"][b])
    assert summary["statistics"]["search"] == {"coarse": [2, 6], "refine": 2, "fine": [4],
                                               "strategy": "bisect", "grid": [2, 6]}
    from jcount.findings import report
    loaded = analysis.load_run(tmp_path)
    text = report.report_text(loaded, analysis.study_statistics(loaded), [])
    assert "by bisection (`search.strategy = \"bisect\"`) of the coarse grid [2, 6]" in text


def test_search_keeping_the_chosen_curves_equals_the_plain_search(study, tmp_path):
    """``search.curves = "chosen"``: each length evaluated at its end only, then the chosen
    length trained again with its curves. Its runs equal the plain search's (every point,
    every set); the other length's equal it at its end and are NaN before; a kill in the
    second training of the chosen length resumes to the same metrics; the report and the
    statistics give the other length its end alone."""
    from jcount.findings import analysis
    plain = _metrics(study[0])
    chosen = analysis.choose_length(analysis.load_run(study[0]))
    cfg = tiny()
    cfg = searching(cfg, curves="chosen")
    with pytest.raises(training.RunInterrupted):    # the search is 2 chunks, then the chosen
        run.run_study(cfg, [0, 1], tmp_path, progress=False, stop_after=3)
    ckpt, _ = run._run_dir_checkpoint(tmp_path, cfg, [0, 1])
    assert "part-coarse0.npz" in [f.name for f in run._search_files(ckpt)]
    summary = run.run_study(cfg, [0, 1], tmp_path, resume=True, progress=False)
    m = _metrics(tmp_path)
    assert m["main/lengths"].tolist() == plain["main/lengths"].tolist() == [2, 4, 2, 4]
    assert m["main/iterations"].tolist() == plain["main/iterations"].tolist()
    mine = np.flatnonzero(m["main/lengths"] == chosen)
    other = np.flatnonzero(m["main/lengths"] != chosen)
    np.testing.assert_array_equal(m["main/accuracy"][mine], plain["main/accuracy"][mine])
    end = 2 // 2 if chosen == 4 else 4 // 2                  # the other length's last point
    np.testing.assert_array_equal(m["main/accuracy"][other, end],
                                  plain["main/accuracy"][other, end])
    assert np.isnan(np.delete(m["main/accuracy"][other], end, axis=1)).all()
    np.testing.assert_array_equal(m["main/skills"], plain["main/skills"])
    np.testing.assert_allclose(m["main/loss"], plain["main/loss"], rtol=1e-6)
    st = summary["statistics"]
    assert st["chosen_length"] == chosen
    assert st["mean_counting_by_length"] == json.loads(
        (study[0] / "summary.json").read_text())["statistics"]["mean_counting_by_length"]
    full = analysis.study_statistics(analysis.load_run(tmp_path))["by_length"]
    L_other = 6 - chosen
    assert "middle" in full[str(chosen)] and "kept_skills" in full[str(chosen)]
    assert "middle" not in full[str(L_other)] and "kept_skills" not in full[str(L_other)]
    same = lambda d: json.dumps(d, sort_keys=True)        # (NaN p of a tiny run)
    assert same(full[str(L_other)]["distance"]) == same(analysis.study_statistics(
        analysis.load_run(study[0]))["by_length"][str(L_other)]["distance"])
    from jcount.findings import report
    text = "\n".join(report._section(analysis.load_run(tmp_path), 3, full[str(L_other)], {}))
    assert f"L = {L_other} was evaluated at its end only" in text
    assert "Skills 1-3 through" not in text
    report.write_report(tmp_path)
    assert (tmp_path / "figures" / f"accuracy_L{chosen}.png").exists()
    assert not (tmp_path / "figures" / f"accuracy_L{L_other}.png").exists()


def test_runs_that_reach_their_length_leave_the_program(cache, tmp_path):
    """A program of two lengths (2 and 6, two seeds: runs 0 and 2 are seed 0's and seed
    1's L = 2): once its L = 2 runs end, the host trains the others alone and keeps the
    ended ones' final state aside. The networks it returns are, bit for bit, those of
    each length trained alone (L = 2's after its 2 iterations); a kill after the ended
    runs left (a checkpoint written from the two parts) resumes to the same networks
    and metrics, and the checkpoint holds every run's state at that chunk. Given each
    seed's network once and each run's row of it (``rows``, as ``train_main`` gives
    them), it trains the same runs to the same bits."""
    cfg = tiny(lengths=(2, 6), main=6)
    stage = search.program_stage(cfg.main, (2, 6))
    seeds, runs = [0, 1], run.study_runs(stage, [0, 1])
    assert runs == [0, 0, 1, 1]
    per_seed = data.init_params(cfg, data.seed_keys(seeds))
    p0 = jax.tree.map(lambda a: jnp.repeat(a, 2, axis=0), per_seed)
    kw = dict(digest="d", progress=False)
    offset = len(cfg.pretraining)
    whole, m = training.run_stages(cfg, (stage,), offset, runs, p0,
                                   ckpt_path=tmp_path / "a.npz", **kw)
    by_rows, m_rows = training.run_stages(cfg, (stage,), offset, runs, per_seed,
                                          rows=np.array([0, 0, 1, 1]),
                                          ckpt_path=tmp_path / "r.npz", **kw)
    for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(by_rows)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(m[stage.name]["accuracy"], m_rows[stage.name]["accuracy"])
    for L, rows in ((2, [0, 2]), (6, [1, 3])):
        alone = search.program_stage(cfg.main, (L,))
        p, _ = training.run_stages(cfg, (alone,), offset, seeds,
                                   jax.tree.map(lambda a: a[np.asarray(rows)], p0),
                                   ckpt_path=tmp_path / f"L{L}.npz", **kw)
        for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(p)):
            np.testing.assert_array_equal(np.asarray(a)[rows], b, err_msg=f"L = {L}")
    ck = tmp_path / "cut.npz"
    with pytest.raises(training.RunInterrupted):     # chunk 2: L = 6's runs alone
        training.run_stages(cfg, (stage,), offset, runs, p0, ckpt_path=ck, stop_after=2, **kw)
    saved = checkpoints.read_checkpoint(ck, "d", runs, cfg, (stage,))
    assert saved.chunks == 2
    ended = jax.tree.map(lambda a: np.asarray(a)[[0, 2]], whole)
    for a, b in zip(jax.tree.leaves(saved.params), jax.tree.leaves(ended)):
        np.testing.assert_array_equal(np.asarray(a)[[0, 2]], b)
    again, m2 = training.run_stages(cfg, (stage,), offset, runs, p0, ckpt_path=ck,
                                    resume=saved, **kw)
    for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    for k in m[stage.name]:
        np.testing.assert_array_equal(m[stage.name][k], m2[stage.name][k], err_msg=k)
    assert np.isnan(m[stage.name]["accuracy"][[0, 2], 2:]).all()
    assert not np.isnan(m[stage.name]["accuracy"][[1, 3], 3]).any()
