"""The paper's statistics (paper, "Experimental studies"; decisions.md "Studies"), computed from
the files a run wrote and nothing else.

Every per-seed value is a seed's accuracy on the standard test set, mean over the 10
numerosities (each numerosity has 50 test sequences per skill), so a condition has one
value per seed. Means carry 95 % confidence intervals over seeds (Student's t). Tests
(scipy.stats): one-way ANOVA over the three counting skills, Tukey's HSD pairs, Student's
t-tests of each condition against the children of Alibali & DiRusso (1999), close vs far
rows, small (1-5) vs large (6-10) sets.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from jcount import JcountError
from jcount.config import Config
from jcount.io import InUse, exclusive, load_npz, read_json
from jcount.reference import CHILDREN, CHILDREN_MEAN, CHILDREN_N, CHILDREN_TRIALS
from jcount.runfolder.files import read_run_config
from jcount.runfolder.metrics import METRICS, run_lengths, select
from jcount.scene import skills
from jcount.scene.skills import COUNTING, SKILLS

LABELS = skills.field_of("label", COUNTING)
# files written before the per-step accuracies hold only the first three METRICS
SMALL, LARGE = slice(0, 5), slice(5, 10)     # numerosities 1-5 and 6-10


# ---------------------------------------------------------------------------------------
# Statistics on per-seed values

def mean_ci(x, axis: int = 0, level: float = 0.95):
    """Mean and the half-width of its ``level`` confidence interval (Student's t) along
    ``axis``; half-width 0 for a single value."""
    x = np.asarray(x, np.float64)
    n = x.shape[axis]
    mean = x.mean(axis)
    if n < 2:
        return mean, np.zeros_like(mean)
    sem = x.std(axis, ddof=1) / math.sqrt(n)
    return mean, stats.t.ppf(0.5 + level / 2, n - 1) * sem


def _quiet(f, *args):
    """``f(*args)`` without the warnings scipy gives for constant or degenerate samples
    (their statistics come out NaN or infinite, which the report shows as such)."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        return f(*args)


def _p(p) -> float:
    return float(p) if np.isfinite(p) else float("nan")


def anova(groups: dict[str, np.ndarray]) -> dict:
    """One-way ANOVA: ``{"F", "df": [between, within], "p"}``."""
    values = [np.asarray(v, np.float64) for v in groups.values()]
    n = sum(len(v) for v in values)
    f, p = _quiet(stats.f_oneway, *values) if n > len(values) else (np.nan, np.nan)
    return {"F": float(f), "df": [len(values) - 1, n - len(values)], "p": _p(p)}


def tukey(groups: dict[str, np.ndarray]) -> dict[str, float]:
    """Tukey's HSD: the p of every pair, keyed ``"a-b"``."""
    names = list(groups)
    values = [np.asarray(groups[k], np.float64) for k in names]
    if min(len(v) for v in values) < 2:
        pvalue = np.full((len(names),) * 2, np.nan)
    else:
        pvalue = _quiet(stats.tukey_hsd, *values).pvalue
    return {f"{a}-{b}": _p(pvalue[i, j]) for i, a in enumerate(names)
            for j, b in enumerate(names) if i < j}


def t_test(a, b) -> dict:
    """Student's two-sample t-test (equal variances, as the paper's t(58) and t(48)):
    ``{"t", "df", "p"}``; t > 0 when ``a``'s mean is larger."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    t, p = _quiet(stats.ttest_ind, a, b) if min(len(a), len(b)) > 1 else (np.nan, np.nan)
    return {"t": float(t), "df": len(a) + len(b) - 2, "p": _p(p)}


def t_test_from_stats(mean1, sd1, n1, mean2, sd2, n2) -> dict:
    t, p = _quiet(stats.ttest_ind_from_stats, mean1, sd1, n1, mean2, sd2, n2)
    return {"t": float(t), "df": int(n1 + n2 - 2), "p": _p(p)}


def children_sd(p: float) -> float:
    """The children's SD is not published: per child, a proportion of 2 small-set trials
    with success rate p has SD sqrt(p (1 - p) / 2) (decisions.md "Studies")."""
    return math.sqrt(p * (1 - p) / CHILDREN_TRIALS)


def vs_children(model: dict[str, np.ndarray]) -> dict:
    """Each condition's per-seed accuracies against the children's (n = 20)."""
    out = {}
    for skill, child in CHILDREN.items():
        x = np.asarray(model[skill], np.float64)
        sd = x.std(ddof=1) if len(x) > 1 else 0.0
        out[skill] = {"model": float(x.mean()), "children": child,
                      **t_test_from_stats(x.mean(), sd, len(x), child, children_sd(child),
                                          CHILDREN_N)}
    return out


# ---------------------------------------------------------------------------------------
# A run's files

@dataclass
class Run:
    """What a run wrote: its config, seeds and metrics (numpy arrays per stage)."""
    path: Path
    config: Config
    seeds: list[int]
    metrics: dict[str, dict[str, np.ndarray]]
    summary: dict

    @property
    def main(self) -> dict[str, np.ndarray]:
        return self.metrics[self.config.main.name]

    @property
    def lengths(self) -> list[int]:
        return sorted(set(int(x) for x in self.main["lengths"]))

    @property
    def has_per_step(self) -> bool:
        """Whether the metrics hold the per-step accuracies (runs since they were added)."""
        return self.main["accuracy"].shape[-1] >= len(METRICS)

    def runs_of(self, length: int) -> np.ndarray:
        return np.flatnonzero(self.main["lengths"] == length)

    def has_curves(self, length: int) -> bool:
        """Whether the runs of ``length`` were evaluated before their end (not so a
        length of a search that keeps the chosen length's curves alone:
        ``search.curves``)."""
        before = self.main["iterations"] < length
        return bool(np.isfinite(self.main["accuracy"][self.runs_of(length)][:, before, 0])
                    .any())

    def point_of(self, iteration: int) -> int:
        its = self.main["iterations"]
        return int(np.argmin(np.abs(its - iteration)))

    def accuracy(self, length: int, iteration: int | None = None, test_set: str = "all",
                 metric: str = "number", numerosities: slice = slice(None)) -> np.ndarray:
        """[seeds, 6 skills] at ``iteration`` (default: the length's end) of the runs of
        ``length``, mean over ``numerosities``."""
        point = self.point_of(length if iteration is None else iteration)
        acc = select(self.main["accuracy"][self.runs_of(length), point], test_set=test_set,
                     metric=metric)[:, :, numerosities]
        if np.isnan(acc).any():
            raise JcountError(f"{self.path}: no {test_set!r} test set evaluated at "
                              f"iteration {self.main['iterations'][point]} (length {length})")
        return acc.mean(-1)

    def curve(self, length: int, test_set: str = "all", metric: str = "number"):
        """(iterations, [seeds, points, 6 skills]) up to ``length``; NaN where the set
        was not evaluated."""
        its = self.main["iterations"]
        keep = its <= length
        acc = self.main["accuracy"][self.runs_of(length)][:, keep]
        return its[keep], select(acc, test_set=test_set, metric=metric).mean(-1)


def load_run(path: str | Path) -> Run:
    """Read ``path/{config.toml, metrics.npz}`` (and ``summary.json`` if there)."""
    path = Path(path)
    if not path.is_dir():
        raise JcountError(f"{path} is not a folder with a run in it")
    if (path / "config.toml").exists() and not (path / "metrics.npz").exists():
        try:
            with exclusive(path, f"the run in {path}"):
                pass
        except InUse as e:
            raise JcountError(f"{path} holds a run in progress, not finished yet: {e}; "
                              f"report it when it has ended") from None
        raise JcountError(f"{path} holds a run that did not finish (metrics.npz is "
                          f"missing): continue it with its command and --resume --out "
                          f"{path}")
    for name in ("config.toml", "metrics.npz"):
        if not (path / name).exists():
            raise JcountError(f"{path} holds no run: {name} is missing (a study writes "
                              f"it; run `jcount study N --out {path}` first)")
    cfg, seeds = read_run_config(path / "config.toml")
    if cfg.main is None:
        raise JcountError(f"{path} is a pre-training, not a study (no main stage)")
    z = load_npz(path / "metrics.npz", "metrics file",
                 "this run's results are damaged: rerun its command (jcount study ... "
                 "--out NEW) into a fresh folder; cached pre-training is reused")
    metrics: dict[str, dict] = {}
    for key, value in z.items():
        if "/" in key:
            stage, name = key.split("/", 1)
            metrics.setdefault(stage, {})[name] = value
    for stage in cfg.stages:
        m = metrics.get(stage.name)
        if m is None or "accuracy" not in m:
            raise JcountError(f"{path}/metrics.npz lacks the {stage.name!r} stage")
        m.setdefault("lengths", run_lengths(stage, m["accuracy"].shape[0]))
    summary = {}
    if (path / "summary.json").exists():
        summary = read_json(path / "summary.json", "summary file")
    _check_agree(path, cfg, seeds, z, summary)
    return Run(path, cfg, seeds, metrics, summary)


def _check_agree(path: Path, cfg, seeds, z, summary: dict) -> None:
    """A run folder's files must be of one run: the metrics' seeds and stages those of
    config.toml, and the summary's config digest its digest (a folder that two runs
    wrote into, killed at the wrong moment, is refused, not reported)."""
    where = f"{path}: its files are not of one run"
    fix = "rerun its command into a fresh folder"
    if "seeds" in z and [int(s) for s in z["seeds"]] != list(seeds):
        raise JcountError(f"{where}: metrics.npz has seeds {[int(s) for s in z['seeds']]}, "
                          f"config.toml {list(seeds)}; {fix}")
    names = [s.name for s in cfg.stages]
    if "stages" in z and [str(s) for s in z["stages"]] != names:
        raise JcountError(f"{where}: metrics.npz has stages {[str(s) for s in z['stages']]}, "
                          f"config.toml {names}; {fix}")
    digest = summary.get("config_digest")
    if digest is not None and digest != cfg.digest():
        raise JcountError(f"{where}: summary.json is of config {digest}, config.toml of "
                          f"{cfg.digest()}; {fix}")
    if "config_digest" in z and str(z["config_digest"]) != cfg.digest():
        raise JcountError(f"{where}: metrics.npz is of config {z['config_digest']}, "
                          f"config.toml of {cfg.digest()}; {fix}")
    # what every metrics file shows of its config (those from before the digest too):
    # each stage's evaluation points and sub-batches
    for stage in cfg.stages:
        acc, skills = z.get(f"{stage.name}/accuracy"), z.get(f"{stage.name}/skills")
        points = stage.iterations // cfg.eval_every + 1
        if acc is not None and acc.shape[1] != points:
            raise JcountError(
                f"{where}: metrics.npz has {acc.shape[1]} evaluations of {stage.name}, "
                f"config.toml's {stage.iterations} iterations every {cfg.eval_every} "
                f"make {points}; {fix}")
        if skills is not None and skills.shape[-1] != stage.n_sub_batches:
            raise JcountError(
                f"{where}: metrics.npz trains {skills.shape[-1]} sub-batches in "
                f"{stage.name}, config.toml {stage.n_sub_batches} "
                f"({', '.join(stage.skills)}); {fix}")


# ---------------------------------------------------------------------------------------
# A study's statistics

def _by_skill(acc: np.ndarray, skills=COUNTING) -> dict[str, np.ndarray]:
    return {s: acc[:, SKILLS.index(s)] for s in skills}


def _summary_of(values: np.ndarray) -> dict:
    m, h = mean_ci(values)
    return {"mean": round(float(m), 4), "ci95": round(float(h), 4),
            "by_seed": np.round(values, 4).tolist()}


def mean_counting(run: Run, length: int) -> float:
    """Mean number accuracy over the three counting skills and the seeds at the end."""
    acc = run.accuracy(length)
    return float(np.mean([acc[:, SKILLS.index(s)].mean() for s in COUNTING]))


def choose_length(run: Run) -> int:
    """Study 3 (paper): the length whose mean accuracy over skills 4-6 is closest to the
    children's average (70 %); the shorter on a tie."""
    return min(run.lengths, key=lambda L: (abs(mean_counting(run, L) - CHILDREN_MEAN), L))


def statistics_at(run: Run, length: int) -> dict:
    """Everything the paper reports about the end (and middle) of a training of
    ``length`` iterations; of a length evaluated at its end only (``Run.has_curves``),
    the end's alone (no "middle", no "kept_skills")."""
    end = run.accuracy(length)
    groups = _by_skill(end)
    out = {
        "length": length,
        "final": {s: _summary_of(v) for s, v in _by_skill(end, SKILLS).items()},
        "final_gesture": {s: _summary_of(v) for s, v in
                          _by_skill(run.accuracy(length, metric="gesture"), SKILLS).items()},
    }
    curves = run.has_curves(length)
    if curves:
        mid_it = int(run.main["iterations"][run.point_of(length / 2)])
        out["middle_iteration"] = mid_it
        out["middle"] = {s: _summary_of(v) for s, v in
                         _by_skill(run.accuracy(length, mid_it)).items()}
    out.update({
        "mean_counting": round(mean_counting(run, length), 4),
        "anova": anova(groups),
        "tukey": tukey(groups),
        "children": vs_children(groups),
    })
    distance = {}
    for s in COUNTING:
        close = run.accuracy(length, test_set="close")[:, SKILLS.index(s)]
        far = run.accuracy(length, test_set="far")[:, SKILLS.index(s)]
        distance[s] = {"close": round(float(close.mean()), 4),
                       "far": round(float(far.mean()), 4), **t_test(close, far)}
    out["distance"] = distance
    sizes = {}
    for s in COUNTING:
        small = run.accuracy(length, numerosities=SMALL)[:, SKILLS.index(s)]
        large = run.accuracy(length, numerosities=LARGE)[:, SKILLS.index(s)]
        sizes[s] = {"small": round(float(small.mean()), 4),
                    "large": round(float(large.mean()), 4), **t_test(small, large)}
    out["set_size"] = sizes
    if run.has_per_step:
        out["final_number_step"] = {s: _summary_of(v) for s, v in _by_skill(
            run.accuracy(length, metric="number_step"), SKILLS).items()}
        out["final_gesture_step"] = {s: _summary_of(v) for s, v in _by_skill(
            run.accuracy(length, metric="gesture_step"), SKILLS).items()}
    if curves:
        out["kept_skills"] = kept_skills(run, length)
    return out


# Skills 1-3 through a main training (paper: "close to 100 %"), by the metric each skill
# is about: do-nothing's words and gesture, pointing's gesture, recitation's words.
KEPT = (("do_nothing", "number"), ("do_nothing", "gesture"), ("pointing", "gesture"),
        ("recitation", "number"))
KEPT_FROM = 200       # the skills read again from here on, the stage's start behind them


def kept_skills(run: Run, length: int) -> dict:
    """Per skill 1-3 and metric (per sequence, and per step where recorded): the mean
    over seeds at the main training's start and end, at its lowest evaluation point,
    and at its lowest from iteration ``KEPT_FROM`` on."""
    out = {}
    for skill, metric in KEPT:
        for m in (metric, f"{metric}_step") if run.has_per_step else (metric,):
            its, acc = run.curve(length, metric=m)
            mean = np.nanmean(acc[:, :, SKILLS.index(skill)], axis=0)         # [points]
            low = int(np.nanargmin(mean))
            late = np.flatnonzero(np.asarray(its) >= KEPT_FROM)
            late_low = int(late[np.nanargmin(mean[late])]) if len(late) else low
            out[f"{skill} {m}"] = {"start": round(float(mean[0]), 4),
                                   "end": round(float(mean[-1]), 4),
                                   "lowest": round(float(mean[low]), 4),
                                   "lowest_at": int(its[low]),
                                   "lowest_from": KEPT_FROM,
                                   "lowest_later": round(float(mean[late_low]), 4),
                                   "lowest_later_at": int(its[late_low])}
    return out


def study_statistics(run: Run) -> dict:
    """The statistics of every length of the run; ``chosen_length`` is the one the
    paper's analysis uses (Study 3: closest to the children's 70 %; else the only one)."""
    lengths = run.lengths
    chosen = choose_length(run) if len(lengths) > 1 else lengths[0]
    main = run.config.main
    grid = list(main.run_lengths)
    coarse = [L for L in grid if L in lengths]       # a bisection trains some of them
    search = {"coarse": coarse, "refine": main.search.refine if main.search else 0,
              "fine": [L for L in lengths if L not in grid]}
    if main.search and main.search.strategy != "grid":
        search.update(strategy=main.search.strategy, grid=grid)
    return {"study": run.config.study, "seeds": len(run.runs_of(lengths[0])),
            "lengths": lengths, "chosen_length": chosen, "search": search,
            "mean_counting_by_length": {str(L): round(mean_counting(run, L), 4)
                                        for L in lengths},
            "by_length": {str(L): statistics_at(run, L) for L in lengths}}


def headline(st: dict) -> dict:
    """What ``summary.json`` keeps of the statistics: the ANOVA, Tukey's p per pair, the
    children t-tests (at the chosen length) and the chosen length."""
    at = st["by_length"][str(st["chosen_length"])]
    return {"chosen_length": st["chosen_length"], "search": st["search"],
            "mean_counting_by_length": st["mean_counting_by_length"],
            "anova": at["anova"], "tukey": at["tukey"],
            "children": {s: {k: v[k] for k in ("model", "children", "t", "df", "p")}
                         for s, v in at["children"].items()}}
