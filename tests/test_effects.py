"""The effects that decide the findings (jcount/findings/effects.py): each test's
difference and interval against values worked out by hand, the verdicts of the stated
rules, "k of n", and the specification curve's joint test on cases whose answer is
known."""
import math

import numpy as np
import pytest
from scipy import stats

from jcount import JcountError
from jcount.findings import effects
from jcount.findings.effects import RULES, Rule


def test_student_difference_interval_and_d_by_hand():
    # a - b = 0.3; both variances 0.01, so the pooled SD is 0.1 and d = 3;
    # se = 0.1 sqrt(2/3); the 95 % t quantile at 4 df is 2.776445
    r = effects.student([0.8, 0.9, 1.0], [0.5, 0.6, 0.7])
    se = 0.1 * math.sqrt(2 / 3)
    assert r["diff"] == pytest.approx(0.3)
    assert r["d"] == pytest.approx(3.0)
    assert r["df"] == 4
    assert r["low"] == pytest.approx(0.3 - 2.776445 * se, abs=1e-6)
    assert r["high"] == pytest.approx(0.3 + 2.776445 * se, abs=1e-6)
    assert r["t"] == pytest.approx(0.3 / se)
    assert r["p"] == pytest.approx(stats.ttest_ind([0.8, 0.9, 1.0], [0.5, 0.6, 0.7]).pvalue)


def test_student_without_spread():
    assert effects.student([1, 1], [0, 0])["p"] == 0.0
    assert effects.student([1, 1], [1, 1])["p"] == 1.0


def test_tost_by_hand():
    # diff 0.01, pooled SD 0.1, 30 and 30: se = 0.1 sqrt(2/30), df 58; the upper test
    # (diff - 0.05) / se = -1.549 decides: p = P(T58 < -1.549)
    r = effects.tost(0.01, 0.1, 30, 30, margin=0.05)
    se = 0.1 * math.sqrt(2 / 30)
    assert r["p"] == pytest.approx(stats.t.cdf(-0.04 / se, 58))
    assert 0.06 < r["p"] < 0.07                                   # not equivalent at 0.05
    assert r["low"] == pytest.approx(0.01 - stats.t.ppf(0.95, 58) * se)
    assert effects.tost(0.0, 0.02, 30, 30, margin=0.05)["p"] < 1e-6   # tight: alike
    assert effects.tost(0.0, 0.0, 3, 3, margin=0.05)["p"] == 0.0
    assert effects.tost(0.06, 0.0, 3, 3, margin=0.05)["p"] == 1.0


def test_tost_equivalent_exactly_when_its_interval_is_inside_the_margin():
    rng = np.random.default_rng(1)
    for _ in range(200):
        diff, sd = rng.uniform(-0.1, 0.1), rng.uniform(0.005, 0.1)
        r = effects.tost(diff, sd, 30, 30, margin=0.05)
        assert (r["p"] < 0.05) == (-0.05 < r["low"] and r["high"] < 0.05)


def test_tukey_interval_is_the_studentized_range_by_hand():
    g = {"x": np.array([0.9, 0.8, 0.85, 0.95]), "y": np.array([0.5, 0.6, 0.55, 0.45]),
         "z": np.array([0.7, 0.72, 0.68, 0.75])}
    out = effects.tukey_pairs(g)
    mse = sum(((v - v.mean()) ** 2).sum() for v in g.values()) / (12 - 3)
    q = stats.studentized_range.ppf(0.95, 3, 9)
    half = q / math.sqrt(2) * math.sqrt(mse * (1 / 4 + 1 / 4))
    r = out[("x", "y")]
    assert r["diff"] == pytest.approx(0.35)
    assert r["low"] == pytest.approx(0.35 - half, abs=1e-6)
    assert r["high"] == pytest.approx(0.35 + half, abs=1e-6)
    assert out[("y", "x")]["diff"] == pytest.approx(-0.35)
    assert r["d"] == pytest.approx(0.35 / math.sqrt(mse))
    # eta squared: between over total sums of squares
    grand = np.concatenate(list(g.values())).mean()
    between = sum(4 * (v.mean() - grand) ** 2 for v in g.values())
    total = sum(((v - grand) ** 2).sum() for v in g.values())
    assert effects.eta_squared(g) == pytest.approx(between / total)


def _values(cp, np_, pp, n=30, sd=0.02, seed=0):
    """Per-seed values of the three conditions (and their test sets) around means."""
    rng = np.random.default_rng(seed)
    out = {}
    for s, m in (("count_point", cp), ("count_nopoint", np_), ("puppet", pp)):
        out[s] = m + sd * rng.standard_normal(n)
        out[f"{s}:close"] = out[s] + sd * rng.standard_normal(n)
        out[f"{s}:far"] = out[s] + sd * rng.standard_normal(n)
        out[f"{s}:small"] = out[s] + 0.1 + sd * rng.standard_normal(n)
        out[f"{s}:large"] = out[s] - 0.1 + sd * rng.standard_normal(n)
    return out


