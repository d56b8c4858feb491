"""``jcount beyond RUN_DIR``'s outputs (decisions.md "Beyond the paper"): the per-seed
arrays (``beyond.npz``), their statistics over seeds (``beyond.json``), ``report.md``
and ``figures/``, in a folder of their own (``results/beyond/<run>``)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jcount import JcountError, beyond
from jcount.beyond import anatomy
from jcount.beyond.beyond_statistics import LABEL, mci, paired, statistics
from jcount.findings import analysis
from jcount.io import atomic_path, code_commit, json_safe, load_npz, save_npz
from jcount.model import puppet
from jcount.scene.skills import COUNTING, SKILLS

def findings(st: dict) -> list[tuple[str, bool, str]]:
    """(statement, holds, numbers): what a researcher would ask of these analyses first,
    stated before any was run (decisions.md "Beyond the paper")."""
    pu, pt, h4 = st["puppet"], st["anatomy"]["pointing"], st["hidden4"]
    sig = lambda d: _finite(d["p"]) and d["p"] < 0.05
    lower = all(sig(pu[e]["right_vs_correct"]) and pu[e]["right"]["mean"]
                < pu[e]["right_correct_puppet"]["mean"] for e in ("skip", "double"))
    # (a paired test's p is finite only where both means are)
    follows = all(_finite(pu[e]["follows"]["mean"]) and _finite(pu[e]["final"]["mean"])
                  and pu[e]["follows"]["mean"] > pu[e]["final"]["mean"]
                  for e in ("skip", "double"))
    predicts = (sig(pt["wrong_after_vs_without"]) and pt["wrong_after_pointing_error"]["mean"]
                > pt["wrong_without_pointing_error"]["mean"])   # (both finite when sig)
    line = all(_finite(h4["rho"][s]["mean"]) and h4["rho"][s]["mean"] > 0.9
               for s in COUNTING)
    same = not sig(h4["rho_pointing_vs_no_pointing"])
    nums = lambda e: (f"{e}: number {_ci(pu[e]['right'])} vs correct puppet "
                      f"{_ci(pu[e]['right_correct_puppet'])}, {_p(pu[e]['right_vs_correct'])}")
    return [
        ("an erring puppet lowers number accuracy (skip and double point, p < 0.05)", lower,
         "; ".join(nums(e) for e in ("skip", "double"))),
        ("the count follows the puppet's error (final answers on its points more often "
         "than on n)", follows,
         "; ".join(f"{e}: on its points {_ci(pu[e]['follows'])}, n {_ci(pu[e]['final'])}"
                   for e in ("skip", "double"))),
        ("a pointing error predicts a wrong count (p < 0.05)", predicts,
         f"wrong after one {_ci(pt['wrong_after_pointing_error'])}, without "
         f"{_ci(pt['wrong_without_pointing_error'])}, {_p(pt['wrong_after_vs_without'])}"),
        ("Hidden 4 orders the words along one component (mean rho > 0.9, every counting "
         "skill)", line, ", ".join(f"{LABEL[s]} {_num(h4['rho'][s]['mean'])}" for s in COUNTING)),
        ("that order is the same with and without pointing (rho, n.s.)", same,
         _p(h4["rho_pointing_vs_no_pointing"])),
    ]


def _finite(x) -> bool:
    """A number, and finite (statistics read back from JSON hold None for NaN)."""
    return x is not None and bool(np.isfinite(x))


def _num(x, digits: int = 3) -> str:
    return f"{x:.{digits}f}" if _finite(x) else "n/a"


def _pct(x) -> str:
    return f"{100 * x:.1f} %" if _finite(x) else "n/a"


def _ci(d: dict) -> str:
    return f"{_pct(d['mean'])} ± {_pct(d['ci'])}" if d["seeds"] else "n/a"


def _p(d: dict) -> str:
    if not _finite(d["p"]):
        return "n/a"
    return f"t({d['df']}) = {d['t']:.2f}, " + ("p < 0.001" if d["p"] < 0.001
                                               else f"p = {d['p']:.3f}")


def markdown_table(header, rows) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(map(str, r)) + " |" for r in rows])


def report_text(meta: dict, st: dict, figs: list[str]) -> str:
    pu, an, h4 = st["puppet"], st["anatomy"], st["hidden4"]
    lines = [f"# Beyond the paper: {meta['run']}", "",
             f"The final networks of `{meta['run']}` ({meta['seeds']} seeds, study "
             f"{meta['study']}, scale `{meta['scale']}`) on the standard test set of their "
             f"main training, with no more training. This report: `{meta['command']}` "
             f"(docs/design.md, \"Beyond the paper\"). Means over seeds with 95 % CIs; "
             f"paired t-tests over seeds.", "",
             "## Findings", ""]
    lines += markdown_table(["question", "here", "numbers"],
                    [[q, "yes" if ok else "**no**", nums] for q, ok, nums in findings(st)])
    lines += ["", "## The puppet-incorrect condition", "",
             "Alibali & DiRusso's condition 6, which the paper left out: the puppet skips a "
             "ball, or points at one ball twice (every ball of every test layout in turn; "
             "a skip needs two balls, a double point at most nine). The network's words "
             "are right when they count the balls. A count that follows the puppet ends "
             "on its points made: one short after a skip, one long after a double point.",
             ""]
    rows = []
    for name in puppet.ERRORS:
        d = pu[name]
        vs = lambda w: (f"{_ci(d[w + '_correct_puppet'])}; {_p(d[w + '_vs_correct'])}"
                        if name != "correct" else "")
        rows.append([name, d["sequences_per_seed"], _ci(d["right"]), _ci(d["final"]),
                     _ci(d["follows"]), vs("right"), vs("final")])
    lines += markdown_table(["puppet", "sequences per seed", "number accuracy", "final answer n",
                     "final answer = puppet's points", "correct puppet, same n: number; "
                     "vs", "correct puppet, same n: final; vs"], rows)
    lines += ["", "The final answer minus n (share of sequences):", ""]
    offs = [str(o) for o in beyond.OFFSETS]
    lines += markdown_table(["puppet"] + [("<= " if o == offs[0] else ">= " if o == offs[-1] else "")
                                  + o for o in offs],
                    [[name] + [_pct(pu[name]["final_minus_n"][o]) for o in offs]
                     for name in puppet.ERRORS])
    lines += ["", "## The anatomy of counting errors", "",
              "Each wrong counting sequence by what its words did "
              "(`jcount/beyond/anatomy.py`), by the first that applies: went on past the "
              "last ball (the words in order, held at a word past n), after the count "
              "(the first n words the count, but n not "
              "held after it: a word more and back, or back to an earlier one), other (a "
              "zero, or a word going down, during the count), a skipped word (a word "
              "follows the one before by two or more), a repeated word (held, then "
              "counting on), stopped early (in order, held before n). Shares of the wrong "
              "sequences, all seeds pooled. The child literature's categories are the "
              "first four and the last; the network also says words after its count, "
              "where a child falls silent, hence after the count.", ""]
    rows = [[LABEL[s], _pct(an[s]["wrong"])] + [_pct(an[s]["by_kind"][k])
                                                for k in anatomy.WORD_ERRORS]
            for s in COUNTING]
    rows += [[f"puppet-incorrect: {e}", _pct(pu[e]["wrong"])] + [_pct(pu[e]["wrong_by_kind"][k])
                                               for k in anatomy.WORD_ERRORS]
             for e in puppet.ERRORS[1:]]
    lines += markdown_table(["condition", "wrong"] + [k.replace("_", " ")
                                              for k in anatomy.WORD_ERRORS], rows)
    pt = an["pointing"]
    lines += ["", "In counting with pointing, its own pointing beside its words: the first "
              "pointing error of each sequence (against its own earlier points: a column "
              "with no ball, base while balls are left, a point after the last ball, a "
              "ball skipped, a ball pointed at again) by the words' error (all seeds, "
              "sequences):", ""]
    cols = ["right"] + list(anatomy.WORD_ERRORS)
    lines += markdown_table(["first pointing error"] + [c.replace("_", " ") for c in cols],
                    [[p.replace("_", " ")] + [row[c] for c in cols]
                     for p, row in pt["cross"].items()])
    lag = pt["lag"]
    lines += ["",
              f"- Sequences with a pointing error: {_pct(pt['sequences_with_pointing_error'])}. "
              f"Counts wrong after a pointing error: {_ci(pt['wrong_after_pointing_error'])}; "
              f"without one: {_ci(pt['wrong_without_pointing_error'])} "
              f"({_p(pt['wrong_after_vs_without'])}).",
              f"- Step by step ({lag['sequences']} sequences with both errors): the first "
              f"wrong word comes at the step of the first pointing error in "
              f"{_pct(lag['same_step'])}, at the next step (whose image shows that hand) "
              f"in {_pct(lag['next_step'])}, later in {_pct(lag['later'])}, and before it "
              f"in {_pct(lag['word_first'])}.",
              f"- Of the {pt['wrong_with_pointing_error']} wrong counts with a pointing "
              f"error, {_pct(pt['final_is_own_points'])} end on the number of points the "
              f"network made (a count that follows its own pointing).", ""]
    lines += ["## Hidden 4 over a count", "",
              "Hidden 4's activations at each counting step (the steps whose word is a new "
              "one, t < n; recitation: t < 10), principal components fitted per seed on the "
              "three counting skills' steps together; each skill's mean state at each word "
              "projected on them. An ordered number line: Spearman's rho between the word "
              "and the first component (its sign set so the counting skills' pooled rho is "
              "positive). Apart: the mean distance between two skills' states at the same "
              "word, in units of one word's step.", ""]
    lines += [f"Explained variance of components 1-3: "
              + ", ".join(_ci(e) for e in h4["explained"]) + ".", ""]
    far = h4["rho_far"]
    lines += markdown_table(["skill", "rho (word, component 1)", "seeds with rho > 0.9",
                     "rho (word, distance from one)", "seeds with rho > 0.9"],
                    [[LABEL[s], f"{_num(d['mean'])} ± {_num(d['ci'])}", _pct(d["above_0_9"]),
                      f"{_num(far[s]['mean'])} ± {_num(far[s]['ci'])}",
                      _pct(far[s]["above_0_9"])] for s, d in h4["rho"].items()])
    lines += ["", "The means lie on an arc over components 1-2 (the figure), and rho on "
              "component 1 alone misses an order along a bent line; the distance from the "
              "state at \"one\" (in all of Hidden 4) keeps it. We added that measure after "
              "seeing the arc in Study 2; the question above keeps the one stated first."]
    lines += ["", f"Pointing vs no pointing, rho: {_p(h4['rho_pointing_vs_no_pointing'])}.",
              ""]
    lines += markdown_table(["skills", "apart (word steps)"],
                    [[k.replace("-", " vs "), f"{_num(d['mean'], 2)} ± {_num(d['ci'], 2)}"]
                     for k, d in h4["apart"].items()])
    lines += [""]
    if "beside" in st:
        lines += beside_lines(st["beside"], meta["run"])
    lines += ["## Figures", ""] + [f"![{f}](figures/{f})" for f in figs]
    return "\n".join(lines) + "\n"


def default_out(run_dir: str | Path) -> Path:
    return Path("results") / "beyond" / Path(run_dir).resolve().name


def write_beyond(run_dir: str | Path, out: str | Path | None = None,
                 progress: bool = True, beside_dir: str | Path | None = None) -> Path:
    """Analyse the run in ``run_dir`` and write ``out`` (default results/beyond/<run>):
    ``beyond.npz``, ``beyond.json``, ``report.md``, ``figures/``; with ``beside_dir``,
    the run beside that base run (``beside``; its analysis already written). Returns
    the report."""
    from jcount.beyond import beyond_figures
    from jcount.findings import report
    run = analysis.load_run(run_dir)
    beyond.check_run(run)
    base = load_base(beside_dir, run) if beside_dir is not None else None
    out = Path(out) if out is not None else default_out(run_dir)
    if out.exists() and not out.is_dir():
        raise JcountError(f"--out {out} is a file, not a folder")
    if out.resolve() == run.path.resolve():
        raise JcountError("--out must be a folder of its own, not the run's")
    rerun = f"{report.rerun_command(run, len(run.seeds))} --out {run.path}-rerun"
    r = beyond.analyse(run, rerun, progress=progress)
    st = statistics(r)
    command = f"jcount beyond {run_dir} --out {out}"
    if base is not None:
        st["beside"] = beside(run, r, *base)
        command += f" --beside {beside_dir}"
    meta = {"run": str(run_dir), "seeds": len(run.seeds), "seed_list": list(run.seeds),
            "study": run.config.study, "scale": run.config.scale,
            "config_digest": run.config.digest(), "commit": code_commit(),
            "command": command}
    out.mkdir(parents=True, exist_ok=True)
    save_npz(out / "beyond.npz", r, compress=True)
    with atomic_path(out / "beyond.json") as tmp:
        tmp.write_text(json.dumps(json_safe({**meta, "statistics": st}), indent=1) + "\n")
    figs = beyond_figures.figures(r, st, out / "figures")
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(report_text(meta, st, figs))
    return out / "report.md"


def load_beyond(path: str | Path) -> tuple[dict, dict]:
    """A ``write_beyond`` folder: (per-seed arrays, beyond.json)."""
    path = Path(path)
    if not (path / "beyond.npz").exists():
        raise JcountError(f"{path} holds no analysis: run `jcount beyond RUN_DIR --out "
                          f"{path}` first")
    r = dict(load_npz(path / "beyond.npz", "analysis", "run jcount beyond again"))
    return r, json.loads((path / "beyond.json").read_text())


# ---------------------------------------------------------------------------------------
# A run beside its base: two runs of one study with the same seeds and the same
# pre-training, whose main trainings differ (the training with an erring puppet,
# studies/study2_puppet_incorrect.toml, beside Study 2), compared seed by seed: the
# paper's accuracies at the end and what these analyses measured of each run's final
# networks; paired t-tests over seeds (a seed's two networks start from one pre-trained
# network). ``jcount beyond RUN_DIR --beside BASE_DIR``.

def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def differences(run: analysis.Run, base: analysis.Run) -> list[str]:
    """The config fields in which ``run`` differs from ``base`` ("field: run's vs
    base's"; a field one of them omits reads "(default)")."""
    a, b = (_flat(r.config.to_dict()) for r in (run, base))
    a.pop("description", None), b.pop("description", None)
    return [f"{k}: {a.get(k, '(default)')} vs {b.get(k, '(default)')}"
            for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def check_pair(run: analysis.Run, base: analysis.Run) -> list[str]:
    """Before any compile: the two runs can be paired seed by seed. Returns how they
    differ."""
    where = f"{run.path} beside {base.path}"
    if run.config.study != base.config.study:
        raise JcountError(f"{where}: runs of different studies ({run.config.study} and "
                          f"{base.config.study}); a run is set beside a run of its own study")
    if list(run.seeds) != list(base.seeds):
        raise JcountError(f"{where}: different seeds ({run.seeds[0]}-{run.seeds[-1]} and "
                          f"{base.seeds[0]}-{base.seeds[-1]}); a paired comparison needs "
                          f"the same seeds")
    if run.config.pretraining_key() != base.config.pretraining_key():
        raise JcountError(f"{where}: different pre-trainings; a paired comparison needs "
                          f"each seed's two networks to start from one pre-trained network")
    diff = differences(run, base)
    if not diff:
        raise JcountError(f"{where}: the same config; there is nothing to compare")
    return diff


def beside_measures(run: analysis.Run, r: dict) -> dict[str, np.ndarray]:
    """Per seed [S]: each measure the comparison reports, by its label."""
    acc = run.accuracy(run.lengths[-1])                                   # [S, 6]
    out = {f"number accuracy, {s.replace('_', ' ')}": acc[:, SKILLS.index(s)]
           for s in SKILLS[:3]}
    out.update({f"number accuracy, {LABEL[s]}": acc[:, SKILLS.index(s)] for s in COUNTING})
    gesture = run.accuracy(run.lengths[-1], metric="gesture")
    out["gesture accuracy, pointing"] = gesture[:, SKILLS.index("pointing")]
    n = r["puppet_n"]
    for e, name in enumerate(puppet.ERRORS):
        out[f"puppet {name}: number accuracy"] = beyond.rate(r["puppet_right"][:, e], n[:, e])
        out[f"puppet {name}: final answer n"] = beyond.rate(r["puppet_final"][:, e], n[:, e])
        if e:
            out[f"puppet {name}: final answer = the puppet's points"] = beyond.rate(
                r["puppet_follows"][:, e], n[:, e])
    after, without = beyond.wrong_after(r["cross"])
    out["counting with pointing: wrong after a pointing error"] = after
    out["counting with pointing: wrong without one"] = without
    for i, s in enumerate(COUNTING):
        out[f"Hidden 4 rho (word, component 1), {LABEL[s]}"] = r["h4_rho"][:, i]
    return out


def beside(run: analysis.Run, r: dict, base: analysis.Run, base_r: dict) -> dict:
    """{"base": path, "differs": [...], "rows": [[label, run's, base's, paired], ...]}:
    each measure's mean ± CI over seeds in both runs and the paired t-test (run - base)."""
    diff = check_pair(run, base)
    a, b = beside_measures(run, r), beside_measures(base, base_r)
    return {"base": str(base.path), "differs": diff,
            "rows": [[k, mci(a[k]), mci(b[k]), paired(a[k], b[k])] for k in a]}


def load_base(path: str | Path, run: analysis.Run) -> tuple[analysis.Run, dict]:
    """The base run and its ``jcount beyond`` arrays (at their default place), checked to
    pair with ``run``: before the run's own analysis compiles anything."""
    base = analysis.load_run(path)
    check_pair(run, base)
    where = default_out(base.path)
    if not (where / "beyond.npz").exists():
        raise JcountError(f"--beside {path}: its analysis is not in {where}; run `jcount "
                          f"beyond {path}` first")
    r, _ = load_beyond(where)
    return base, r


def beside_lines(cmp: dict, run: str) -> list[str]:
    lines = [f"## Beside `{cmp['base']}`", "",
             f"The same seeds and the same pre-trained networks as `{cmp['base']}`; the "
             f"main trainings differ in: " + "; ".join(f"`{d}`" for d in cmp["differs"])
             + f" (`{run}` vs `{cmp['base']}`). Each measure per seed in both runs; the "
             "t-test is paired over seeds (this run minus the base). The puppet's rows "
             "are the test-time condition above, in both runs.", ""]
    rho = lambda d: f"{_num(d['mean'])} ± {_num(d['ci'])}" if d["seeds"] else "n/a"
    lines += markdown_table(["measure", "this run", "base", "paired"],
                    [[k] + [(rho if "rho" in k else _ci)(d) for d in (a, b)] + [_p(p)]
                     for k, a, b, p in cmp["rows"]])
    return lines + [""]
