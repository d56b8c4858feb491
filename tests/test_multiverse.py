"""A multiverse file (jcount/multiverse/spec.py): the committed one's universes, a grid,
and every kind of bad file refused with its problem named, before anything trains."""
from pathlib import Path

import pytest

from jcount import JcountError, studies
from jcount.findings.effects import RULES
from jcount.findings.report import FINDINGS
from jcount.multiverse.spec import load_multiverse

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "sweeps" / "multiverse.toml"
RULES_TOML = COMMITTED.read_text()[COMMITTED.read_text().index("[verdicts.best]"):]


def _write(tmp_path, text, rules=RULES_TOML):
    path = tmp_path / "m.toml"
    path.write_text(text + "\n" + rules)
    return path


def test_the_committed_multiverse():
    m = load_multiverse(COMMITTED)
    assert m.scale == "paper" and m.seeds == list(range(30))
    assert [u.default for u in m.universes].count(True) == 1
    assert m.universes[0].name == "defaults" and m.universes[0].default
    knobs = {k for u in m.universes for k in u.knobs}
    assert len(knobs) >= 3 and len(m.universes) >= 6
    assert set(m.rules) == set(FINDINGS)
    # the file's rules are the defaults' but for the children's margin it states
    assert {f: r for f, r in m.rules.items() if f != "children"} == {
        f: r for f, r in RULES.items() if f != "children"}
    # each universe's knobs reach its pre-training and its three studies alike
    bright = next(u for u in m.universes if u.name == "bright")
    assert bright.pretraining.rendering == "bright"
    assert {c.rendering for c in bright.configs.values()} == {"bright"}
    assert bright.configs[3].main.search == studies.study_config(3, "paper").main.search


def test_a_grid_is_every_combination(tmp_path):
    m = load_multiverse(_write(tmp_path, '''seeds = [3, 4]
scale = "quick"
[axes]
"network.trigger_value" = [1.0, 10.0]
reduction = ["sum", "mean"]'''))
    assert [u.knobs for u in m.universes] == [
        {"network.trigger_value": 1.0, "reduction": "sum"},
        {"network.trigger_value": 1.0, "reduction": "mean"},
        {"network.trigger_value": 10.0, "reduction": "sum"},
        {"network.trigger_value": 10.0, "reduction": "mean"}]
    assert [u.default for u in m.universes] == [False, False, True, False]
    assert m.universes[1].configs[2].reduction == "mean"
    assert m.universes[1].configs[1].network.trigger_value == 1.0


@pytest.mark.parametrize("text, rules, named", [
    ("colour = 1\n[[universe]]", RULES_TOML, "unknown field(s) ['colour']"),
    ("[axes]\nreduction = ['sum']\n[[universe]]\nname = 'x'", RULES_TOML, "one of them"),
    ("[[universe]]\nname = 'a'\n[[universe]]\nname = 'a'", RULES_TOML, "named 'a'"),
    ("[[universe]]\n'main.skills' = ['pointing']", RULES_TOML, "main.skills"),
    ("[[universe]]\n'network.colour' = 1", RULES_TOML, "unknown field 'network.colour'"),
    ("[[universe]]\nreduction = 3", RULES_TOML, "expected str"),
    ("[[universe]]\nreduction = 'median'", RULES_TOML, "reduction"),
    ("seeds = 1\n[[universe]]", RULES_TOML, "seeds must be >= 2"),
    ("[gate]\nkept = 2\n[[universe]]", RULES_TOML, "[gate] kept = 2"),
    ("[[universe]]", "", "states no rule for best"),
    ("[[universe]]", RULES_TOML.replace('test = "greater"', 'test = "bigger"', 1),
     "'bigger'"),
    ("[[universe]]", RULES_TOML.replace("margin = 0.05", "margin = 5", 1), "margin"),
])
def test_a_bad_file_is_refused_naming_its_problem(tmp_path, text, rules, named):
    with pytest.raises(JcountError, match="multiverse") as e:
        load_multiverse(_write(tmp_path, text, rules))
    assert named in str(e.value)


