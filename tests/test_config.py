"""The validated config: the paper's values, errors that name the field, TOML round trip."""
import dataclasses
import pathlib

import pytest

from jcount import JcountError, config, studies
from jcount.config import Config, NetworkConfig
from helpers import searching


def test_defaults_are_the_papers_table_1():
    cfg = studies.study_config(2, "paper")
    net = cfg.network
    assert (net.filters, net.kernel, net.hidden3, net.hidden4, net.pool) == (7, 3, 130, 135, 2)
    gesture, recitation = cfg.pretraining
    assert gesture.skills == ("do_nothing", "pointing") and gesture.iterations == 2000
    assert gesture.eta_gest == 0.004 and not gesture.train_number
    assert recitation.skills == ("do_nothing", "pointing", "recitation")
    assert (recitation.iterations, recitation.eta_num, recitation.eta_gest) == (1000, 0.002,
                                                                                0.001)
    assert (cfg.main.iterations, cfg.main.eta_num, cfg.main.eta_gest) == (2000, 0.001, 0.002)
    assert cfg.main.n_sub_batches == 6 and cfg.test_batches == 50
    assert studies.study_config(1, "paper").main.skills == (
        "do_nothing", "pointing", "recitation", "count_point")
    s3 = studies.study_config(3, "paper").main
    assert s3.n_sub_batches == 4 and s3.schedule == ((0.4, 0.0, 0.6), (0.81, 0.09, 0.10))
    assert s3.extra_sets_every_point and s3.search.curves == "chosen"


def test_pretraining_is_shared_by_the_studies():
    keys = {studies.study_config(s, "paper").pretraining_key() for s in (1, 2, 3)}
    assert len(keys) == 1
    assert studies.pretraining_config("paper").pretraining_key() in keys
    assert studies.study_config(1, "quick").pretraining_key() not in keys
    other = studies.study_config(1, "paper", reduction="mean")
    assert other.pretraining_key() not in keys


@pytest.mark.parametrize("change, field", [
    (dict(network=NetworkConfig(filters=0)), "network.filters"),
    (dict(network=NetworkConfig(kernel=41)), "network.kernel"),
    (dict(network=NetworkConfig(hidden3=2.5)), "network.hidden3"),
    (dict(network=NetworkConfig(conv_activation="gelu")), "network.conv_activation"),
    (dict(network=NetworkConfig(conv_bias_init=float("nan"))), "network.conv_bias_init"),
    (dict(network=NetworkConfig(conv_bias_init=True)), "network.conv_bias_init"),
    (dict(network=NetworkConfig(trigger_init_scale=-1.0)), "network.trigger_init_scale"),
    (dict(network=NetworkConfig(trigger_init_scale=float("inf"))),
     "network.trigger_init_scale"),
    (dict(reduction="median"), "reduction"),
    (dict(eval_every=0), "eval_every"),
    (dict(scale="huge"), "scale"),
    (dict(test_batches=-1), "test_batches"),
])
def test_bad_values_name_their_field(change, field):
    with pytest.raises(JcountError, match=f"config {field}"):
        dataclasses.replace(studies.study_config(2, "paper"), **change)


