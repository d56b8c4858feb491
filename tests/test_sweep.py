"""Sweeps: a grid point inside a batched sweep equals its config run alone as a study;
padded widths equal the narrow network; one compile per shape; resume; outputs; clear
errors before any compile. One tiny sweep (4 points, 2 shapes) shared by the tests; its
points' programs are the ones their studies alone use, so comparing costs no compile (the
traced activations and padded widths are compared step by step)."""
import dataclasses
import json
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcount import JcountError, studies, sweep
from jcount.config import NetworkConfig
from jcount.engine import data, learning, programs, training
from jcount.model import network, padding
from jcount.scene import layouts, render
from jcount.studies import run
from jcount.sweep import runner as sweep_runner

from helpers import write as _write

BASE = """
base = 2
scale = "quick"
seeds = [1]
score = "counting"

[overrides]
network.hidden3 = 11
network.hidden4 = 9
eval_every = 2
train_batches = 6
test_batches = 2
gesture_pretraining.iterations = 4
recitation_pretraining.iterations = 4
main.iterations = 4
"""
# Two shapes; the gesture rate changes the pre-training, so every point trains all three
# stages in its group's program.
TINY = BASE + """
[axes]
network.filters = [2, 3]
gesture_pretraining.eta_gest = [0.004, 0.008]
"""
# Points that differ only in the main training share their pre-training (from the cache).
SHARED = BASE.replace("seeds = [1]", "seeds = [0, 1]") + """
network.filters = 2
[axes]
main.eta_num = [0.001, 0.004]
"""


class _Compiles(logging.Handler):
    """Counts XLA compilations by program name (jax_log_compiles)."""
    def __init__(self):
        super().__init__()
        self.names = []

    def emit(self, record):
        msg = record.getMessage()
        if msg.startswith("Finished XLA compilation of "):
            self.names.append(msg.split(" of ", 1)[1].split(" in ")[0])


@pytest.fixture(scope="module")
def swept(cache, tmp_path_factory):
    """The tiny sweep, killed after 3 chunks of its first group and resumed; with the
    programs it compiled."""
    tmp = tmp_path_factory.mktemp("sweep")
    path = _write(tmp, TINY)
    out = tmp / "out"
    counter = _Compiles()
    programs.clear_caches()          # its count is its own, whichever tests ran before
    logger = logging.getLogger("jax")
    old_level = logger.level
    logger.addHandler(counter)
    logger.setLevel(logging.WARNING)
    jax.config.update("jax_log_compiles", True)
    try:
        with pytest.raises(training.RunInterrupted):
            sweep.run_sweep(path, out, progress=False, stop_after=3)
        assert (out / "groups" / "g0.checkpoint.npz").exists()
        # its resumed progress starts where it stopped: the gesture pre-training's 4
        # iterations and one chunk of 2, for each of the group's 2 points (1 seed)
        assert sweep_runner.checkpointed_iterations(sweep.load_sweep(path), 0, out) == 12
        assert sweep_runner.checkpointed_iterations(sweep.load_sweep(path), 1, out) == 0
        summary = sweep.run_sweep(path, out, resume=True, progress=False)
    finally:
        jax.config.update("jax_log_compiles", False)
        logger.removeHandler(counter)
        logger.setLevel(old_level)
    return path, out, summary, counter.names


@pytest.mark.slow
def test_grid_and_groups(swept):
    path, _, _, _ = swept
    s = sweep.load_sweep(path)
    assert s.points == [{"network.filters": f, "gesture_pretraining.eta_gest": e}
                        for f in (2, 3) for e in (0.004, 0.008)]
    # one program per filter count; the rates are data inside it
    assert [g.points for g in s.groups] == [[0, 1], [2, 3]]
    assert all(g.traced == frozenset() for g in s.groups)
    assert s.configs[1].pretraining[0].eta_gest == 0.008 and s.configs[1].network.filters == 2
    assert not any(sweep.shares_pretraining(s, g) for g in s.groups)


@pytest.mark.slow
def test_one_compile_per_shape(swept):
    # (the fixture empties jcount's program caches first, so no program another test
    # made is reused without a compile: JAX logs a persistent-cache read as one too)
    _, _, summary, names = swept
    # 2 shapes x 3 stages: each stage's training program compiled once per shape (the
    # resumed group reuses its programs), and one evaluation program per shape
    assert names.count("jit(chunk)") == 6
    assert names.count("jit(evaluate)") == 2
    assert summary["groups"] == 2 and summary["programs"] == 8


