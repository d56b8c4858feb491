"""The validated config: the paper's values, errors that name the field, TOML round trip."""
import dataclasses

import pytest

from jcount import JcountError, config, studies
from jcount.config import Config, NetworkConfig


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
    assert s3.extra_sets_every_point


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
    (dict(reduction="median"), "reduction"),
    (dict(eval_every=0), "eval_every"),
    (dict(scale="huge"), "scale"),
    (dict(test_batches=-1), "test_batches"),
])
def test_bad_values_name_their_field(change, field):
    with pytest.raises(JcountError, match=f"config {field}"):
        dataclasses.replace(studies.study_config(2, "paper"), **change)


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