def test_conv_bias_init_starts_the_conv_biases_and_keeps_old_digests(tmp_path):
    import jax
    from jcount.model import network
    moved = studies.study_config(2, "paper")
    assert moved.network.conv_bias_init == -0.2      # calibration4's choice, the default
    cfg = config.before_phase5(dataclasses.replace(
        moved, network=NetworkConfig(conv_bias_init=0.0)))
    # 0.0 is the value before the knob existed: the digests are those of before (Study 2
    # at paper scale as committed before the calibration's fourth phase), and the key
    # leaves the field out; -0.2 keys other networks
    assert cfg.digest() == "90c83f1892ec4480"
    assert "conv_bias_init" not in cfg._keyed()["network"]
    assert moved.pretraining_key() != cfg.pretraining_key()
    assert moved.digest() != cfg.digest()
    # a dict or a file reads back as the config it was, at 0.0 too (not at the default)
    for c in (cfg, moved):
        assert config.from_dict(c.to_dict()) == c
        (tmp_path / "c.toml").write_text(config.to_toml(c))
        assert config.load_toml(tmp_path / "c.toml") == c
    # the values before the calibration start the conv biases at 0.0
    assert Config(**config.UNCALIBRATED).network.conv_bias_init == 0.0
    uncalibrated = pathlib.Path(studies.__file__).parent / "uncalibrated2.toml"
    assert studies.study_config(str(uncalibrated)).network.conv_bias_init == 0.0
    p0 = network.init_params(jax.random.key(0), cfg.network)
    p1 = network.init_params(jax.random.key(0), moved.network)
    assert (p1["conv"]["b"] == -0.2).all() and (p0["conv"]["b"] == 0).all()
    for layer in p0:                      # nothing else moves
        for leaf in p0[layer]:
            if (layer, leaf) != ("conv", "b"):
                assert (p0[layer][leaf] == p1[layer][leaf]).all()


def test_bad_stages_name_their_field():
    cfg = studies.study_config(3, "paper")
    bad = {
        "skills": dataclasses.replace(cfg.main, skills=("pointing", "juggling")),
        "iterations": dataclasses.replace(cfg.main, iterations=1025),
        "eta_num": dataclasses.replace(cfg.main, eta_num=float("nan")),
        "eta_gest": dataclasses.replace(cfg.main, eta_gest=-0.1),
        "schedule": dataclasses.replace(cfg.main, schedule=((0.5, 0.5, 0.5), (1, 0, 0))),
    }
    for name, stage in bad.items():
        with pytest.raises(JcountError, match=rf"main \(main\)\.{name}"):
            dataclasses.replace(cfg, main=stage)
    with pytest.raises(JcountError, match="sum to 1"):
        dataclasses.replace(cfg, main=bad["schedule"])
    with pytest.raises(JcountError, match="unknown skill 'juggling'"):
        dataclasses.replace(cfg, main=bad["skills"])


def test_unknown_study_and_scale():
    with pytest.raises(JcountError, match="unknown study 4"):
        studies.study_config(4)
    with pytest.raises(JcountError, match="unknown scale 'huge'"):
        studies.study_config(1, "huge")


def test_toml_round_trip(tmp_path):
    for s in (1, 2, 3):
        cfg = studies.study_config(s, "quick")
        path = tmp_path / f"s{s}.toml"
        path.write_text(config.to_toml(cfg))
        back = config.load_toml(path)
        assert back == cfg and back.digest() == cfg.digest()