@pytest.mark.slow
def test_point_in_sweep_equals_study_alone(swept, tmp_path):
    path, out, _, _ = swept
    s = sweep.load_sweep(path)
    point = 1                                  # filters 2, gesture rate 0.008
    # seeds 0 and 1, so that the study's programs have the group's shapes (2 runs)
    run.run_study(s.configs[point], [0, 1], tmp_path / "alone", progress=False)
    with np.load(tmp_path / "alone" / "metrics.npz") as z:
        ref = {k: z[k] for k in z.files}
    with np.load(out / "groups" / "g0.npz") as z:
        got = {k: z[k] for k in z.files}
    row = s.groups[0].points.index(point)      # one seed per point: run = row
    for stage in ("gesture_pretraining", "recitation_pretraining", "main"):
        for k in ("loss", "accuracy", "skills"):
            np.testing.assert_array_equal(got[f"{stage}/{k}"][row], ref[f"{stage}/{k}"][1])
    table = json.loads((out / "points.json").read_text())
    acc = ref["main/accuracy"][1, -1, 0]                       # seed 1, end, standard set
    counting = acc[[3, 4, 5], :, 0].mean()
    assert table[point]["per_seed"] == [pytest.approx(counting, abs=1e-4)]


@pytest.mark.slow
def test_points_sharing_their_pretraining_equal_their_studies(swept, tmp_path):
    path = _write(tmp_path, SHARED)
    s = sweep.load_sweep(path)
    (g,) = s.groups
    assert sweep.shares_pretraining(s, g)
    sweep.run_sweep(path, tmp_path / "out", progress=False)
    with np.load(tmp_path / "out" / "groups" / "g0.npz") as z:
        got = {k: z[k] for k in z.files}
    for point in (0, 1):                       # runs point-major: (point, seed 0), (point, 1)
        run.run_study(s.configs[point], [0, 1], tmp_path / f"alone{point}", progress=False)
        with np.load(tmp_path / f"alone{point}" / "metrics.npz") as z:
            for seed in (0, 1):
                for stage in ("recitation_pretraining", "main"):
                    np.testing.assert_array_equal(got[f"{stage}/accuracy"][2 * point + seed],
                                                  z[f"{stage}/accuracy"][seed])
                np.testing.assert_array_equal(got["main/loss"][2 * point + seed],
                                              z["main/loss"][seed])


@pytest.mark.slow
def test_training_lengths_on_an_axis_share_a_program(swept, tmp_path):
    """Points of different lengths run in one program, each frozen past its own length:
    the short one is the first iterations of the long one, scored at its own end."""
    _, out, _, _ = swept
    text = (BASE.replace('score = "counting"', 'score = "pointing"\nstages = '
                         '"gesture_pretraining"')
            .replace("gesture_pretraining.iterations = 4\n", "")
            + "network.filters = 2\ngesture_pretraining.eta_gest = 0.004\n"
              "[axes]\ngesture_pretraining.iterations = [2, 4]\n")
    path = _write(tmp_path, text)
    s = sweep.load_sweep(path)
    (g,) = s.groups
    assert g.traced == {"lengths"} and g.config.pretraining[0].iterations == 4
    sweep.run_sweep(path, tmp_path / "out", progress=False)
    with np.load(tmp_path / "out" / "groups" / "g0.npz") as z:
        loss, acc = z["gesture_pretraining/loss"], z["gesture_pretraining/accuracy"]
        assert z["gesture_pretraining/lengths"].tolist() == [2, 4]
    with np.load(out / "groups" / "g0.npz") as z:           # the same point, 4 iterations
        ref_loss, ref_acc = z["gesture_pretraining/loss"][0], z["gesture_pretraining/accuracy"][0]
    np.testing.assert_array_equal(loss[1], ref_loss)
    np.testing.assert_array_equal(loss[0, :2], ref_loss[:2])
    assert np.isnan(loss[0, 2:]).all() and np.isnan(acc[0, 2, 0]).all()
    np.testing.assert_array_equal(acc[0, :2, 0], ref_acc[:2, 0])
    table = json.loads((tmp_path / "out" / "points.json").read_text())
    pointing = lambda a: float(a[0, 1, :, 2].mean())         # standard set, skill 1, gesture
    assert table[0]["mean"] == pytest.approx(pointing(acc[0, 1]), abs=1e-4)


