"""``jcount bench``'s projection of the whole paper: its counting of the protocol's work,
by hand, with every chunk timed at one made-up rate (no program runs); and its table
beside the timed ``jcount paper``; the bounds its PyTorch loop's update is held to."""
import json
from pathlib import Path

from jcount import bench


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


def test_the_pytorch_check_names_what_disagrees():
    """``jcount bench`` refuses to time a PyTorch loop whose first update is not
    jcount's (``bench_torch.verify``, run by the bench wherever torch is installed): a
    result within the bounds passes, and a loss, a layer's step or a missing layer
    outside them is named."""
    from jcount.bench import bench_torch
    good = {"number_loss": 3e-7, "gesture_loss": 1e-6,
            "step": dict.fromkeys(bench_torch.LAYERS, 5e-4)}
    assert bench_torch.disagreements(good) == []
    bad = dict(good, gesture_loss=2e-5, step=dict(good["step"], **{"hidden4.u": 0.02}))
    del bad["step"]["conv.b"]
    wrong = bench_torch.disagreements(bad)
    assert len(wrong) == 3
    assert wrong[0].startswith("gesture_loss differs by 2e-05")
    assert "not [" in wrong[1] and wrong[2].startswith("hidden4.u's step differs by 0.02")

