"""The effect that decides each of the paper's findings, with its interval, under verdict
rules stated before any run (issue "which of the paper's claims survive its unstated
choices"; a multiverse file states its rules, ``RULES`` are the defaults).

A rule names its finding (an id of ``report.FINDINGS``), a test and the pairs it reads:

- ``greater``: every pair (a, b) has a > b: a higher mean and p < ``alpha``. On a study's
  three conditions (``on = "final"``) the test is the paper's, Tukey's HSD over the three,
  and the interval Tukey's simultaneous 95 % one; on other values (``set_size``) Student's
  two-sample t (the paper's t(58)) and its 95 % interval.
- ``equivalent``: every pair is alike within ``margin`` (a proportion: 0.05 is 5 points):
  two one-sided tests (Schuirmann's TOST, Student's pooled variance), p the larger of the
  two, the interval the 90 % one (``1 - 2 alpha``), which lies inside (-margin, margin)
  exactly when p < ``alpha``. Against the children (``on = "children"``) the children's
  side is their published mean with the SD ``analysis.children_sd`` gives, n = 20.

A finding holds when every pair of its rule holds; its deciding pair is the one with the
largest p (the weakest link), and its effect that pair's difference of means, with the
interval of its test; ``cohens_d`` beside it (the pooled SD). A study's whole-test figures
are beside them: F and eta squared over the three conditions.

``joint_test`` is the specification curve's third step (Simonsohn, Simmons & Nelson 2020):
the median over universes of a ``greater`` rule's effect (the smallest of its pairs'
differences) against its distribution when each seed's values are shuffled among the
labels its rule compares, the same shuffle in every universe (they share seeds). An
``equivalent`` rule has no such test (a shuffle makes the labels alike, which is what it
claims): ``None``.

Values are per seed, keyed by name: a condition (``count_point``), or a condition's test
set or numerosities (``count_point:close``, ``count_point:small``): ``seed_values``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy import stats

from jcount import JcountError
from jcount.findings import analysis
from jcount.reference import CHILDREN, CHILDREN_N
from jcount.scene.skills import COUNTING, SKILLS

TESTS = ("greater", "equivalent")
ON = ("final", "distance", "set_size", "children")


class Rule(NamedTuple):
    """How one finding is judged (the module's docstring)."""
    finding: str
    test: str                              # one of TESTS
    pairs: tuple[tuple[str, str], ...]     # (a, b): a > b, or a ~ b
    on: str = "final"                      # one of ON: which values the pairs name
    alpha: float = 0.05
    margin: float = 0.05                   # ``equivalent``'s, a proportion


_CP, _NP, _PP = COUNTING
RULES = {r.finding: r for r in (
    Rule("best", "greater", ((_CP, _NP), (_CP, _PP))),
    Rule("worst", "greater", ((_CP, _PP), (_NP, _PP))),
    Rule("puppet_as_pointing", "equivalent", ((_CP, _PP),)),
    Rule("above_nopoint", "greater", ((_CP, _NP), (_PP, _NP))),
    Rule("order", "greater", ((_CP, _PP), (_PP, _NP))),
    Rule("children", "equivalent", tuple((s, "children") for s in COUNTING), on="children"),
    Rule("distance", "equivalent", tuple((f"{s}:close", f"{s}:far") for s in (_CP, _PP)),
         on="distance"),
    Rule("set_size", "greater", tuple((f"{s}:small", f"{s}:large") for s in COUNTING),
         on="set_size", alpha=0.001),
)}


def check_rule(rule: Rule) -> Rule:
    """``rule`` if it can be judged, else a JcountError naming what is wrong."""
    from jcount.findings.report import FINDINGS
    if rule.finding not in FINDINGS:
        raise JcountError(f"a verdict rule names the finding {rule.finding!r}; the "
                          f"findings are {', '.join(FINDINGS)}")
    if rule.test not in TESTS:
        raise JcountError(f"the rule of {rule.finding!r} has test {rule.test!r}; one of "
                          f"{', '.join(TESTS)}")
    if rule.on not in ON:
        raise JcountError(f"the rule of {rule.finding!r} reads on = {rule.on!r}; one of "
                          f"{', '.join(ON)}")
    if not rule.pairs or any(len(p) != 2 for p in rule.pairs):
        raise JcountError(f"the rule of {rule.finding!r} needs pairs [a, b]")
    if not 0 < rule.alpha < 0.5 or not 0 < rule.margin < 1:
        raise JcountError(f"the rule of {rule.finding!r}: alpha in (0, 0.5) and margin in "
                          f"(0, 1), not {rule.alpha} and {rule.margin}")
    if rule.on == "children" and (rule.test != "equivalent"
                                  or any(b != "children" for _, b in rule.pairs)):
        raise JcountError(f"the rule of {rule.finding!r} on the children is an "
                          f"equivalence of a condition with 'children'")
    return rule


def seed_values(run, length: int) -> dict[str, np.ndarray]:
    """The per-seed values a rule names, of a run's training of ``length``: each
    condition on the standard test set, on the close and far ones, on numerosities 1-5
    and 6-10 (``analysis``'s, as its statistics read them)."""
    col = {s: SKILLS.index(s) for s in COUNTING}
    out = {s: run.accuracy(length)[:, col[s]] for s in COUNTING}
    for name, kw in (("close", {"test_set": "close"}), ("far", {"test_set": "far"}),
                     ("small", {"numerosities": analysis.SMALL}),
                     ("large", {"numerosities": analysis.LARGE})):
        acc = run.accuracy(length, **kw)
        out.update({f"{s}:{name}": acc[:, col[s]] for s in COUNTING})
    return {k: np.asarray(v, np.float64) for k, v in out.items()}


# ---------------------------------------------------------------------------------------
# The tests, each pair's difference of means (a minus b) with its interval

def _pooled_sd(a, b) -> float:
    na, nb = len(a), len(b)
    return math.sqrt(((na - 1) * np.var(a, ddof=1) + (nb - 1) * np.var(b, ddof=1))
                     / (na + nb - 2))


def _from_stats(sd, na, nb, level):
    se = sd * math.sqrt(1 / na + 1 / nb)
    df = na + nb - 2
    half = stats.t.ppf(0.5 + level / 2, df) * se
    return se, df, half


def student(a, b, level: float = 0.95) -> dict:
    """Student's two-sample t of a - b: ``{"diff", "low", "high", "t", "df", "p", "d"}``
    (d: Cohen's, pooled SD)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    diff, sd = a.mean() - b.mean(), _pooled_sd(a, b)
    se, df, half = _from_stats(sd, len(a), len(b), level)
    if se > 0:
        t = diff / se
        p = 2 * stats.t.sf(abs(t), df)
    else:                      # no spread: apart for certain, or the same
        t, p = (math.copysign(math.inf, diff), 0.0) if diff else (math.nan, 1.0)
    return {"diff": float(diff), "low": float(diff - half), "high": float(diff + half),
            "t": float(t), "df": df, "p": float(p), "d": _d(diff, sd)}


def _d(diff, sd) -> float:
    return float(diff / sd) if sd > 0 else (math.copysign(math.inf, diff) if diff else 0.0)


def tost(diff: float, sd: float, na: int, nb: int, margin: float,
         alpha: float = 0.05) -> dict:
    """Two one-sided tests of |a - b| < margin from the difference of means and the
    pooled SD: ``{"diff", "low", "high", "p", "df", "d"}``, the interval the
    ``1 - 2 alpha`` one."""
    se, df, half = _from_stats(sd, na, nb, 1 - 2 * alpha)
    if se > 0:
        p = max(stats.t.sf((diff + margin) / se, df), stats.t.cdf((diff - margin) / se, df))
    else:
        p = 0.0 if abs(diff) < margin else 1.0
    return {"diff": float(diff), "low": float(diff - half), "high": float(diff + half),
            "p": float(p), "df": df, "d": _d(diff, sd)}


def tost_samples(a, b, margin: float, alpha: float = 0.05) -> dict:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return tost(a.mean() - b.mean(), _pooled_sd(a, b), len(a), len(b), margin, alpha)


def tukey_pairs(groups: dict[str, np.ndarray], level: float = 0.95) -> dict:
    """Tukey's HSD over ``groups``: per ordered pair (a, b), a - b with its simultaneous
    ``level`` interval and p: ``{(a, b): {"diff", "low", "high", "p", "d"}}``."""
    names = list(groups)
    values = [np.asarray(groups[k], np.float64) for k in names]
    res = stats.tukey_hsd(*values)
    ci = res.confidence_interval(level)
    n = sum(len(v) for v in values)
    mse = sum(((v - v.mean()) ** 2).sum() for v in values) / (n - len(values))
    out = {}
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if i != j:
                diff = values[i].mean() - values[j].mean()
                out[(a, b)] = {"diff": float(diff), "low": float(ci.low[i, j]),
                               "high": float(ci.high[i, j]), "p": float(res.pvalue[i, j]),
                               "d": _d(diff, math.sqrt(mse))}
    return out


def eta_squared(groups: dict[str, np.ndarray]) -> float:
    """The between-groups share of the total sum of squares."""
    values = [np.asarray(v, np.float64) for v in groups.values()]
    grand = np.concatenate(values).mean()
    total = sum(((v - grand) ** 2).sum() for v in values)
    between = sum(len(v) * (v.mean() - grand) ** 2 for v in values)
    return float(between / total) if total > 0 else 0.0


# ---------------------------------------------------------------------------------------
# Verdicts

def judge(rule: Rule, values: dict[str, np.ndarray]) -> dict:
    """``rule`` on one universe's per-seed ``values``: ``{"holds", "pairs": [...],
    "deciding": i, "effect", "low", "high", ...}``; effect and interval in proportions
    (a difference of means), the deciding pair's."""
    check_rule(rule)
    names = {n for p in rule.pairs for n in p} - {"children"}
    missing = sorted(names - set(values))
    if missing:
        raise JcountError(f"the rule of {rule.finding!r} reads {', '.join(missing)}, "
                          f"which the values lack")
    out = {"finding": rule.finding, "test": rule.test}
    if rule.on == "final":
        groups = {s: values[s] for s in COUNTING}
        a = analysis.anova(groups)
        out.update(F=a["F"], df=a["df"], p_anova=a["p"], eta_squared=eta_squared(groups))
    pairs = []
    if rule.test == "greater" and rule.on == "final":
        tk = tukey_pairs({s: values[s] for s in COUNTING})
        for a, b in rule.pairs:
            r = dict(tk[(a, b)])
            r["holds"] = r["diff"] > 0 and r["p"] < rule.alpha
            pairs.append(r)
    elif rule.test == "greater":
        for a, b in rule.pairs:
            r = student(values[a], values[b])
            r["holds"] = r["diff"] > 0 and r["p"] < rule.alpha
            pairs.append(r)
    else:
        for a, b in rule.pairs:
            if b == "children":
                x = values[a]
                child = CHILDREN[a]
                n1, n2 = len(x), CHILDREN_N
                sd1, sd2 = np.std(x, ddof=1), analysis.children_sd(child)
                sd = math.sqrt(((n1 - 1) * sd1 ** 2 + (n2 - 1) * sd2 ** 2) / (n1 + n2 - 2))
                r = tost(float(x.mean()) - child, sd, n1, n2, rule.margin, rule.alpha)
            else:
                r = tost_samples(values[a], values[b], rule.margin, rule.alpha)
            r["holds"] = r["p"] < rule.alpha
            pairs.append(r)
    for (a, b), r in zip(rule.pairs, pairs):
        r.update(a=a, b=b)
    i = max(range(len(pairs)), key=lambda k: pairs[k]["p"])
    d = pairs[i]
    out.update(holds=all(r["holds"] for r in pairs), pairs=pairs, deciding=i,
               effect=d["diff"], low=d["low"], high=d["high"], p=d["p"])
    return out