def test_the_stated_rules_judge_a_clear_universe():
    v = _values(0.9, 0.5, 0.7)                       # pointing > puppet > no pointing
    holds = {f: effects.judge(r, v)["holds"] for f, r in RULES.items()}
    assert holds == {"best": True, "worst": False, "puppet_as_pointing": False,
                     "above_nopoint": True, "order": True, "children": False,
                     "distance": True, "set_size": True}
    order = effects.judge(RULES["order"], v)
    # the deciding pair is the weaker one, here puppet over no pointing or pointing over
    # puppet (both 0.2 apart): its difference is the effect, inside its own interval
    assert order["effect"] == pytest.approx(order["pairs"][order["deciding"]]["diff"])
    assert order["low"] < order["effect"] < order["high"]
    assert 0 < order["eta_squared"] < 1 and order["df"] == [2, 87]


def test_puppet_as_pointing_is_an_equivalence_not_a_missing_difference():
    # 2 points apart, tight: equivalent within 5; 2 points apart, noisy: not shown
    assert effects.judge(RULES["puppet_as_pointing"], _values(0.9, 0.5, 0.88))["holds"]
    noisy = _values(0.9, 0.5, 0.88, sd=0.2)
    r = effects.judge(RULES["puppet_as_pointing"], noisy)
    assert not r["holds"] and r["low"] < -0.05


def test_children_equivalence_reads_their_published_means():
    from jcount.reference import CHILDREN
    v = _values(CHILDREN["count_point"], CHILDREN["count_nopoint"], CHILDREN["puppet"],
                sd=0.001)
    r = effects.judge(RULES["children"], v)
    assert r["pairs"][0]["diff"] == pytest.approx(0, abs=0.002)
    # the children's SD (sqrt(p (1 - p) / 2), n = 20) is wide: 5 points is not reached
    assert not r["holds"]
    wide = effects.judge(RULES["children"]._replace(margin=0.3), v)
    assert wide["holds"]


def test_k_of_n():
    verdicts = [effects.judge(RULES["order"], _values(0.9, 0.5, 0.7, seed=s))
                for s in range(3)]
    verdicts.append(effects.judge(RULES["order"], _values(0.9, 0.5, 0.9)))
    assert effects.holds_in(verdicts) == (3, 4)


def test_joint_test_on_cases_whose_answer_is_known():
    rule = RULES["order"]
    apart = [_values(0.9, 0.5, 0.7, seed=s) for s in range(3)]
    j = effects.joint_test(rule, apart, draws=200)
    assert j["p"] == pytest.approx(1 / 201)             # no shuffle comes near
    assert j["median"] == pytest.approx(np.median([effects.curve_effect(rule, u)
                                                   for u in apart]))
    same = {k: np.full(4, 0.5) for k in _values(0.5, 0.5, 0.5, n=4)}
    assert effects.joint_test(rule, [same], draws=50)["p"] == 1.0
    assert effects.joint_test(RULES["distance"], apart) is None


def test_joint_test_of_two_seeds_by_hand():
    # one pair, two seeds, differences +0.2 and +0.1: the observed effect 0.15; a shuffle
    # flips each seed's sign with probability 1/2, so P(effect >= 0.15) = 1/4
    rule = Rule("set_size", "greater", (("count_point:small", "count_point:large"),),
                on="set_size")
    u = {"count_point:small": np.array([0.9, 0.6]), "count_point:large": np.array([0.7, 0.5])}
    j = effects.joint_test(rule, [u], draws=4000, seed=3)
    assert j["median"] == pytest.approx(0.15)
    assert j["p"] == pytest.approx(0.25, abs=0.03)


def test_bad_rules_and_values_are_named():
    with pytest.raises(JcountError, match="'bestest'"):
        effects.judge(Rule("bestest", "greater", (("count_point", "puppet"),)), {})
    with pytest.raises(JcountError, match="'less'"):
        effects.check_rule(Rule("best", "less", (("count_point", "puppet"),)))
    with pytest.raises(JcountError, match="lack"):
        effects.judge(RULES["distance"], {"count_point": np.ones(3)})
    with pytest.raises(JcountError, match="same seeds"):
        v = _values(0.9, 0.5, 0.7)
        effects.joint_test(RULES["order"], [v, _values(0.9, 0.5, 0.7, n=5)])


def test_the_specification_curve_sorts_and_draws(tmp_path):
    from jcount.findings import curve
    knobs = [{"optimizer": "adam", "trigger_value": 10.0},
             {"optimizer": "adam", "trigger_value": 1.0},
             {"optimizer": "sgd", "trigger_value": 10.0}]
    values = [_values(0.9, 0.5, 0.7, seed=0), _values(0.9, 0.5, 0.9, seed=1),
              _values(0.95, 0.5, 0.6, seed=2)]
    verdicts = {f: [effects.judge(RULES[f], v) for v in values]
                for f in ("order", "puppet_as_pointing")}
    order = curve.order_of(verdicts["order"])
    assert [verdicts["order"][i]["effect"] for i in order] == sorted(
        v["effect"] for v in verdicts["order"])
    assert order[0] == 1                   # the puppet level with pointing: no order
    assert curve.knob_rows(knobs) == [("optimizer", "'adam'"), ("optimizer", "'sgd'"),
                                      ("trigger_value", "10.0"), ("trigger_value", "1.0")]
    path = curve.draw(verdicts, knobs, tmp_path / "figures" / "curve.png", default=0)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