@pytest.mark.slow
def test_outputs(swept):
    path, out, summary, _ = swept
    table = json.loads((out / "points.json").read_text())
    assert [r["point"] for r in table] == list(range(4))
    rows = (out / "points.csv").read_text().splitlines()
    assert rows[0].split(",") == ["point", "group", "network.filters",
                                  "gesture_pretraining.eta_gest",
                                  "mean", "ci_low", "ci_high", "seed_1"]
    assert len(rows) == 5
    best = max(table, key=lambda r: r["mean"])
    assert summary["best"]["mean"] == best["mean"]
    # the best point is a config `jcount study` runs, equal to that point's
    cfg = studies.study_config(str(out / "best.toml"))
    assert cfg == sweep.load_sweep(path).configs[summary["best"]["point"]]
    figs = set(summary["figures"])
    assert "heatmap.png" in figs and "axis_network_filters.png" in figs
    assert all((out / "figures" / f).stat().st_size > 0 for f in figs)


@pytest.mark.slow
def test_resume_and_out_errors(swept, tmp_path):
    path, out, _, _ = swept
    with pytest.raises(JcountError, match="already holds a sweep"):
        sweep.run_sweep(path, out, progress=False)
    other = _write(tmp_path, TINY.replace("[0.004, 0.008]", "[0.004, 0.002]"))
    with pytest.raises(JcountError, match="different sweep"):
        sweep.run_sweep(other, out, resume=True, progress=False)
    with pytest.raises(JcountError, match="holds no sweep"):
        sweep.run_sweep(path, tmp_path / "empty", resume=True, progress=False)


@pytest.mark.slow
def test_padded_traced_network_equals_the_narrow_static_one():
    """One SGD step of a network padded from (6, 5) to (9, 8) units with its activations
    as traced indices equals the narrow network's with them static."""
    scene = render.make_scene()
    # sigmoid Hidden 3 and Hidden 4: padded units output 0.5, not 0, so without the mask
    # the padding would learn
    narrow = NetworkConfig(filters=2, hidden3=6, hidden4=5, conv_activation="tanh",
                           hidden3_activation="sigmoid", hidden4_activation="sigmoid")
    wide = NetworkConfig(filters=2, hidden3=9, hidden4=8)
    codes = jnp.asarray([1, 2, 2], jnp.int32)                  # tanh, sigmoid, sigmoid
    lay = layouts.dataset(jax.random.key(2), 1)
    batch = learning.Batch(layouts.Layouts(lay.columns[0], lay.keys[0]),
                           jnp.arange(6, dtype=jnp.int32))
    etas = jnp.asarray([0.01, 0.02])
    p = network.init_params(jax.random.key(0), narrow)
    pw = padding.pad_params(p, wide)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), p,
                                     padding.unpad_params(pw, narrow)))
    p1, ls = jax.jit(lambda q: learning.sgd_step(q, narrow, scene, batch, etas))(p)
    mask = padding.width_mask(wide, jnp.asarray([6, 5]))
    pw1, lsw = jax.jit(lambda q, c: learning.sgd_step(
        q, network.with_activations(wide, c), scene, batch, etas, grad_mask=mask))(pw, codes)
    np.testing.assert_allclose(lsw, ls, rtol=1e-5)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6),
                 padding.unpad_params(pw1, narrow), p1)
    assert float(jnp.abs(p1["hidden4"]["w"] - p["hidden4"]["w"]).max()) > 0   # it learned
    # the padding is untouched: every masked-off weight is still exactly 0
    for layer, leaves in mask.items():
        for name, m in leaves.items():
            assert float(jnp.abs(pw1[layer][name] * (1 - m)).max()) == 0.0


def test_a_padded_group_starts_from_each_points_own_network(tmp_path):
    text = ('base = 2\nseeds = [0, 4]\npad = true\nstages = "gesture_pretraining"\n'
            '[overrides]\nnetwork.filters = 2\n[axes]\nnetwork.hidden3 = [6, 9]\n'
            'network.hidden4_activation = ["sigmoid", "tanh"]\n')
    s = sweep.load_sweep(_write(tmp_path, text))
    (g,) = s.groups
    assert g.traced == {"widths", "activations"} and g.config.network.hidden3 == 9
    values = sweep_runner.group_values(s, g)["gesture_pretraining"]    # point-major
    assert values.network.widths[:, 0].tolist() == [6, 6, 6, 6, 9, 9, 9, 9]
    assert values.network.acts[:, 2].tolist() == [2, 2, 1, 1, 2, 2, 1, 1]  # sigmoid, tanh
    params = sweep_runner.group_params(s, g)
    narrow = data.init_params(s.configs[0], data.seed_keys([0, 4]))
    got = jax.tree.map(lambda a: a[:2], params)
    unpadded = jax.vmap(lambda q: padding.unpad_params(q, s.configs[0].network))(got)
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a, b), unpadded, narrow)


