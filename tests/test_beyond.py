"""Beyond the paper: the incorrect puppet's hands and the error classifier on hand-made
cases with known answers, Hidden 4's summary on a made-up number line, the trace against
the plain network, and ``jcount beyond`` on a tiny run with its bad inputs."""
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcount import JcountError, beyond, cli
from jcount.beyond import anatomy, beyond_report
from jcount.beyond.trace import trace
from jcount.engine import cache, learning
from jcount.findings import analysis
from jcount.model import network, puppet
from jcount.scene.skills import skill_id, targets
from jcount.scene import layouts, render
from jcount.studies import run

from helpers import SMALL, tiny

# the slow tier (an integration module): `pytest -m "not slow"` leaves it out
pytestmark = pytest.mark.slow

B = 11                                              # base: no hand
# balls in columns 1, 3, 4 and 8 (rows 2, 0, 4, 1): c_1..c_4 = 1, 3, 4, 8
COLUMNS = np.array([[-1, 2, -1, 0, 4, -1, -1, -1, 1, -1, -1]])


def _hands(error, at, columns=COLUMNS):
    return np.asarray(puppet.puppet_hands(jnp.asarray(columns), jnp.asarray([error]),
                                          jnp.asarray([at])))[0].tolist()


def test_incorrect_puppet_hands_at_every_step():
    assert _hands(0, 0) == [B, 1, 3, 4, 8] + [B] * 10            # the correct puppet
    assert _hands(1, 1) == [B, 3, 4, 8] + [B] * 11               # skips c_1
    assert _hands(1, 3) == [B, 1, 3, 8] + [B] * 11               # skips c_3
    assert _hands(1, 4) == [B, 1, 3, 4] + [B] * 11               # skips the last
    assert _hands(2, 1) == [B, 1, 1, 3, 4, 8] + [B] * 9          # c_1 twice
    assert _hands(2, 2) == [B, 1, 3, 3, 4, 8] + [B] * 9
    assert _hands(2, 4) == [B, 1, 3, 4, 8, 8] + [B] * 9          # the last twice
    one = np.array([[-1] * 10 + [3]])                            # one ball, column 10
    assert _hands(2, 1, one) == [B, 10, 10] + [B] * 12
    nine = np.array([[0] * 9 + [-1, -1]])
    assert _hands(2, 9, nine) == [B] + list(range(9)) + [8] + [B] * 4


def test_the_correct_puppet_is_skill_6s():
    data = layouts.dataset(jax.random.key(3), 2)
    cols = data.columns.reshape(-1, 11)
    tg = targets(cols, jnp.full(cols.shape[0], skill_id("puppet")))
    zeros = jnp.zeros(cols.shape[0], jnp.int32)
    np.testing.assert_array_equal(puppet.puppet_hands(cols, zeros, zeros), tg.puppet_hand)
    seqs = puppet.puppet_sequences(cols, jnp.arange(cols.shape[0]), zeros, zeros)
    for a, b in zip(seqs.targets, tg):
        np.testing.assert_array_equal(a, b)


def test_which_errors_are_possible():
    assert puppet.valid(1, 1, 1) == False and puppet.valid(2, 1, 2) == True   # noqa: E712
    assert puppet.valid(9, 2, 9) == True and puppet.valid(10, 2, 1) == False  # noqa: E712
    assert puppet.valid(4, 1, 5) == False and puppet.valid(4, 2, 0) == False  # noqa: E712
    layout, error, at = puppet.enumerate_errors(np.arange(1, 11))
    assert np.sum(error == 0) == 10
    assert np.sum(error == 1) == sum(range(2, 11)) and np.sum(error == 2) == sum(range(1, 10))
    assert set(at[(error == 1) & (layout == 3)]) == {1, 2, 3, 4}               # n = 4
    np.testing.assert_array_equal(puppet.points_made([4, 4, 4], [0, 1, 2]), [4, 3, 5])