def test_toml_errors(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('reduction = "sum"\ncolour = "blue"\n')
    with pytest.raises(JcountError, match=r"unknown field\(s\) \['colour'\]"):
        config.load_toml(path)
    path.write_text("[network]\nfilters = 'seven'\n")
    with pytest.raises(JcountError, match="network.filters.*integer"):
        config.load_toml(path)
    path.write_text("this is = = not toml")
    with pytest.raises(JcountError, match="not valid TOML"):
        config.load_toml(path)
    with pytest.raises(JcountError, match="does not exist"):
        config.load_toml(tmp_path / "missing.toml")
    assert Config().stages == ()


def test_length_search_is_validated():
    cfg = studies.study_config(3, "paper")
    assert cfg.main.run_lengths == tuple(range(250, 2001, 250))
    assert cfg.main.search == config.LengthSearch(tuple(range(250, 2001, 250)), refine=50,
                                                  per_program=2, curves="chosen")
    assert studies.study_config(2, "paper").main.run_lengths == (2000,)
    bad = {
        "length of 0": ((0, 2000), "must be in 1..", cfg.main),
        "not a multiple": ((1025, 2000), "multiple of eval_every", cfg.main),
        "unsorted": ((2000, 1050), "distinct and increasing", cfg.main),
        "short": ((1050, 1500), r"longest length \(1500\) must equal iterations", cfg.main),
        "too coarse to refine": ((1950, 2000), r"must be finer than the coarse "
                                               r"lengths' smallest gap \(50\), got 50",
                                 cfg.main),
        "no schedule": ((1000, 2000), "needs a schedule",
                        studies.study_config(2, "paper").main),
        "none": ((), "a length search needs lengths", cfg.main),
    }
    for name, (lengths, message, main) in bad.items():
        with pytest.raises(JcountError, match=rf"main \(main\)\.search\.\w+: .*{message}"):
            searching(cfg, main, lengths=lengths)
    for refine, message in ((25, "must be a multiple of eval_every"), (-50, "must be in 0..")):
        with pytest.raises(JcountError, match=rf"main \(main\)\.search\.refine: {message}"):
            searching(cfg, refine=refine)
    with pytest.raises(JcountError, match="search.refine: refines a length search: needs at "
                                          "least two lengths"):
        searching(cfg, lengths=(2000,))
    with pytest.raises(JcountError, match=r"search.per_program: must be in 0\.\."):
        searching(cfg, per_program=-1)
    with pytest.raises(JcountError, match=r"search.curves: must be one of \['all', "
                                          r"'chosen'\], got 'some'"):
        searching(cfg, curves="some")
    with pytest.raises(JcountError, match=r"search.strategy: must be one of \['grid', "
                                          r"'bisect'\], got 'binary'"):
        searching(cfg, strategy="binary")


def test_length_search_digests_as_the_stage_fields_it_was():
    """The search's fields were the stage's own: a config file from before the table
    (``lengths``, ``refine``, ``lengths_per_program``, ``search_curves`` in ``[main]``)
    reads into it, and the digests see them where they were, each at its value from
    before it existed left out, so every digest is what it was."""
    cfg = studies.study_config(3, "paper")
    flat = cfg.to_dict()
    search = flat["main"].pop("search")
    flat["main"].update(lengths=search["lengths"], refine=search["refine"],
                        lengths_per_program=search["per_program"],
                        search_curves=search["curves"])
    assert config.from_dict(flat) == cfg
    assert cfg._keyed()["main"] == flat["main"]
    assert config.hash_of(flat) == cfg.digest()
    plain = searching(cfg, refine=0, per_program=0, curves="all")
    assert set(plain._keyed()["main"]) == set(flat["main"]) - {
        "refine", "lengths_per_program", "search_curves"}
    # a stage without a search: the digests see none of the four fields
    pre = cfg._keyed()["pretraining"][0]
    assert not {"search", "lengths", "refine", "lengths_per_program", "search_curves"} & set(pre)
    with pytest.raises(JcountError, match=r"main: a length search is its \[search\] table"):
        config.from_dict({**flat, "main": {**flat["main"], "search": search}})
    with pytest.raises(JcountError, match=r"main.search: unknown field\(s\) \['length'\]"):
        config.from_dict({**flat, "main": {**cfg.to_dict()["main"], "search": {"length": 1}}})


def test_a_search_without_lengths_is_none(tmp_path):
    """``search = {}`` (as a file extending Study 3 writes to train one length) or a
    table of lengths ``[]`` and defaults is no search; a config with a search reads back
    from its TOML the same."""
    cfg = studies.study_config(3, "paper")
    main = cfg.to_dict()["main"]
    for table in ({}, {"lengths": []}):
        d = cfg.to_dict()
        d["main"] = dict(main, search=table, iterations=2000)
        assert config.from_dict(d).main.search is None
    (tmp_path / "c.toml").write_text(config.to_toml(cfg))
    assert config.load_toml(tmp_path / "c.toml") == cfg


def _study_file(tmp_path, text):
    path = tmp_path / "mine.toml"
    path.write_text(text)
    return path


MAIN = """study = 2
[main]
skills = ["do_nothing", "count_point"]
iterations = 100
eta_num = 0.001
eta_gest = 0.002
"""


def test_study_files_load_and_name_their_errors(tmp_path):
    cfg = studies.study_config(_study_file(tmp_path, MAIN + "[quick]\nmain = 50\n"), "quick")
    assert cfg.study == 2 and cfg.main.skills == ("do_nothing", "count_point")
    assert cfg.main.iterations == 50 and cfg.test_batches == 20
    assert cfg.pretraining == studies.study_config(2, "quick").pretraining
    net = studies.study_config(_study_file(tmp_path, MAIN + "[network]\nhidden4 = 20\n"))
    assert net.network.hidden4 == 20 and net.main.iterations == 100
    cases = [
        (MAIN.replace('"count_point"', '"count_backwards"'),
         "unknown skill 'count_backwards'"),
        (MAIN + 'schedule = [[0.5, 0.5, 0.5], [1, 0, 0]]\n', "must sum to 1"),
        (MAIN + 'lengths = [0, 100]\nschedule = [[1, 0, 0], [1, 0, 0]]\n',
         r"lengths: must be in 1\.\."),
        (MAIN.replace("study = 2", "study = 7"), "unknown study 7"),
        (MAIN.replace("study = 2\n", ""), "needs `study"),
        (MAIN + "[quick]\nmian = 5\n", r"\[quick\]: unknown field\(s\) \['mian'\]"),
        ("colour = 1\n" + MAIN, r"unknown field\(s\) \['colour'\]"),
        ("study = 1\n", r"needs a \[main\] table"),
        ("study = = 1", "not valid TOML"),
    ]
    for text, message in cases:
        with pytest.raises(JcountError, match=message):
            studies.study_config(_study_file(tmp_path, text), "paper")
    with pytest.raises(JcountError, match="does not exist"):
        studies.study_config(tmp_path / "nowhere.toml")


def test_every_config_field_declares_its_role():
    """Each field of every config class says its role (config.knob), and every list the
    code reads is derived from those: the pre-training key a deny-list (a new field is
    in it unless it says it cannot touch a pre-trained network)."""
    import dataclasses
    from jcount import config as config_mod
    from jcount.config import LengthSearch, NetworkConfig, StageConfig
    from jcount.engine import programs
    for cls in (Config, NetworkConfig, StageConfig, LengthSearch):
        for f in dataclasses.fields(cls):
            assert f.metadata.get("role") in config_mod.ROLES, (cls.__name__, f.name)
    assert config_mod.NOT_PRETRAINING == ("main", "study", "scale")
    assert programs.VALUE_FIELDS is config_mod.VALUES
    assert set(config_mod.VALUES["stage"]) == {"iterations", "eta_num", "eta_gest",
                                               "shared_warmup", "head_warmup"}
    assert set(config_mod.INIT_ONLY) == {"conv_bias_init", "trigger_init_scale"}
    # a field that touches the pre-training and is new to the key changes it
    cfg = Config()
    for change in ({"rendering": "bright"}, {"eval_every": 25}, {"targets": "range"}):
        assert dataclasses.replace(cfg, **change).pretraining_key() != cfg.pretraining_key()
    assert dataclasses.replace(cfg, study=2, scale="quick").pretraining_key() \
        == cfg.pretraining_key()


def test_before_phase5_pins_the_stage_starts_knobs():
    """The evidence experiments from before calibration phase 5 measure what they did,
    whatever today's defaults: the trigger's on-value 1 and no head-first start."""
    from jcount.config import before_phase5, with_stage_fields
    cfg = before_phase5(studies.study_config(2, "paper"))
    assert cfg.network.trigger_value == 1.0
    assert [s.shared_warmup for s in cfg.stages] == [0, 0, 0]
    moved = with_stage_fields(cfg, {"recitation_pretraining": {"shared_warmup": 300},
                                    "main": {"head_warmup": 50}})
    assert [(s.shared_warmup, s.head_warmup) for s in moved.stages] == [(0, 0), (300, 0),
                                                                        (0, 50)]
    assert before_phase5(moved).pretraining_key() == cfg.pretraining_key()