def test_padding_pays_only_when_it_saves_time():
    base = studies.study_config(2, "quick")
    narrow = dataclasses.replace(base, network=dataclasses.replace(base.network, hidden3=20))
    assert len(sweep.make_groups([narrow, base], 3, pad="auto")) == 1   # short: one compile
    long = [dataclasses.replace(c, main=dataclasses.replace(c.main, iterations=2_000_000))
            for c in (narrow, base)]
    assert len(sweep.make_groups(long, 3, pad="auto")) == 2     # long: padding costs more
    assert len(sweep.make_groups(long, 3, pad=True)) == 1
    assert len(sweep.make_groups([narrow, base], 3, pad=False)) == 2


@pytest.mark.parametrize("text, message", [
    ('base = 2\nsed = 1\n[axes]\nmain.eta_num = [0.1]\n', r"unknown field\(s\) \['sed'\]"),
    ('base = 2\n[axes]\nnetwork.hiden3 = [10]\n', "unknown field 'network.hiden3'"),
    ('base = 2\n[axes]\nmain.eta_num = []\n', "main.eta_num is empty"),
    ('base = 2\n[axes]\nnetwork.hidden3 = ["130"]\n', "expected int"),
    ('base = 2\n[axes]\nnetwork.filters = [7.5]\n', "expected int"),
    ('base = 2\n[axes]\nmain.eta_num = ["fast"]\n', "expected float"),
    ('base = 2\n[axes]\nnetwork.hidden3 = [0]\n', "network.hidden3: must be in"),
    ('base = 2\n[axes]\nnetwork.hidden4_activation = ["gelu"]\n', "must be one of"),
    ('base = 2\n[axes]\nmain.eta_num = 0.1\n', "must be a list"),
    ('base = 2\n', r"needs an \[axes\] table"),
    ('base = 9\n[axes]\nmain.eta_num = [0.1]\n', "unknown study"),
    ('base = 2\nscore = "speed"\n[axes]\nmain.eta_num = [0.1]\n', "unknown score"),
    ('base = 2\nstages = "warmup"\n[axes]\nmain.eta_num = [0.1]\n', "stages must name"),
    ('base = 2\nstages = "gesture_pretraining"\n[axes]\nmain.eta_num = [0.1]\n',
     "stage 'main' is not run"),
    ('base = 3\n[axes]\nmain.eta_num = [0.1]\n', "length search"),
    ('base = 2\nseeds = 0\n[axes]\nmain.eta_num = [0.1]\n', "seeds must be >= 1"),
])
def test_bad_sweep_files(tmp_path, text, message):
    with pytest.raises(JcountError, match=message):
        sweep.load_sweep(_write(tmp_path, text))