def test_the_gate_reads_the_preconditions_alone():
    """On the committed Study 1 and 2 (today's defaults, seeds 0-29): their pre-training's
    readings, and "kept" from the raw metrics by explicit index: the sets' first (all),
    each skill's per-sequence metric, the evaluations at 50..500."""
    import numpy as np

    from jcount.findings import analysis
    from jcount.multiverse import gate
    from jcount.multiverse.spec import Gate
    runs = {n: analysis.load_run(ROOT / f"results/study{n}") for n in (1, 2)}
    kept = {}
    for n, run in runs.items():
        with np.load(ROOT / f"results/study{n}/metrics.npz") as z:
            acc, skills, metrics = z["main/accuracy"], list(z["skills"]), list(z["metrics"])
            its = z["main/iterations"]
        at = acc[:, (its > 0) & (its <= 500)][:, :, 0]      # [seed, eval, skill, n, metric]
        low = np.min([at[:, :, skills.index(s), :, metrics.index(m)].mean(-1)
                      for s, m in (("pointing", "gesture"), ("recitation", "number"),
                                   ("do_nothing", "number"))], axis=0)
        kept[n] = gate.kept(run)
        assert kept[n] == pytest.approx(low.mean(), abs=1e-6)
    pre = gate.pretraining_readings(runs[1])
    assert list(pre) == ["gesture_pretraining", "recitation_pretraining"]
    verdict = gate.judge_gate(Gate(), pre, kept)
    ok = {c["what"]: c["ok"] for c in verdict["checks"]}
    assert len(ok) == 7 and verdict["admissible"] == all(ok.values())
    strict = gate.judge_gate(Gate(kept=0.99), pre, kept)
    assert not strict["admissible"]
    assert [c["ok"] for c in strict["checks"]][:-1] == [c["ok"] for c in verdict["checks"]][:-1]


def test_readings_by_hand():
    from jcount.multiverse.gate import readings
    r = readings([1.0, 0.8, 0.95], [1, 1, 0.5], [1, 1, 1])
    assert r["pointing"] == pytest.approx(0.9166667) and r["pointing_lowest_seed"] == 0.8
    assert r["seeds_below_0_90"] == 1 and r["recitation"] == pytest.approx(2.5 / 3)


@pytest.mark.slow
def test_a_tiny_multiverse(cache, tmp_path, monkeypatch):
    """Two universes of the tiny network and two seeds: the second gated out (its gate's
    verdict forced: the tiny networks meet no precondition, the gate's own reading is
    the test above). The admissible one's studies are those studies run alone, bit for
    bit; the other is listed with its gate, has no Study 3 and judges no finding; a
    second run keeps every folder and writes the same result."""
    import dataclasses
    import sys

    import numpy as np

    from jcount.multiverse import runner
    from jcount.multiverse.spec import Gate, Multiverse, Universe
    from jcount.studies import paper, run as run_mod
    sys.path.insert(0, str(Path(__file__).parent))
    from helpers import tiny

    def universe(name, **knobs):        # Study 3 at one length: the runner's, not the search's
        # (a traced knob: the two universes share every program)
        configs = {n: dataclasses.replace(tiny(study=n, lengths=()), **knobs)
                   for n in (1, 2, 3)}
        pre = dataclasses.replace(configs[1], main=None)
        return Universe(name, knobs, pre, configs, not knobs)
    mv = Multiverse("tiny", "two tiny universes", "quick", [0, 1],
                    [universe("a"), universe("b", rate_scale=1.5)], Gate(0, 0, 0, 0),
                    RULES)
    path = tmp_path / "tiny.toml"
    path.write_text("# the test's universes are built in the test\n")
    real = runner.gate_mod.judge_gate
    calls = []

    def second_fails(*args):
        v = real(*args)
        calls.append(v)
        return dict(v, admissible=len(calls) % 2 == 1)
    monkeypatch.setattr(runner.gate_mod, "judge_gate", second_fails)
    out = tmp_path / "out"
    result = runner.run_multiverse(mv, path, out, progress=False)
    names = paper.folder_names("quick")
    a, b = (runner.universe_dir(out, n) for n in ("a", "b"))
    assert [u["admissible"] for u in result["universes"]] == [True, False]
    assert (a / names[3] / "summary.json").exists() and not (b / names[3]).exists()
    assert (a / "report.md").exists()
    for row in result["findings"]:
        assert row["holds_in"][1] == 1 and [v["universe"] for v in row["verdicts"]] == ["a"]
    alone = tmp_path / "alone"
    run_mod.run_study(mv.universes[0].configs[1], [0, 1], alone, progress=False)
    with np.load(alone / "metrics.npz") as x, np.load(a / names[1] / "metrics.npz") as y:
        assert x.files == y.files
        for k in x.files:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    text = (out / "report.md").read_text()
    assert "| b | `rate_scale` = 1.5 |" in text and "**no**" in text
    assert (out / "figures" / "curve-study3.png").exists()
    before = {p: p.stat().st_mtime_ns for p in out.rglob("metrics.npz")}
    again = runner.run_multiverse(mv, path, out, progress=False)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("metrics.npz")} == before
    assert again["findings"] == result["findings"]
    path.write_text("# another file\n")
    with pytest.raises(JcountError, match="another multiverse file"):
        runner.run_multiverse(mv, path, out, progress=False)
