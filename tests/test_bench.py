"""``jcount bench``'s projection of the whole paper: its counting of the protocol's work,
by hand, with every chunk timed at one made-up rate (no program runs); and its table
beside the timed ``jcount paper``; its PyTorch loop's update against jcount's."""
import json
from pathlib import Path

import pytest

from jcount import bench, studies
from helpers import SMALL


def test_the_paper_projection_counts_the_protocol(monkeypatch):
    many, its, rate = 30, 4, 100.0            # every stage at 100 seed-iterations a second
    monkeypatch.setattr(bench, "_time_chunk", lambda cfg, stage, n, path, repeats:
                        (0.0, n * its / rate))
    q = bench.protocol_projection(many, its, evaluation_s=2.0)
    s = q["stages"]
    # (iterations x 30 seeds / 100) s; evaluations: every 50th iteration and 0, plus close
    # and far at the end; Study 3: the 8 coarse lengths (9000 iterations in all) and its
    # chosen length again (counted as the longest, 2000), each length's end on all three
    # sets, then the chosen one's 41 points on all three
    assert {k: (v["training_s"], v["evaluations"]) for k, v in s.items()} == {
        "gesture_pretraining": (600, 43), "recitation_pretraining": (300, 23),
        "study1": (600, 43), "study2": (600, 43), "study3": (3300, 3 * 8 + 3 * 41)}
    assert q["training"] == 5400 and q["evaluation"] == 2 * 299
    assert q["seconds"] == 5400 + 598


def test_the_table_shows_the_timed_paper_beside_the_projection(tmp_path, monkeypatch):
    result = json.loads((Path(__file__).parents[1] / "results/bench/paper/bench.json")
                        .read_text())               # a committed bench, projection included
    timed = tmp_path / "paper.json"
    timed.write_text('{"wall_s": {"pretraining": 900, "study1": 60, "study3": 3000}}')
    monkeypatch.setattr(bench, "MEASURED_PAPER", str(timed))
    assert (f"measured ({timed}): pretraining 15.0 min, study1 1.0 min, study3 50.0 min, "
            "total 66.0 min") in bench.format_table(result)
    monkeypatch.setattr(bench, "MEASURED_PAPER", str(tmp_path / "none.json"))
    table = bench.format_table(result)
    assert "projected whole paper" in table and "measured" not in table


def test_the_pytorch_loop_makes_jcounts_update():
    """The bench's PyTorch loop of the calibrated training (teacher-forced frames in one
    batch, one torch Adam per loss) from jcount's parameters on the same batch: the same
    two losses and the same first update of every layer, to float32 rounding (Adam's
    first step is about eta * sign(g), so a gradient's rounding near 0 moves its entry of
    the step by up to about eta * |dg| / epsilon: 1e-3 of the layer's largest step bounds
    that for these sizes). Runs where the bench extra (torch) is installed."""
    pytest.importorskip("torch")
    from jcount.bench import bench_torch
    cfg = studies.study_config(2, "quick", network=SMALL)
    assert (cfg.feedback, cfg.optimizer) == ("teacher", "adam")    # the calibrated loop
    r = bench_torch.check(cfg, encoder="plain")
    assert r["number_loss"] < 1e-5 and r["gesture_loss"] < 1e-5
    assert set(r["step"]) == {"conv.w", "conv.b", "hidden3.w", "hidden3.b", "hidden4.w",
                              "hidden4.u", "hidden4.b", "number.w", "number.b",
                              "gesture.w", "gesture.b"}
    assert max(r["step"].values()) < 1e-3, r["step"]