def test_missing_and_too_large(tmp_path):
    with pytest.raises(JcountError, match="does not exist"):
        sweep.load_sweep(tmp_path / "nope.toml")
    big = _write(tmp_path, 'base = 2\nseeds = 100\n[axes]\nnetwork.hidden3 = [50000, 100000]\n')
    with pytest.raises(JcountError, match=r"group 0 \(1 point x 100 seeds, Hidden 3 50000.*GB, more than"):
        sweep.run_sweep(big, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()      # refused before anything was written


def test_conv_bias_inits_share_a_program_and_keep_their_own_start():
    """calibration4's points differ in the conv biases' start (read by the initialisation
    alone) and the rendering (the scene's data): one program per rendering, and each run
    starts from its own point's biases."""
    from pathlib import Path
    from jcount.sweep import runner
    s = sweep.load_sweep(Path(__file__).parents[1] / "sweeps" / "calibration4.toml")
    s = s._replace(seeds=[8])
    assert [len(g.points) for g in s.groups] == [4, 4]
    for g in s.groups:
        assert len({s.configs[i].rendering for i in g.points}) == 1
    g = s.groups[0]
    biases = np.asarray(runner.group_params(s, g)["conv"]["b"])
    want = [s.configs[i].network.conv_bias_init for i in g.points]
    np.testing.assert_array_equal(biases, np.repeat(np.float32(want), 7).reshape(4, 7))


def test_kept_scores_by_hand():
    """"kept": per run, the mean over the evaluations at 50..500 of the lowest of
    pointing's gesture and recitation's and do-nothing's words; "kept_lowest" their
    lowest. Iteration 0 and evaluations past 500 are not read, nor any other skill,
    metric or test set."""
    from jcount.scene.skills import SKILLS
    from jcount.runfolder.metrics import METRICS, TEST_SETS
    from jcount.sweep.results import point_scores
    acc = np.ones((2, 13, len(TEST_SETS), len(SKILLS), 10, len(METRICS)))
    g, w = METRICS.index("gesture"), METRICS.index("number")
    acc[0, 0] = 0.0                                         # iteration 0: not read
    acc[0, 12] = 0.0                                        # iteration 600: not read
    acc[0, 1, 0, SKILLS.index("pointing"), :, g] = 0.2      # at 50
    acc[0, 2, 0, SKILLS.index("recitation"), :5, w] = 0.0   # at 100: half the numerosities
    acc[0, 3, 0, SKILLS.index("pointing"), :, w] = 0.0      # pointing's words: not kept
    acc[0, 4, 0, SKILLS.index("count_point"), :, :] = 0.0   # skills 4-6: never scored
    acc[0, 5, 1, SKILLS.index("pointing"), :, g] = 0.0      # the close set: not read
    acc[1, 10, 0, SKILLS.index("do_nothing"), :, w] = 0.7   # at 500: the last one read
    metrics = {"main": {"accuracy": acc, "lengths": np.array([600, 600])}}
    kept = point_scores(metrics, ["main"], 50, "kept")
    np.testing.assert_allclose(kept, [(0.2 + 0.5 + 8) / 10, (9 + 0.7) / 10])
    np.testing.assert_allclose(point_scores(metrics, ["main"], 50, "kept_lowest"),
                               [0.2, 0.7])


def test_calibration5_scores_both_studies_from_one_pretraining():
    """Its points: the trigger on-value (a program each) x the recitation start's
    head-first length (a traced value: one ramped program) x Study 1's and Study 2's
    main skills, which share each point's pre-training."""
    from pathlib import Path
    s = sweep.load_sweep(Path(__file__).parents[1] / "sweeps" / "calibration5.toml")
    assert len(s.points) == 12 and len(s.groups) == 6
    assert len({c.pretraining_key() for c in s.configs}) == 6
    for g in s.groups:
        warmups = {s.configs[i].pretraining[1].shared_warmup for i in g.points}
        assert warmups == {0, 300} and g.config.pretraining[1].shared_warmup == 300
    assert {c.main.iterations for c in s.configs} == {500}


@pytest.mark.slow
def test_pretrainings_from_the_cache_equal_their_studies(swept, tmp_path):
    """``pretraining = "cache"``: points whose pre-trainings differ (a traced rate) each
    take theirs from the cache, trained there once per distinct pre-training, and only
    the main training runs in the group's program: each run's pre-training is its
    study's, bit for bit; its main training its study's (a program of 4 runs against
    one of 2: equal up to float32 rounding where the runs interact, here bit for bit)."""
    text = BASE.replace("seeds = [1]", "seeds = [0, 1]").replace(
        'score = "counting"', 'score = "counting"\npretraining = "cache"') + """
network.filters = 2
[axes]
recitation_pretraining.eta_num = [0.002, 0.004]
"""
    path = _write(tmp_path, text)
    s = sweep.load_sweep(path)
    (g,) = s.groups
    assert not sweep.shares_pretraining(s, g)
    assert sweep_runner.cached_pretraining(s, g)
    assert len(sweep_runner.pretraining_configs(s, g)) == 2
    sweep.run_sweep(path, tmp_path / "out", progress=False)
    with np.load(tmp_path / "out" / "groups" / "g0.npz") as z:
        got = {k: z[k] for k in z.files}
    for point in (0, 1):
        run.run_study(s.configs[point], [0, 1], tmp_path / f"alone{point}", progress=False)
        with np.load(tmp_path / f"alone{point}" / "metrics.npz") as z:
            for seed in (0, 1):
                for stage in ("gesture_pretraining", "recitation_pretraining"):
                    np.testing.assert_array_equal(got[f"{stage}/accuracy"][2 * point + seed],
                                                  z[f"{stage}/accuracy"][seed])
                np.testing.assert_allclose(got["main/loss"][2 * point + seed],
                                           z["main/loss"][seed], rtol=1e-4)
    with pytest.raises(JcountError, match="pretraining must be one of program, cache"):
        sweep.load_sweep(_write(tmp_path, text.replace('"cache"', '"disk"')))
