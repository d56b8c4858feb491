"""What a compiled program reads is declared in one place (``programs.Program`` and
``programs.RunValues``): a config change outside the declaration gives the same program,
a change to a declared static value another, and a change to a traced value only other
values; the digests are computed from one table (``config.BEFORE``), so every committed
result's digest is the one it was made with."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from jcount import studies
from jcount.config import BEFORE, Config, LengthSearch, NetworkConfig, from_dict
from jcount.engine import programs
from jcount.findings import analysis

RESULTS = Path(__file__).resolve().parent.parent / "results"


@pytest.fixture(scope="module")
def study3():
    return studies.study_config(3, "quick")


def test_fields_outside_the_program_leave_it_the_same(study3):
    """Labels, rates, lengths, the schedule's values, what only the initialisation reads
    and the test sets' size are not the program's: its ``Program`` (the compiled
    program's key) is equal, so it is the same compiled function."""
    stage = study3.main
    other_stage = dataclasses.replace(stage, name="other", eta_num=0.5, eta_gest=0.25,
                                      iterations=stage.iterations * 2,
                                      schedule=((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
                                      extra_sets_every_point=False,
                                      search=LengthSearch((50, 100), refine=50))
    other = dataclasses.replace(
        study3, study=1, scale="paper", rate_scale=7.0, test_batches=3,
        network=dataclasses.replace(study3.network, conv_bias_init=-0.5,
                                    trigger_init_scale=3.0))
    a = programs.program(study3, stage)
    b = programs.program(other, other_stage)
    assert a == b and hash(a) == hash(b)
    assert programs.make_chunk(a) is programs.make_chunk(b)


@pytest.mark.parametrize("change", [
    lambda c, s: (dataclasses.replace(c, reduction="mean"), s),
    lambda c, s: (dataclasses.replace(c, optimizer="sgd"), s),
    lambda c, s: (dataclasses.replace(c, feedback="closed"), s),
    lambda c, s: (dataclasses.replace(c, eval_every=25), s),
    lambda c, s: (dataclasses.replace(c, train_batches=7), s),
    lambda c, s: (dataclasses.replace(c, network=dataclasses.replace(c.network, hidden3=20)), s),
    lambda c, s: (dataclasses.replace(c, network=dataclasses.replace(
        c.network, hidden3_activation="relu")), s),
    lambda c, s: (c, dataclasses.replace(s, skills=("pointing",))),
    lambda c, s: (c, dataclasses.replace(s, schedule=None)),
    lambda c, s: (c, dataclasses.replace(s, puppet_errors=0.5)),
    lambda c, s: (c, dataclasses.replace(s, train_number=False, eta_num=0.0)),
])
def test_a_declared_static_value_makes_another_program(study3, change):
    cfg, stage = change(study3, study3.main)
    assert programs.program(cfg, stage) != programs.program(study3, study3.main)


def test_traced_activations_leave_them_out_of_the_program(study3):
    relu = dataclasses.replace(study3, network=dataclasses.replace(
        study3.network, hidden3_activation="relu"))
    traced = frozenset({"activations"})
    assert (programs.program(relu, relu.main, traced=traced)
            == programs.program(study3, study3.main, traced=traced))


def test_run_values_are_each_runs_config_values(study3):
    """The traced values of n runs: the config's own, one row per run, in the dtypes
    the program is compiled for; a length search's lengths seed-major."""
    stage = dataclasses.replace(study3.main, search=LengthSearch((100, 200)),
                                iterations=200)
    v = programs.run_values(study3, stage, 4)
    assert v.etas.shape == (4, 2) and v.etas.dtype == np.float32
    np.testing.assert_array_equal(v.etas[1], np.float32([stage.eta_num * study3.rate_scale,
                                                         stage.eta_gest * study3.rate_scale]))
    np.testing.assert_array_equal(v.lengths, [100, 200, 100, 200])
    np.testing.assert_array_equal(v.schedule[3], np.float32(stage.schedule))
    np.testing.assert_array_equal(v.network.acts[0], [0, 1, 2])     # relu, tanh, sigmoid
    np.testing.assert_array_equal(v.network.widths[2], [130, 135])
    assert v.closed_share.shape == (4,)
    both = programs.concat_values([v, programs.run_values(study3, stage, 2)])
    assert both.etas.shape == (6, 2) and both.network.acts.shape == (6, 3)


def test_digests_leave_out_a_field_at_its_value_from_before_it_existed():
    """At its ``BEFORE`` value a field is not in the digest (the config reads as before
    the field existed); at any other value it is. A config file always carries a field
    whose default has moved from that value, so it reads back the same."""
    at_zero = Config(network=NetworkConfig(conv_bias_init=0.0))
    assert "conv_bias_init" not in at_zero._keyed()["network"]
    assert at_zero.to_dict()["network"]["conv_bias_init"] == 0.0
    assert from_dict(json.loads(json.dumps(at_zero.to_dict()))).network.conv_bias_init == 0.0
    assert Config().digest() != at_zero.digest()
    d = Config().to_dict()
    assert "trigger_init_scale" not in d["network"]        # still its default
    assert "closed_share" not in d and "rendering" not in d
    assert set(BEFORE) == {"config", "network", "stage"}


def test_every_committed_result_keeps_its_digest():
    """Each committed run's ``summary.json`` names the digest of the config it was made
    with; its ``config.toml`` read today has that digest."""
    checked = 0
    for summary in sorted(RESULTS.rglob("summary.json")):
        d = json.loads(summary.read_text())
        if "config_digest" not in d or not (summary.parent / "config.toml").exists():
            continue
        cfg, _ = analysis.read_run_config(summary.parent / "config.toml")
        assert cfg.digest() == d["config_digest"], summary
        checked += 1
    assert checked >= 10
