"""The statistics on cases with known answers, the length choice, and the report."""
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from jcount import JcountError, reference, studies
from jcount.findings import analysis, lengths
from jcount.scene.skills import SKILLS

# Three groups with means 2, 5, 8 and unit within-group variance: SSB = 54 (df 2),
# SSW = 6 (df 6), so F = 27 and, for F(2, d), p = (1 + 2F/d)^(-d/2) = 10^-3.
GROUPS = {"a": [1.0, 2.0, 3.0], "b": [4.0, 5.0, 6.0], "c": [7.0, 8.0, 9.0]}


def test_one_way_anova_textbook_case():
    res = analysis.anova(GROUPS)
    assert res["df"] == [2, 6]
    assert res["F"] == pytest.approx(27.0)
    assert res["p"] == pytest.approx(1e-3, rel=1e-6)


def test_tukey_hsd_from_the_studentized_range():
    # MSW = 1, n = 3: q = |mean difference| / sqrt(MSW / n); p = P(Q(3, 6) > q)
    res = analysis.tukey(GROUPS)
    for pair, diff in (("a-b", 3), ("a-c", 6), ("b-c", 3)):
        q = diff / math.sqrt(1 / 3)
        assert res[pair] == pytest.approx(stats.studentized_range.sf(q, 3, 6), rel=1e-3)
    assert res["a-b"] == pytest.approx(res["b-c"]) and res["a-c"] < res["a-b"] < 0.05


def test_t_test_from_mean_sd_n():
    # means 10 and 8, SD 2 each, n = 10 each: pooled SD 2, t = 2 / (2 sqrt(0.2)) = sqrt 5
    res = analysis.t_test_from_stats(10, 2, 10, 8, 2, 10)
    assert res["df"] == 18 and res["t"] == pytest.approx(math.sqrt(5))
    assert res["p"] == pytest.approx(0.0382, abs=2e-4)          # two-sided, from tables
    same = analysis.t_test([1.0, 2, 3, 4], [1.0, 2, 3, 4])
    assert same["t"] == 0 and same["p"] == 1 and same["df"] == 6


def test_children_comparison():
    assert analysis.children_sd(0.5) == pytest.approx(math.sqrt(0.125))
    model = {s: np.full(30, p) + np.linspace(-0.1, 0.1, 30)
             for s, p in reference.CHILDREN.items()}
    res = analysis.vs_children(model)
    for s, p in reference.CHILDREN.items():
        assert res[s]["df"] == 48 and res[s]["children"] == p
        assert abs(res[s]["t"]) < 1e-9 and res[s]["p"] == pytest.approx(1.0)
    assert reference.CHILDREN_MEAN == pytest.approx(0.70)


def test_mean_ci():
    m, h = analysis.mean_ci([1.0, 2.0, 3.0])
    assert m == 2 and h == pytest.approx(4.3027 / math.sqrt(3), rel=1e-4)
    m, h = analysis.mean_ci([[0.5, 1.0]], axis=0)
    assert m.tolist() == [0.5, 1.0] and h.tolist() == [0, 0]