WORDS = {   # said, n: the error
    "right": ([1, 2, 3] + [3] * 12, 3),
    "stopped_early": ([1, 2] + [2] * 13, 3),
    "went_on": ([1, 2, 3, 4] + [4] * 11, 3),
    "skipped_word": ([1, 3, 4] + [4] * 12, 4),
    "skipped_word ": ([2, 3] + [3] * 13, 3),                    # "one" left out
    "repeated_word": ([1, 2, 2, 3] + [3] * 11, 3),
    "repeated_word ": ([1, 1, 2, 3, 4] + [4] * 10, 3),          # and past the last ball
    "other": ([1, 2, 1, 2, 3] + [3] * 10, 3),                   # goes down
    "other ": ([0, 1, 2, 3] + [3] * 11, 3),                     # "zero" in a count
    "after_count": ([1, 2, 3, 3, 2] + [2] * 10, 3),             # counted, then back
    "after_count ": ([1, 2, 3, 4, 3] + [3] * 10, 3),            # a word more, then back
    "went_on ": ([1, 2, 3, 4, 5] + [5] * 10, 3),
}


def test_word_errors_of_hand_made_sequences():
    said = np.array([s for s, _ in WORDS.values()])
    n = np.array([k for _, k in WORDS.values()])
    got = anatomy.word_errors(said, n)
    want = [-1 if k == "right" else anatomy.WORD_ERRORS.index(k.strip()) for k in WORDS]
    assert got.tolist() == want
    assert anatomy.first_word_error(said, n).tolist() == [-1, 2, 3, 1, 0, 2, 1, 2, 0,
                                                          4, 3, 3]


POINTS = [   # pointed postures (balls at columns 1, 3, 4, 8), each step's error
    ([1, 3, 4, 8] + [B] * 11, {}),
    ([1, 4, 8] + [B] * 12, {1: "skipped_ball"}),
    ([1, 3, 3, 4, 8] + [B] * 10, {2: "pointed_twice"}),
    ([1, 3, 1, 4, 8] + [B] * 10, {2: "pointed_twice", 3: "skipped_ball"}),
    ([1, 3, 4, 8, 8] + [B] * 10, {4: "pointed_past"}),
    ([1, 3] + [B] * 13, {t: "stopped_early" for t in range(2, 15)}),
    ([1, 2, 3, 4, 8] + [B] * 10, {1: "off_ball"}),
]


def test_pointing_errors_of_hand_made_sequences():
    pointed = np.array([p for p, _ in POINTS])
    columns = np.repeat(COLUMNS, len(POINTS), axis=0)
    errs = anatomy.point_errors(pointed, columns)
    for row, (_, want) in zip(errs, POINTS):
        got = {t: anatomy.POINT_ERRORS[e] for t, e in enumerate(row) if e >= 0}
        assert got == want
    np.testing.assert_array_equal(anatomy.balls_pointed(pointed[:1], COLUMNS)[0, :5],
                                  [1, 2, 3, 4, 0])
    assert anatomy.points_made(pointed, columns).tolist() == [4, 3, 5, 5, 5, 2, 4]
    step, kind = anatomy.first_point_error(pointed, columns)
    assert step.tolist() == [-1, 1, 2, 2, 4, 2, 1]
    assert [anatomy.POINT_ERRORS[k] if k >= 0 else None for k in kind] == [
        None, "skipped_ball", "pointed_twice", "pointed_twice", "pointed_past",
        "stopped_early", "off_ball"]


def test_errors_of_one_seed_cross_and_lag():
    """Two counting-with-pointing sequences of n = 4: one whose pointing skips c_2 at
    step 1 and whose words then stop one short at step 3; one right throughout."""
    said = np.array([[1, 2, 3, 3] + [3] * 11, [1, 2, 3, 4] + [4] * 11])
    pointed = np.array([[1, 4, 8] + [B] * 12, [1, 3, 4, 8] + [B] * 11])
    columns = np.repeat(COLUMNS, 2, axis=0)
    r = beyond.errors_of(np.stack([said] * 3), pointed, columns, np.array([4, 4]))
    want = np.zeros(len(anatomy.WORD_ERRORS), int)
    want[anatomy.WORD_ERRORS.index("stopped_early")] = 1
    np.testing.assert_array_equal(r["word_errors"][0], want)
    cross = np.zeros((1 + len(anatomy.POINT_ERRORS), 1 + len(anatomy.WORD_ERRORS)), int)
    cross[1 + anatomy.POINT_ERRORS.index("skipped_ball"),
          1 + anatomy.WORD_ERRORS.index("stopped_early")] = 1
    cross[0, 0] = 1
    np.testing.assert_array_equal(r["cross"], cross)
    assert r["lags"][list(beyond.LAGS).index(2)] == 1 and r["lags"].sum() == 1
    assert r["follows_own"].tolist() == [1, 1]                  # ends on its 3 points