def holds_in(verdicts: list[dict]) -> tuple[int, int]:
    """(k, n): the universes in which a finding holds, of those judged."""
    return sum(bool(v["holds"]) for v in verdicts), len(verdicts)


def _exchangeable(rule: Rule) -> list[tuple[str, ...]]:
    """The names whose values a seed's shuffle permutes among themselves."""
    if rule.on == "final":
        return [tuple(COUNTING)]
    return [tuple(p) for p in rule.pairs]


def curve_effect(rule: Rule, values: dict[str, np.ndarray]) -> float:
    """A ``greater`` rule's effect on the curve: the smallest of its pairs' differences
    of means."""
    return float(min(values[a].mean() - values[b].mean() for a, b in rule.pairs))


def joint_test(rule: Rule, universes: list[dict[str, np.ndarray]], draws: int = 2000,
               seed: int = 0) -> dict | None:
    """The median over ``universes`` of ``curve_effect`` against ``draws`` shuffles of
    each seed's labels (the same in every universe): ``{"median", "p", "draws"}``, p
    one-sided, ``(1 + shuffles at or above it) / (1 + draws)``; None for an
    ``equivalent`` rule."""
    check_rule(rule)
    if rule.test != "greater":
        return None
    n = {len(v) for u in universes for v in u.values()}
    if len(n) != 1:
        raise JcountError(f"the joint test needs every universe on the same seeds; their "
                          f"values have {sorted(n)} seeds")
    n_seeds = n.pop()
    observed = float(np.median([curve_effect(rule, u) for u in universes]))
    groups = _exchangeable(rule)
    # per universe and group: (seeds, labels) stacked once
    stacked = [[np.stack([u[k] for k in g], axis=1) for g in groups] for u in universes]
    rng = np.random.default_rng(seed)
    at_or_above = 0
    rows = np.arange(n_seeds)[:, None]
    for _ in range(draws):
        perms = [rng.permuted(np.tile(np.arange(len(g)), (n_seeds, 1)), axis=1)
                 for g in groups]
        effects = []
        for u in stacked:
            shuffled = {}
            for g, arr, perm in zip(groups, u, perms):
                arr = arr[rows, perm]
                shuffled.update({k: arr[:, i] for i, k in enumerate(g)})
            effects.append(curve_effect(rule, shuffled))
        at_or_above += float(np.median(effects)) >= observed
    return {"median": observed, "p": (1 + at_or_above) / (1 + draws), "draws": draws}
