"""``jcount report DIR``: a study run's figures and ``report.md`` (decisions.md "Studies"),
from the files the run wrote. Every statistic with its degrees of freedom and p, the
paper's value beside ours, and which of the paper's findings hold (the figures are
``study_figures``'s)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jcount import reference
from jcount import config as config_mod
from jcount.findings import analysis
from jcount.findings.analysis import LABELS, Run
from jcount.findings.study_figures import SHORT, figures
from jcount.io import atomic_path, json_safe
from jcount.scene.skills import COUNTING, SKILLS
from jcount.runfolder.files import write_summary
from jcount.runfolder.metrics import select

PAIRS = ("count_point-count_nopoint", "count_point-puppet", "count_nopoint-puppet")

def _fmt_p(p) -> str:
    if p is None or not np.isfinite(p):
        return "p = n/a"
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"


# Degenerate statistics, worded for what they are: with no variance within the groups
# (every seed scores the same), a test statistic is infinite when the means differ and
# undefined (0 / 0) when they do not.
NO_VARIANCE = "no variance: every seed scores the same"


def fmt_stat(name: str, value, p, df_within: int | None = None) -> str:
    if df_within == 0:
        return f"{name} undefined (one seed per group: no variance to test against)"
    if value is None or np.isnan(value):
        return f"{name} undefined ({NO_VARIANCE}, and the means are equal)"
    if np.isinf(value):
        return f"{name} = {'-' if value < 0 else ''}inf ({NO_VARIANCE}; the means differ)"
    return f"{name} = {value:.2f}, {_fmt_p(p)}"


def _fmt_t(t: dict) -> str:
    return fmt_stat(f"t({t['df']})", t["t"], t["p"], t["df"])


def _not_significant(p) -> bool:
    """No significant difference: p >= 0.05, or no p at all (two groups with no variance
    and equal means do not differ)."""
    return p is None or not np.isfinite(p) or p >= 0.05


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


# ---------------------------------------------------------------------------------------
# Findings: the paper's orderings, tested on our numbers

def _significant(at: dict, pair: str) -> bool:
    p = at["tukey"][pair]
    return p is not None and np.isfinite(p) and p < 0.05


def _mean(at: dict, skill: str) -> float:
    return at["final"][skill]["mean"]


def _greater(at: dict, a: str, b: str) -> bool:
    """a > b: higher mean and Tukey p < 0.05."""
    pair = f"{a}-{b}" if f"{a}-{b}" in at["tukey"] else f"{b}-{a}"
    return _mean(at, a) > _mean(at, b) and _significant(at, pair)


class Finding(NamedTuple):
    """One of the paper's findings, read on a study's statistics."""
    id: str            # what the finding is about ("best", "distance", ...): FINDINGS
    statement: str     # the paper's finding, in words
    holds: bool        # whether it holds here
    numbers: str       # our numbers for it


# every finding's id, and the studies that state it (paper, "Experimental studies")
FINDINGS = {"best": (1,), "worst": (1,), "puppet_as_pointing": (2,),
            "above_nopoint": (2,), "order": (3,), "children": (3,),
            "distance": (1, 2, 3), "set_size": (1, 2, 3)}


def findings(study: int, at: dict) -> list[Finding]:
    """The paper's findings for a study, each with whether it holds on the study's
    statistics ``at`` and our numbers."""
    m = {s: _mean(at, s) for s in COUNTING}
    nums = ", ".join(f"{SHORT[s]} {_pct(m[s])}" for s in COUNTING)
    tk = at["tukey"]
    tukeys = "; ".join(f"{SHORT[a]} vs {SHORT[b]} {_fmt_p(tk[f'{a}-{b}'])}"
                       for a, b in (p.split("-") for p in PAIRS))
    out = []
    if study == 1:
        out.append(("best", "counting with pointing is best",
                    m["count_point"] == max(m.values())
                    and _greater(at, "count_point", "count_nopoint")
                    and _greater(at, "count_point", "puppet"), f"{nums}; {tukeys}"))
        out.append(("worst", "the puppet condition is worst",
                    m["puppet"] == min(m.values()), nums))
    elif study == 2:
        same = not _significant(at, "count_point-puppet")
        out.append(("puppet_as_pointing", "puppet ~ pointing (no significant difference)",
                    same, f"{nums}; pointing vs puppet {_fmt_p(tk['count_point-puppet'])}"))
        out.append(("above_nopoint", "both above no pointing",
                    _greater(at, "count_point", "count_nopoint")
                    and _greater(at, "puppet", "count_nopoint"), f"{nums}; {tukeys}"))
    elif study == 3:
        out.append(("order", "pointing > puppet > no pointing",
                    _greater(at, "count_point", "puppet")
                    and _greater(at, "puppet", "count_nopoint"), f"{nums}; {tukeys}"))
        ch = at["children"]
        same = all(_not_significant(ch[s]["p"]) for s in COUNTING)
        out.append(("children", "no condition differs from the children", same,
                    "; ".join(f"{SHORT[s]} {_fmt_t(ch[s])}" for s in COUNTING)))
    d = at["distance"]
    out.append(("distance",
                "close rows counted at least as well as far rows (difference n.s.)",
                all(d[s]["close"] >= d[s]["far"] and _not_significant(d[s]["p"])
                    for s in ("count_point", "puppet")),
                "; ".join(f"{SHORT[s]} close {_pct(d[s]['close'])} far {_pct(d[s]['far'])} "
                          f"{_fmt_t(d[s])}" for s in ("count_point", "puppet"))))
    z = at["set_size"]
    out.append(("set_size", "small sets (1-5) counted better than large (6-10), p < 0.001",
                all(z[s]["small"] > z[s]["large"] and z[s]["p"] is not None
                    and z[s]["p"] < 0.001 for s in COUNTING),
                "; ".join(f"{SHORT[s]} {_pct(z[s]['small'])} vs {_pct(z[s]['large'])} "
                          f"{_fmt_t(z[s])}" for s in COUNTING)))
    return [Finding(*f) for f in out]


# ---------------------------------------------------------------------------------------
# report.md

def markdown_table(header, rows) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


def _section(run: Run, study: int, at: dict, paper: dict) -> list[str]:
    L = at["length"]
    lines = [f"### Final accuracy at L = {L} (mean over seeds, 95 % CI)", ""]
    step = "final_number_step" in at
    per_step = lambda s: ([_pct(at["final_number_step"][s]["mean"]),
                           _pct(at["final_gesture_step"][s]["mean"])] if step else [])
    curves = "middle" in at        # else evaluated at its end only (``search.curves``)
    middle = lambda s: ([f"{_pct(at['middle'][s]['mean'])} ± {_pct(at['middle'][s]['ci95'])}"]
                        if curves else [])
    rows = [[LABELS[s], *middle(s),
             f"{_pct(at['final'][s]['mean'])} ± {_pct(at['final'][s]['ci95'])}",
             _pct(at["final_gesture"][s]["mean"]), *per_step(s)] for s in COUNTING]
    rows += [[f"{s} (skill {SKILLS.index(s) + 1})", *([""] if curves else []),
              _pct(at["final"][s]["mean"]), _pct(at["final_gesture"][s]["mean"]),
              *per_step(s)]
             for s in ("do_nothing", "pointing", "recitation")]
    lines += markdown_table(["condition"] + ([f"number at {at['middle_iteration']}"] if curves
                                     else [])
                    + [f"number at {L}", f"gesture at {L}"]
                    + ([f"number per step at {L}", f"gesture per step at {L}"] if step
                       else []), rows)
    lines += ["", "Per sequence: all 15 steps right; per step: the fraction of the steps "
                  "right (a Keras `accuracy`)." if step else ""]
    if curves:
        lines += ["", "### Skills 1-3 through the main training (paper: close to 100 %)", ""]
        rows = [[name, _pct(v["start"]), _pct(v["end"]), f"{_pct(v['lowest'])} at "
                 f"{v['lowest_at']}", f"{_pct(v['lowest_later'])} at {v['lowest_later_at']}"]
                for name, v in at["kept_skills"].items()]
        lines += markdown_table(["skill, metric", "at 0", f"at {L}", "lowest (iteration)",
                                 f"lowest from {analysis.KEPT_FROM}"], rows)
    else:
        lines += ["", f"(L = {L} was evaluated at its end only: the search keeps the chosen "
                      f"length's curves alone, `search.curves = \"chosen\"`.)"]
    a = at["anova"]
    lines += ["", "### Statistics", ""]
    rows = [["one-way ANOVA over skills 4-6",
             fmt_stat(f"F({a['df'][0]}, {a['df'][1]})", a["F"], a["p"], a["df"][1]),
             paper.get("anova", "") if L == paper.get("length") else ""]]
    for pair in PAIRS:
        x, y = pair.split("-")
        rows.append([f"Tukey HSD: {SHORT[x]} vs {SHORT[y]}", _fmt_p(at["tukey"][pair]),
                     paper.get("tukey", {}).get(pair, "") if L == paper.get("length") else ""])
    for s in COUNTING:
        c = at["children"][s]
        rows.append([f"vs children, {SHORT[s]} (model {_pct(c['model'])}, children "
                     f"{_pct(c['children'])})", _fmt_t(c),
                     paper.get("children", {}).get(s, "") if L == paper.get("length") else ""])
    for s in COUNTING:
        d = at["distance"][s]
        rows.append([f"close vs far rows, {SHORT[s]} ({_pct(d['close'])} vs {_pct(d['far'])})",
                     _fmt_t(d), paper.get("distance", {}).get(s, "")
                     if L == paper.get("length") else ""])
    for s in COUNTING:
        z = at["set_size"][s]
        rows.append([f"small vs large sets, {SHORT[s]} ({_pct(z['small'])} vs "
                     f"{_pct(z['large'])})", _fmt_t(z), paper.get("set_size", {}).get(s, "")
                     if L == paper.get("length") else ""])
    lines += markdown_table(["test", "ours", "paper"], rows)
    return lines


def rerun_command(run: Run, n_seeds: int) -> str:
    """The ``jcount study`` command of the run (its study file and first seed, as its
    summary records them), without ``--out``."""
    summary = run.summary or {}
    first = (summary.get("seed_list") or list(run.seeds) or [0])[0]
    return (f"jcount study {summary.get('source', run.config.study)} --seeds {n_seeds}"
            + (f" --first-seed {first}" if first else "") + f" --scale {run.config.scale}")


def _beyond_links(run: Run) -> list[str]:
    """Links to the analyses beyond the paper of this run's networks (Study 3's: of its
    chosen length, ``study3_chosen``) and to its robustness report, where they are
    beside it (``results/beyond/``, ``results/robustness/``)."""
    base = run.path.parent
    names = [run.path.name] + (["study3_chosen"] if run.config.main.search else [])
    links = [f"- [{base.name}/beyond/{n}](../beyond/{n}/report.md): the puppet-incorrect "
             f"condition, the anatomy of errors, Hidden 4 (`jcount beyond`)"
             for n in names if (base / "beyond" / n / "report.md").exists()]
    rob = base / "robustness" / f"study{run.config.study}" / "report.md"
    if rob.exists() and run.path.name == f"study{run.config.study}":
        links.append(f"- [{base.name}/robustness/study{run.config.study}](../robustness/"
                     f"study{run.config.study}/report.md): which findings hold with "
                     f"other seeds and another rendering (`jcount robustness`)")
    return ["", "## Beyond the paper", ""] + links if links else []


def report_text(run: Run, st: dict, figs: list[str], description: str = "") -> str:
    """``description``: the study's (its file's ``description``), the report's first
    words; a study is described by the layer that reads the study files
    (``write_report(..., describe=)``)."""
    cfg = run.config
    study = cfg.study
    paper = reference.PAPER.get(study, {})
    L = st["chosen_length"]
    at = st["by_length"][str(L)]
    pre = {s.name: run.metrics[s.name]["accuracy"][:, -1] for s in cfg.pretraining}
    lines = [f"# Study {study} report: {run.path.name}", "",
             (f"{description}. " if description else "")
             + f"{st['seeds']} seeds, scale `{cfg.scale}`, "
             f"main training {cfg.main.iterations} iterations"
             + (f" (lengths {st['lengths']})" if len(st["lengths"]) > 1 else "") + ".",
             f"Rerun: `{rerun_command(run, st['seeds'])} "
             f"--out {run.path.parent / (run.path.name + '-rerun')}` (a folder of its own: "
             f"a run never overwrites one); "
             f"this report: `jcount report {run.path}`. Accuracy: number accuracy (all 15 "
             f"words right) on the standard test set, per seed the mean over numerosities "
             f"1-10; tests over seeds (scipy.stats).", ""]
    lines += ["## The paper's findings, here", ""]
    rows = [[f.statement, "holds" if f.holds else "**does not hold**", f.numbers]
            for f in findings(study, at)]
    lines += markdown_table([f"paper ({paper.get('figure', '')})", f"ours at L = {L}", "numbers"], rows)
    lines += ["", "## Pre-training (paper Fig. 7: all three skills almost perfect)", ""]
    rows = []
    step = run.has_per_step
    for s in cfg.pretraining:
        acc = pre[s.name]
        mean_of = lambda skill, metric: _pct(select(acc, skill=skill, metric=metric).mean())
        recite = [mean_of("recitation", "number")] + (
            [mean_of("recitation", "number_step")] if step else [])
        rows.append([s.name, mean_of("do_nothing", "number"), mean_of("do_nothing", "gesture"),
                     mean_of("pointing", "gesture"),
                     *([mean_of("pointing", "gesture_step")] if step else []),
                     *(recite if s.train_number else ["(not trained)"] * len(recite))])
    lines += markdown_table(["after", "do-nothing number", "do-nothing gesture", "pointing gesture"]
                    + (["pointing gesture per step"] if step else [])
                    + ["recitation number"] + (["recitation per step"] if step else []),
                    rows)
    cal = {f: getattr(cfg, f) for f in config_mod.TRAINING_FIELDS
           if f != "closed_share" or cfg.feedback == "mix"}
    cal["conv biases from"] = cfg.network.conv_bias_init
    lines += ["", "Training: " + ", ".join(f"{k} {v}" for k, v in cal.items()) +
              f", reduction {cfg.reduction} (the calibrated unknowns: docs/design.md, "
              f"Calibration)."]
    if len(st["lengths"]) > 1:
        lines += ["", "## Length search (paper: L = 2000 gave 93 %, L = 1050 gave 72.1 %)",
                  ""]
        search = st.get("search", {"coarse": st["lengths"], "fine": [], "refine": 0})
        rows = [[x, "coarse" if x in search["coarse"] else "fine",
                 _pct(st["mean_counting_by_length"][str(x)]),
                 _pct(paper.get("mean_counting", {}).get(str(x), np.nan))
                 if str(x) in paper.get("mean_counting", {}) else "",
                 "**chosen**" if x == L else ""] for x in st["lengths"]]
        lines += markdown_table(["L", "search", "mean of skills 4-6", "paper", ""], rows)
        fine = (f"then every {search['refine']} between the two coarse lengths that bracket "
                f"it next to the closest: {search['fine']}" if search["fine"] else
                "no fine lengths (no neighbour of the closest coarse length brackets it)"
                if search["refine"] else "no fine phase")
        again = (" Each length was evaluated at its end only; the chosen one was then "
                 "trained again, alone, from the same pre-trained networks, with its curves "
                 "(`search.curves = \"chosen\"`: it trains the same, bit for bit)."
                 if cfg.main.search and cfg.main.search.curves == "chosen" else "")
        coarse = (f"by bisection (`search.strategy = \"bisect\"`) of the coarse grid "
                  f"{search['grid']}, the longest first: trained {search['coarse']}"
                  if search.get("strategy") == "bisect" else f"coarse {search['coarse']}")
        if search.get("strategy") == "bisect" and search["fine"]:
            fine = (f"then by bisection of the lengths every {search['refine']} between the "
                    f"two that bracket it: trained {search['fine']}")
        lines += ["", f"The search: {coarse}; {fine}. The chosen L is the "
                      f"one of all these closest to the children's "
                      f"{_pct(reference.CHILDREN_MEAN)}.{again}"]
    lines += [""] + _section(run, study, at, paper)
    # the chosen length in full, and the longest (the paper's other L): the others' numbers
    # are in summary.json's statistics
    for x in sorted({st["lengths"][-1]} - {L}):
        if x != L:
            lines += ["", f"## At L = {x}", ""] + _section(run, study, st["by_length"][str(x)],
                                                           paper)
    lines += _beyond_links(run)
    lines += ["", "## Figures", ""] + [f"![{f}](figures/{f})" for f in figs]
    lines += ["", "Children: Alibali & DiRusso (1999), n = 20, small sets; their SDs are not "
                  "published, so we take SD = sqrt(p (1 - p) / 2) (2 trials per child; "
                  "docs/design.md, Studies). t-tests are Student's (equal variances), "
                  "two-sided."]
    return "\n".join(lines) + "\n"


def write_report(run_dir: str | Path, describe=None) -> Path:
    """Figures, ``report.md`` and the statistics in ``summary.json`` of a study run;
    ``describe``: study number -> its description (``studies.description``, passed by
    the layers above, which read the study files)."""
    run = analysis.load_run(run_dir)
    st = analysis.study_statistics(run)
    figs = figures(run, st, run.path / "figures")
    path = run.path / "report.md"
    with atomic_path(run.path / "statistics.json") as tmp:
        tmp.write_text(json.dumps(json_safe(st), indent=1) + "\n")
    if run.summary:
        summary = dict(run.summary, statistics=json_safe(analysis.headline(st)))
        summary.setdefault("length", st["chosen_length"])   # summaries written before it
        write_summary(run.path / "summary.json", summary)
    with atomic_path(path) as tmp:
        tmp.write_text(report_text(run, st, figs,
                                   describe(run.config.study) if describe else ""))
    return path


def committed_run(name: str) -> tuple[Run, dict] | None:
    """For the notebooks: the run in ``results/<name>`` (looked for from the notebooks'
    folder and from the repository root) and its statistics; None while it holds none."""
    for base in (Path("../results"), Path("results")):
        if (base / name / "metrics.npz").exists():
            run = analysis.load_run(base / name)
            return run, analysis.study_statistics(run)
    print(f"results/{name} holds no run yet: run the study first")
    return None


def show_figures(run: Run, st: dict) -> None:
    """For the notebooks: draw the study's figures inline."""
    import tempfile

    from IPython.display import Image, display
    with tempfile.TemporaryDirectory() as tmp:
        for name in figures(run, st, Path(tmp)):
            display(Image(filename=str(Path(tmp) / name)))
