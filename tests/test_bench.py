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



def test_bytes_of_the_plain_path_by_hand():
    """``cost.bytes_per_iteration`` on a tiny network, its terms worked out by hand: the
    parameters (SGD: weights read by the forward pass and the one pull, the gradient
    written and read, the parameters read and written; Adam per loss: two pulls, each with
    its gradient and its m and v), and each step's frame and recurrence, the backward
    twice the forward."""
    import dataclasses
    from jcount import studies
    from jcount.engine import cost
    cfg = studies.study_config(2, "paper")
    net = dataclasses.replace(cfg.network, filters=1, hidden3=2, hidden4=3)
    sgd = dataclasses.replace(cfg, network=net, optimizer="sgd", momentum=0.0)
    flat = 19 * 66                                   # the 38 x 132 map pooled by 2, 1 filter
    n = (9 + 1) + (flat * 2 + 2) + (4 * 3 + 3 * 3 + 3) + (3 * 11 + 11) + (3 * 7 + 7)
    assert cost.n_params(net) == n
    frame = 40 * 134 + 2 * flat + 2 * 2                    # image, cells, Hidden 3
    step = frame + 2 * (3 + 11 + 7)                         # and Hidden 4, the outputs
    forward = 2 * 15 * step                                 # 2 sequences of 15 steps
    assert cost.bytes_per_iteration(sgd, 2, "plain") == 4 * (6 * n + 3 * forward)
    adam = dataclasses.replace(sgd, optimizer="adam")
    assert cost.bytes_per_iteration(adam, 2, "plain") == 4 * (17 * n + 3 * forward)
    # where the number loss does not train, Adam pulls once
    assert cost.bytes_per_iteration(adam, 2, "plain", train_number=False) == \
        4 * (10 * n + 3 * forward)
    # the fast paths move less than the plain one at the paper's network and batch
    b = {p: cost.bytes_per_iteration(cfg, 60, p) for p in ("plain", "variants", "local")}
    assert b["local"] < b["variants"] < b["plain"]


def test_roofline_is_the_lower_of_the_two_bounds():
    from jcount.engine import cost
    assert cost.roofline(10.0, 5.0, 100.0, 20.0) == {"it_per_s": 4.0, "bound": "memory",
                                                     "flop_per_byte": 2.0}
    assert cost.roofline(10.0, 5.0, 30.0, 20.0) == {"it_per_s": 3.0, "bound": "compute",
                                                    "flop_per_byte": 2.0}


def test_the_table_shows_each_rows_distance_to_its_roofline():
    """A row's bytes, intensity, roofline and its share of it, in the table; a committed
    bench from before the roofline still renders (its columns empty)."""
    result = json.loads((Path(__file__).parents[1] / "results/bench/paper/bench.json")
                        .read_text())
    row = dict(result["training"][0], gb_per_seed_it=0.1044, flop_per_byte=2.64,
               roofline_seed_it_per_s=150.0, bound="memory", of_roofline=0.4)
    result["machine"]["bandwidth_gb_per_s"] = {"1": 10.0, "all": 15.7}
    table = bench.format_table(dict(result, training=[row] + result["training"][1:]))
    assert "| 0.1044 | 2.64 | 150.0 (memory) | 0.40 |" in table
    assert "10.0 GB/s on one device, 15.7 GB/s on all" in table