def test_puppet_of_counts_following_and_offsets():
    n = np.array([4, 4, 4])
    said = np.array([[1, 2, 3, 4] + [4] * 11,                  # correct puppet: right
                     [1, 2, 3] + [3] * 12,                     # skip: follows (3)
                     [1, 2, 3, 4, 5] + [5] * 10])              # double: follows (5)
    r = beyond.puppet_of(said, n, np.array([0, 1, 2]))
    assert r["puppet_n"][:, 3].tolist() == [1, 1, 1] and r["puppet_n"].sum() == 3
    assert r["puppet_right"][:, 3].tolist() == [1, 0, 0]
    assert r["puppet_follows"][:, 3].tolist() == [1, 1, 1]
    o = list(beyond.OFFSETS)
    assert [r["puppet_offsets"][e, o.index(k)] for e, k in ((0, 0), (1, -1), (2, 1))] == [1] * 3


def test_hidden4_finds_a_made_up_number_line():
    """States on a line, word w at w * v (plus an offset per skill, and noise): the first
    component is that line (rho 1 for every skill), explaining most of the variance."""
    rng = np.random.default_rng(0)
    n = np.repeat(np.arange(1, 11), 3)
    v, off = rng.normal(size=8), rng.normal(size=8)
    word = np.minimum(np.arange(15)[None, :] + 1, n[:, None])               # [N, 15]
    h = np.stack([word[..., None] * v + k * off + 0.01 * rng.normal(size=word.shape + (8,))
                  for k in (0, 1, 1, 0)])
    r = beyond.hidden4_of(h, n)
    np.testing.assert_allclose(r["h4_rho"], 1.0)
    np.testing.assert_allclose(r["h4_rho_far"], 1.0)
    assert r["h4_explained"][0] > 0.9
    # skills 1 and 2 share the offset: apart 0; skills 0 and 1 differ by |off| / |v|
    assert r["h4_apart"][3] < 0.02
    np.testing.assert_allclose(r["h4_apart"][0], np.linalg.norm(off) / np.linalg.norm(v),
                               rtol=0.02)


# (the network, scene and images as arguments: each rendering runs the same programs)
_traced = jax.jit(lambda p, scene, balls, seqs: trace(p, SMALL, scene, balls, seqs,
                                                      hidden4=True))
_unrolled = jax.jit(lambda p, scene, balls, seqs: network.unroll(p, SMALL, scene, balls, seqs))


@pytest.mark.parametrize("rendering", tuple(render.RENDERINGS))
def test_trace_equals_the_plain_network(rendering):
    """The trace (the local path's closed loop) says, points and draws what
    ``network.unroll`` (every image composed and encoded) does, with an incorrect puppet
    too, and its Hidden 4 gives the same words; in every rendering (the local path's
    plan holds)."""
    scene = render.make_scene(rendering=rendering)
    data = layouts.dataset(jax.random.key(1), 1)
    lay = layouts.Layouts(data.columns[0], data.keys[0])
    p = network.init_params(jax.random.key(2), SMALL)
    p["hidden4"] = dict(p["hidden4"], w=p["hidden4"]["w"] * 10, u=p["hidden4"]["u"] * 10)
    p["gesture"] = dict(p["gesture"], w=p["gesture"]["w"] * 30)
    balls = learning.ball_images(scene, lay)
    std = learning.sequences(learning.Batch(lay, jnp.arange(6, dtype=jnp.int32)))
    n = np.asarray(layouts.numerosity(lay.columns))
    li, e, at = (a[::4] for a in puppet.enumerate_errors(n))     # a quarter: seconds
    bad = puppet.puppet_sequences(lay.columns, jnp.asarray(li), jnp.asarray(e),
                                  jnp.asarray(at))
    for seqs in (std, bad):
        tr, out = _traced(p, scene, balls, seqs), _unrolled(p, scene, balls, seqs)
        np.testing.assert_array_equal(tr.said, jnp.argmax(out.logits, -1))
        np.testing.assert_array_equal(tr.own, out.hand)
        np.testing.assert_array_equal(tr.pointed, network.nearest_posture(
            out.gesture, scene.gestures))
        np.testing.assert_allclose(tr.hidden4 @ p["number"]["w"] + p["number"]["b"],
                                   out.logits, rtol=1e-4, atol=1e-4)
    assert len(set(np.asarray(tr.own).ravel().tolist())) > 3     # a lively loop