def _fake_run(lengths=(1000, 2000), seeds=4) -> analysis.Run:
    """A length search whose counting accuracy at L is L / 2500 for every seed and skill
    on small sets and L / 5000 on large sets."""
    cfg = studies.study_config(3, "paper")
    its = np.arange(0, 2001, 50)
    runs = len(lengths) * seeds
    acc = np.full((runs, len(its), 3, 6, 10, 3), np.nan, np.float32)
    lens = np.tile(lengths, seeds)
    rng = np.random.default_rng(0)
    for r, L in enumerate(lens):
        upto = its <= L
        acc[r, upto] = rng.uniform(0, 1, acc[r, upto].shape)
        end = its.tolist().index(L)
        acc[r, end, :, 3:, :5, 0] = L / 2500 + 0.01 * rng.standard_normal((3, 3, 5))
        acc[r, end, :, 3:, 5:, 0] = L / 5000 + 0.01 * rng.standard_normal((3, 3, 5))
    main = {"iterations": its, "accuracy": acc, "lengths": lens}
    pre = {s.name: {"iterations": np.arange(0, s.iterations + 1, 50),
                    "accuracy": np.zeros((seeds, s.iterations // 50 + 1, 3, 6, 10, 3))}
           for s in cfg.pretraining}
    return analysis.Run(Path("fake"), cfg, list(range(seeds)), {**pre, "main": main}, {})


def test_length_choice_and_set_sizes():
    run = _fake_run()
    # means of skills 4-6 at the end: 0.75 x L / 2500 = 0.3 (L = 1000) and 0.6 (L = 2000)
    assert analysis.mean_counting(run, 1000) == pytest.approx(0.3, abs=0.01)
    assert analysis.choose_length(run) == 2000                   # 0.6 is closer to 0.7
    st = analysis.study_statistics(run)
    assert st["chosen_length"] == 2000 and st["lengths"] == [1000, 2000] and st["seeds"] == 4
    at = st["by_length"]["1000"]
    assert at["set_size"]["puppet"]["small"] == pytest.approx(0.4, abs=0.02)
    assert at["set_size"]["puppet"]["large"] == pytest.approx(0.2, abs=0.02)
    assert at["set_size"]["puppet"]["t"] > 10 and at["set_size"]["puppet"]["df"] == 6
    assert at["middle_iteration"] == 500 and at["anova"]["df"] == [2, 9]
    # the runs of L = 1000 are never read past their end (NaN there)
    with pytest.raises(JcountError, match="no 'all' test set evaluated at iteration 1500"):
        run.accuracy(1000, 1500)
    assert SKILLS[3:] == ("count_point", "count_nopoint", "puppet")


def test_refine_lengths_bracket_the_target():
    coarse = {250: 0.30, 500: 0.55, 750: 0.66, 1000: 0.78, 1250: 0.85}
    # 750 is the closest (0.04 off); 70 % lies between it and 1000, not 500
    assert lengths.refine_lengths(coarse, 50) == [800, 850, 900, 950]
    assert lengths.refine_lengths(coarse, 100, target=0.6) == [600, 700]
    # a closest length bracketed on both sides: toward the nearer neighbour
    assert lengths.refine_lengths({250: 0.5, 500: 0.71, 750: 0.68}, 50) == [550, 600, 650, 700]
    # exactly at the target: both neighbours bracket; the nearer one
    assert lengths.refine_lengths({250: 0.25, 500: 0.5, 750: 0.625}, 125, target=0.5) == [625]
    # not bracketed: every length above (or below) the target
    assert lengths.refine_lengths({250: 0.8, 500: 0.9}, 50) == []
    assert lengths.refine_lengths({250: 0.1, 500: 0.2}, 50) == []
    # a closest length whose bracketing neighbour is not adjacent is not refined
    assert lengths.refine_lengths({250: 0.75, 500: 0.9, 750: 0.6}, 50) == []


def _grid_choice(curve: dict[int, float], coarse: list[int], refine: int) -> int:
    """What the grid strategy chooses on ``curve`` (length -> mean): every coarse
    length, the fine ones ``refine_lengths`` picks, the closest of all (``choose_length``)."""
    tried = {L: curve[L] for L in coarse}
    tried.update({L: curve[L] for L in lengths.refine_lengths(tried, refine)})
    return min(tried, key=lambda L: (abs(tried[L] - reference.CHILDREN_MEAN), L))


def _bisect(curve, coarse, refine):
    order = []
    means = lengths.bisect_search(coarse, refine, lambda L: order.append(L) or curve[L])
    assert list(means) == order and means == {L: curve[L] for L in order}
    return order, min(means, key=lambda L: (abs(means[L] - reference.CHILDREN_MEAN), L))


def test_bisection_measures_the_longest_then_halves_the_bracket():
    coarse = [250, 500, 750, 1000, 1250, 1500, 1750, 2000]
    # results/study3's means (seeds 0-29): 2000 is above 70 %; 1000 (index 3) below,
    # 1500 (5) above, 1250 (4) below: the bracket 1250-1500; its fine lengths 1250,
    # 1300, ..., 1500 halved: 1350 above, 1300 above; 1250 is the closest, as the grid's
    curve = {250: .1909, 500: .4534, 750: .5863, 1000: .6741, 1250: .693, 1300: .7142,
             1350: .7096, 1400: .7396, 1450: .7359, 1500: .7369, 1750: .7388, 2000: .7511}
    assert _bisect(curve, coarse, 50) == ([2000, 1000, 1500, 1250, 1350, 1300], 1250)
    assert _grid_choice(curve, coarse, 50) == 1250
    assert _bisect(curve, coarse, 0) == ([2000, 1000, 1500, 1250], 1250)
    # a fine step that does not divide the bracket: its ends are still the bracket's
    assert _bisect(curve, coarse, 100)[0] == [2000, 1000, 1500, 1250, 1350]
    # every length below the target: the longest alone; every one above: down to the shortest
    assert _bisect({250: .1, 500: .2}, [250, 500], 50) == ([500], 500)
    assert _bisect({250: .8, 500: .9}, [250, 500], 50) == ([500, 250], 250)
    # three crossings: it finds the first (above at 500, it never looks past 500) and
    # chooses 450 (0.72), where the grid's closest is 1000 (0.69)
    twice = {250: .5, 500: .75, 750: .62, 1000: .69, 1250: .8}
    twice.update({300: .55, 350: .6, 400: .66, 450: .72})
    twice.update({1050: .74, 1100: .76, 1150: .78, 1200: .79})
    assert _bisect(twice, [250, 500, 750, 1000, 1250], 50) == (
        [1250, 500, 250, 350, 400, 450], 450)
    assert _grid_choice(twice, [250, 500, 750, 1000, 1250], 50) == 1000


def test_bisection_chooses_the_grid_length_on_a_curve_that_crosses_once():
    """On any rising curve (coarse and fine lengths alike), the bisection's choice is the
    grid strategy's, with fewer lengths trained."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        n, gap, step = rng.integers(2, 10), int(rng.choice([100, 250])), 50
        coarse = [gap * (i + 1) for i in range(n)]
        lengths = range(step, coarse[-1] + 1, step)
        curve = dict(zip(lengths, np.sort(rng.uniform(0.2, 1.0, len(lengths))).tolist()))
        order, chosen = _bisect(curve, coarse, step)
        assert chosen == _grid_choice(curve, coarse, step), (coarse, curve)
        assert len(order) <= 2 + math.ceil(math.log2(n)) + math.ceil(math.log2(gap // step))


def test_report_on_a_folder_without_a_run(tmp_path):
    from jcount.findings import report
    with pytest.raises(JcountError, match="holds no run: config.toml is missing"):
        report.write_report(tmp_path)
    with pytest.raises(JcountError, match="is not a folder"):
        report.write_report(tmp_path / "missing")
