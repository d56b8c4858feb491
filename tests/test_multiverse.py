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