@pytest.mark.parametrize("name", ["study3_chosen", "study3_chosen_bright"])
def test_study3_chosen_is_results_study3s_length(name):
    from jcount import studies
    root = Path(__file__).resolve().parents[1]
    cfg = studies.study_config(str(root / f"jcount/studies/{name}.toml"), "paper")
    chosen = json.loads((root / "results/study3/summary.json").read_text())["length"]
    assert cfg.main.iterations == chosen and cfg.main.search is None
    three = studies.study_config(3, "paper")
    assert cfg.main.schedule == three.main.schedule
    assert (cfg.rendering == "bright") == name.endswith("bright")


def test_a_rendering_is_a_config_of_the_scene():
    """The bright rendering scales the balls and the hand (same supports, clipped to 1);
    the standard one is the scene as before, and leaves the digests as they were."""
    import dataclasses

    from jcount import studies
    std, bright = render.make_scene(), render.make_scene(rendering="bright")
    np.testing.assert_array_equal(std.hands, render.hand_images())
    for a, b, gain in ((std.sprites, bright.sprites, 1.3), (std.hands, bright.hands, 1.5)):
        np.testing.assert_array_equal(np.asarray(a) > 0, np.asarray(b) > 0)
        np.testing.assert_allclose(b, np.minimum(np.asarray(a) * gain, 1.0), rtol=1e-6)
    np.testing.assert_array_equal(std.line, bright.line)
    cfg = studies.study_config(2, "paper")
    assert "rendering" not in cfg.to_dict()
    other = dataclasses.replace(cfg, rendering="bright")
    assert other.pretraining_key() != cfg.pretraining_key()
    with pytest.raises(JcountError, match="rendering: must be one of standard, bright"):
        dataclasses.replace(cfg, rendering="dim")


@pytest.fixture(scope="module")
def tiny_run(cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "study2"
    run.run_study(tiny(study=2), [0], out, progress=False)
    return out


def test_beyond_of_a_tiny_run(tiny_run, tmp_path, capsys):
    out = tmp_path / "beyond"
    assert cli.main(["beyond", str(tiny_run), "--out", str(out), "--quiet"]) == 0
    st = json.loads((out / "beyond.json").read_text())
    assert st["seed_list"] == [0] and (out / "figures" / "hidden4.png").exists()
    r, _ = beyond_report.load_beyond(out)
    assert r["puppet_n"].shape == (1, 3, 10)
    n_test = r["sequences"][0, 0]
    assert r["puppet_n"][0, 0].sum() == n_test                   # each layout once
    assert "## The puppet-incorrect condition" in (out / "report.md").read_text()


def test_a_run_folder_keeps_networks_that_an_empty_cache_lacks(tiny_run, tmp_path,
                                                               monkeypatch):
    """keep_networks.py copies a seed's final network into RUN/networks/; with the cache
    empty the loaders take it from there, checked against the recorded accuracies."""
    import shutil
    import sys
    sys.path.insert(0, str(Path(__file__).parents[1] / "experiments"))
    import keep_networks
    run_dir = tmp_path / "study2"
    shutil.copytree(tiny_run, run_dir)
    want = beyond.final_networks(analysis.load_run(run_dir), "x")
    assert keep_networks.keep(str(run_dir), [0]) == [cache.kept_file(run_dir, 0)]
    monkeypatch.setattr(cache, "final_file", lambda cfg, s: tmp_path / f"none-{s}.npz")
    got = beyond.final_networks(analysis.load_run(run_dir), "x")
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(JcountError, match="nor in .*networks"):
        beyond.final_networks(analysis.load_run(tiny_run), "x")


def test_beyond_bad_inputs(tiny_run, tmp_path, capsys, monkeypatch):
    assert cli.main(["beyond", str(tmp_path / "nothing")]) == 2
    assert "is not a folder with a run" in capsys.readouterr().err
    # a run whose final networks are not in the cache: the error names the seeds and
    # the command that makes them
    run_ = analysis.load_run(tiny_run)
    monkeypatch.setattr(cache, "final_file", lambda cfg, s: tmp_path / f"none-{s}.npz")
    with pytest.raises(JcountError, match=r"seeds 0 are not in .*make them with: jcount "
                                          r"study 2 --seeds 1"):
        beyond.final_networks(run_, "jcount study 2 --seeds 1 --scale quick")
    monkeypatch.undo()
    # another run's networks in their place: the check against the recorded accuracies
    other = dict(np.load(cache.final_file(run_.config, 0)))
    other = {k: v * 0 for k, v in other.items()}
    fake = tmp_path / "fake.npz"
    np.savez(fake, **other)
    monkeypatch.setattr(cache, "final_file", lambda cfg, s: fake)
    with pytest.raises(JcountError, match=r"seed 0 \(.*fake.npz\) does not give .*recorded "
                                          r"accuracies: \d+ of 300 differ"):
        beyond.final_networks(run_, "x")
    monkeypatch.undo()
    # the run's own network, its recorded accuracies as another CPU's rounding leaves
    # them (1 ulp off, and up to float32's bound): it opens
    import dataclasses
    acc = run_.main["accuracy"].copy()
    acc[:, -1, 0] = np.nextafter(acc[:, -1, 0], np.asarray(2.0, acc.dtype))
    with_acc = lambda a: dataclasses.replace(run_, metrics={
        **run_.metrics, run_.config.main.name: {**run_.main, "accuracy": a}})
    beyond.final_networks(with_acc(acc), "x")
    # one decision of one step moved: refused
    acc[0, -1, 0, 3, 4, 4] += 1 / (15 * run_.config.test_batches)
    with pytest.raises(JcountError, match="1 of 300 differ"):
        beyond.final_networks(with_acc(acc), "x")
    search = analysis.Run(tmp_path, tiny(study=3), [0], {}, {})
    with pytest.raises(JcountError, match="length search: it keeps no final networks"):
        beyond.check_run(search)


def test_training_hands_err_only_in_puppet_sequences():
    """Share 0: the correct puppet; share 1: every puppet sequence's hands are those of
    a possible skip or double point (and change); other skills' are untouched."""
    data = layouts.dataset(jax.random.key(5), 1)
    lay = layouts.Layouts(data.columns[0], data.keys[0])
    seqs = learning.sequences(learning.Batch(lay, jnp.arange(6, dtype=jnp.int32)))
    cols = lay.columns[seqs.layout]
    tg = seqs.targets
    key = jax.random.key(0)
    np.testing.assert_array_equal(puppet.training_hands(key, 0.0, 3, cols, tg),
                                  tg.puppet_hand)
    hands = np.asarray(puppet.training_hands(key, 1.0, 3, cols, tg))
    skill = np.repeat(np.arange(6), 10)
    np.testing.assert_array_equal(hands[skill != 5], np.asarray(tg.puppet_hand)[skill != 5])
    n = np.asarray(layouts.numerosity(cols))
    for i in np.nonzero(skill == 5)[0]:
        options = [np.asarray(puppet.puppet_hands(cols[i:i + 1], jnp.asarray([e]),
                                                  jnp.asarray([k])))[0]
                   for e in (1, 2) for k in range(1, n[i] + 1) if puppet.valid(n[i], e, k)]
        assert any(np.array_equal(hands[i], o) for o in options), i
    other = np.asarray(puppet.training_hands(key, 1.0, 4, cols, tg))
    assert not np.array_equal(other, hands)                     # drawn per iteration


def test_puppet_errors_config():
    import dataclasses

    from jcount import studies
    cfg = studies.study_config(2, "paper")
    assert "puppet_errors" not in cfg.to_dict()["main"]
    trained = studies.study_config(str(Path(__file__).resolve().parents[1] /
                                       "jcount/studies/study2_puppet_incorrect.toml"))
    assert trained.main.puppet_errors == 0.5
    assert trained.pretraining_key() == cfg.pretraining_key()   # the same pre-training
    with pytest.raises(JcountError, match=r"main \(main\).puppet_errors: is a probability"):
        dataclasses.replace(cfg, main=dataclasses.replace(cfg.main, puppet_errors=1.5))
    one = studies.study_config(1, "paper")
    with pytest.raises(JcountError, match="trains no puppet sequences"):
        dataclasses.replace(one, main=dataclasses.replace(one.main, puppet_errors=0.5))


def test_robustness_sets_runs_side_by_side(tiny_run, tmp_path, monkeypatch):
    """Two copies of one run: every finding the same in both; their beyond analyses
    found where ``jcount beyond`` puts them by default."""
    import shutil

    from jcount.beyond import robustness
    monkeypatch.chdir(tmp_path)
    copy = tmp_path / "copy"
    shutil.copytree(tiny_run, copy)
    assert cli.main(["beyond", str(copy), "--quiet"]) == 0
    assert (tmp_path / "results/beyond/copy/beyond.json").exists()
    cmp = robustness.compare([tiny_run, copy])
    assert [m["beyond"] is None for m in cmp["runs"]] == [True, False]
    assert cmp["beyond"] is None                           # only one run has them
    for q, oks, nums in cmp["paper"]:
        assert oks[0] == oks[1] and nums[0] == nums[1], q
    assert cli.main(["robustness", str(tiny_run), str(copy), "--out", "rob"]) == 0
    assert "| in every run |" in (tmp_path / "rob/report.md").read_text()
    with pytest.raises(JcountError, match="give two or more"):
        robustness.compare([tiny_run])


def test_beyond_beside_a_run_trained_otherwise(tiny_run, tmp_path, monkeypatch, capsys):
    """A run trained with an erring puppet beside its base (the same seed and
    pre-training): each row holds the two runs' own per-seed values; a pair that cannot
    be paired, or a base not analysed, is named before any compile."""
    import dataclasses
    import shutil

    monkeypatch.chdir(tmp_path)
    cfg = tiny(study=2)
    erring = dataclasses.replace(cfg, main=dataclasses.replace(cfg.main, puppet_errors=0.5))
    out, base = tmp_path / "erring", tmp_path / "base"
    run.run_study(erring, [0], out, progress=False)
    shutil.copytree(tiny_run, base)
    assert cli.main(["beyond", str(out), "--beside", str(base), "--quiet"]) == 2
    assert "run `jcount beyond" in capsys.readouterr().err
    assert cli.main(["beyond", str(base), "--quiet"]) == 0
    assert cli.main(["beyond", str(out), "--beside", str(base), "--quiet"]) == 0
    where = tmp_path / "results/beyond/erring"
    r, bj = beyond_report.load_beyond(where)
    cmp = bj["statistics"]["beside"]
    assert cmp["differs"] == ["main.puppet_errors: 0.5 vs (default)"]
    rows = {k: (a["mean"], b["mean"]) for k, a, b, _ in cmp["rows"]}
    mine, theirs = analysis.load_run(out), analysis.load_run(base)
    assert rows["number accuracy, counting with pointing"] == pytest.approx(
        (mine.accuracy(4)[0, 3], theirs.accuracy(4)[0, 3]))
    base_r, _ = beyond_report.load_beyond(tmp_path / "results/beyond/base")
    for e, name in enumerate(puppet.ERRORS):
        right = [beyond.rate(x["puppet_right"][:, e], x["puppet_n"][:, e])[0]
                 for x in (r, base_r)]
        assert rows[f"puppet {name}: number accuracy"] == pytest.approx(right)
    assert "## Beside `" in (where / "report.md").read_text()
    # what cannot be paired
    with pytest.raises(JcountError, match="the same config"):
        beyond_report.check_pair(theirs, theirs)
    with pytest.raises(JcountError, match="different seeds"):
        beyond_report.check_pair(analysis.Run(out, erring, [1], {}, {}), theirs)
    bright = dataclasses.replace(erring, rendering="bright")
    with pytest.raises(JcountError, match="different pre-trainings"):
        beyond_report.check_pair(analysis.Run(out, bright, [0], {}, {}), theirs)


# ---- jcount show

def test_show_episode_is_the_evaluations_own_loop(tiny_run):
    """The episode's words and points are what the evaluation decides for the same seed,
    skill and test layout (``encoders.decisions`` over the whole test batch); its frames
    show the hands that loop drew: none at step 0, then the last step's point."""
    from jcount.beyond import show
    from jcount.engine.evaluation import ALL_SKILLS
    from jcount.model import encoders
    run_ = analysis.load_run(tiny_run)
    cfg = run_.config
    params = jax.tree.map(lambda a: a[0], cache.load_final(cfg, [0]))
    scene = render.scene_of(cfg)
    test = beyond.main_test_set(cfg, [0])
    lay = layouts.Layouts(test.columns[0, 0], test.keys[0, 0])            # batch 0
    seqs = learning.sequences(learning.Batch(lay, jnp.asarray(ALL_SKILLS)))
    balls = learning.ball_images(scene, lay)
    decide = jax.jit(lambda p, b: encoders.decisions(p, cfg.network, scene, b, seqs))
    said, pointed = (np.asarray(a) for a in decide(params, balls))
    for skill, n in (("count_point", 3), ("puppet", 5)):
        ep = show.episode(run_, 0, skill, n=n)
        row = skill_id(skill) * 10 + n - 1
        np.testing.assert_array_equal(ep.said, said[row])
        np.testing.assert_array_equal(ep.pointed, pointed[row])
        assert ep.own[0] == B
        np.testing.assert_array_equal(ep.own[1:], ep.pointed[:-1])
        np.testing.assert_array_equal(ep.puppet, np.asarray(seqs.targets.puppet_hand[row]))
        frame = render.compose(scene, balls[n - 1], seqs.targets.visual[row], ep.own[4],
                               ep.puppet[4])
        np.testing.assert_allclose(ep.frames[4], frame)
        wrong = (ep.said != ep.word) | ((ep.pointed != ep.posture) if skill != "puppet"
                                        else False)
        assert ep.first_wrong == (int(np.argmax(wrong)) if wrong.any() else -1)


def test_show_layouts_and_bad_inputs(tiny_run, tmp_path, capsys):
    from jcount.beyond import show
    np.testing.assert_array_equal(show.parse_layout("1:0, 3, 10:4"),
                                  [-1, 0, -1, 2, -1, -1, -1, -1, -1, -1, 4])
    for text, message in (("1,1:3", "two balls in column 1"), ("0,1,2,3,4,5,6,7,8,9,10",
                          "at most 10"), ("11", "outside columns"), ("a", "is not COL"),
                          ("", "no balls")):
        with pytest.raises(JcountError, match=message):
            show.parse_layout(text)
    run_ = analysis.load_run(tiny_run)
    final = run_.config.main.iterations
    for kw, message in ((dict(skill="counting"), "unknown skill 'counting'"),
                        (dict(seed=7), "has no seed 7"),
                        (dict(point=2), f"were not kept.*--point {final}"),
                        (dict(layout="1,2", n=2), "not both")):
        args = dict(seed=0, skill="count_point", layout=None, n=None, point=None) | kw
        with pytest.raises(JcountError, match=message):
            show.check_request(run_, args["seed"], args["skill"], args["layout"], args["n"],
                               args["point"])
    assert cli.main(["show", str(tiny_run), "--skill", "9"]) == 2
    assert "unknown skill" in capsys.readouterr().err
    # a layout of one's own, both files
    paths = show.write(tiny_run, tmp_path / "ep", seed=0, skill="count_nopoint",
                       layout="2:1,5")
    assert [p.suffix for p in paths] == [".png", ".gif"] and all(p.stat().st_size for p in paths)
