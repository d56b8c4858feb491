"""``jcount paper``: the paper's whole protocol as one resumable command (design.md "The
whole paper"): the shared pre-training, then Studies 1, 2 and 3 (Study 3 with its length
search), every seed as one program, in one process, so the pre-trained networks and
every compiled program are shared. Each study's folder is what ``jcount study`` writes
(its report included); ``report.md`` beside them indexes them with the findings table
(``findings_table``: results/README.md's is this table, generated, never typed) and what each
stage took.

The folders under ``--out`` are named as under ``results/`` (``pretrain-<scale>``,
``study<N>``, ``study<N>-quick``): ``jcount paper --out results --seeds 30 --scale
paper`` finds the committed runs complete, checks they are these configs and seeds, and
writes only the index."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from jcount import JcountError, reference, studies
from jcount.config import Config
from jcount.engine.memory import check_study_memory
from jcount.findings import analysis, report
from jcount.io import atomic_path, code_commit, json_safe, read_json
from jcount.runfolder.files import read_run_config
from jcount.studies import run

STUDIES = (1, 2, 3)
# "Almost perfect" (paper, Fig. 7, of the pre-training; "close to 100 %" of skills 1-3
# through the main trainings), read as at least this share of the sequences right.
ALMOST_PERFECT = 0.95
# Skills 1-3 by the metric each is about (``analysis.KEPT``), in the table's words.
KEPT_WORDS = {"do_nothing number": "do-nothing's words", "do_nothing gesture":
              "do-nothing's gesture", "pointing gesture": "pointing",
              "recitation number": "recitation"}


def folder_names(scale: str) -> dict:
    """{"pretraining": name, 1: name, 2: ..., 3: ...}: the folders under ``--out``, as
    ``jcount pretrain`` and ``jcount study`` name them under ``results/``."""
    return {"pretraining": f"pretrain-{scale}",
            **{n: Path(studies.default_out(n, scale)).name for n in STUDIES}}


def _state(folder: Path, cfg: Config, seeds) -> str:
    """"done" (a complete run of ``cfg`` and ``seeds``), "resume" (that run in
    progress), "new" (nothing there); a different run there is an error."""
    if (folder / "summary.json").exists():
        old, old_seeds = read_run_config(folder / "config.toml")
        if old != cfg or old_seeds != list(seeds):
            what = "seeds" if old == cfg else "config"
            raise JcountError(f"{folder} holds a complete run of another {what} "
                              f"({old.digest()}, seeds {old_seeds[0]}-{old_seeds[-1]}); "
                              f"choose another --out")
        return "done"
    if (folder / "config.toml").exists() and run.run_in_progress(folder):
        return "resume"
    return "new"


def _pretraining_done(folder: Path, cfg: Config, seeds) -> bool:
    if not (folder / "summary.json").exists():
        return False
    s = read_json(folder / "summary.json", "pre-training summary")
    if s.get("pretraining_key") != cfg.pretraining_key() or s.get("seed_list") != list(seeds):
        raise JcountError(f"{folder} holds another pre-training (key "
                          f"{s.get('pretraining_key')}, seeds {s.get('seed_list')}); "
                          f"choose another --out")
    return True


def run_paper(seeds, out: str | Path, scale: str = "paper", *, progress: bool = True,
              configs: dict | None = None, pretraining: Config | None = None,
              only=STUDIES) -> Path:
    """The pre-training and Studies 1-3 of ``seeds`` under ``out``, each skipped when
    complete and resumed when in progress; then ``out/report.md`` and ``out/paper.json``
    (each stage's wall time). ``configs`` ({1: cfg, 2: ..., 3: ...}) and ``pretraining``:
    in place of the packaged studies at ``scale`` (tests, a multiverse's universes);
    ``only``: the studies to run now (the index is written once all three are complete).
    Returns the index (``out`` while a study is missing)."""
    seeds = [int(s) for s in seeds]
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise JcountError(f"--out {out} is a file, not a folder")
    configs = configs or {n: studies.study_config(n, scale) for n in STUDIES}
    pre_cfg = pretraining or studies.pretraining_config(scale)
    keys = {n: c.pretraining_key() for n, c in configs.items()}
    if len(set(keys.values()) | {pre_cfg.pretraining_key()}) > 1:
        raise JcountError(f"the studies' pre-trainings differ ({keys}): the paper's "
                          f"protocol shares one")
    for cfg in configs.values():
        check_study_memory(cfg, seeds)
    names = folder_names(scale)
    # every folder checked before anything compiles
    pre_done = _pretraining_done(out / names["pretraining"], pre_cfg, seeds)
    states = {n: _state(out / names[n], configs[n], seeds) for n in STUDIES}
    timing = _read_timing(out)
    t0 = time.time()
    if not pre_done:
        from jcount.engine import cache
        _, metrics = cache.pretrain(pre_cfg, seeds, progress=progress)
        run.write_pretraining(out / names["pretraining"], pre_cfg, seeds, metrics)
        timing["pretraining"] = round(time.time() - t0, 1)
        _write_timing(out, timing)
    for n in only:
        if states[n] == "done":
            continue
        if progress:
            print(f"jcount paper: study {n} ({states[n]})", file=sys.stderr)
        t = time.time()
        run.run_study(configs[n], seeds, out / names[n], resume=states[n] == "resume",
                      progress=progress, source=str(n))
        report.write_report(out / names[n], studies.description)
        timing[f"study{n}"] = round(time.time() - t, 1) + (
            timing.get(f"study{n}", 0.0) if states[n] == "resume" else 0.0)
        _write_timing(out, timing)
    if any(not (out / names[n] / "summary.json").exists() for n in STUDIES):
        return out
    return write_index(out, scale, seeds, configs, pre_cfg)


def _read_timing(out: Path) -> dict:
    path = out / "paper.json"
    return dict(read_json(path, "paper timing").get("wall_s", {})) if path.exists() else {}


def _write_timing(out: Path, timing: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "paper.json") as tmp:
        tmp.write_text(json.dumps(json_safe({"wall_s": timing, "commit": code_commit(),
                                             "peak_rss_gb": round(run.peak_rss_bytes()
                                                                  / 2 ** 30, 2)}),
                                  indent=1) + "\n")


# ---------------------------------------------------------------------------------------
# The findings table

def _pct(x) -> str:
    return f"{100 * x:.1f} %"


def pretraining_rows(summary: dict) -> list[list[str]]:
    """The pre-training's precondition (paper, Fig. 7): do-nothing, pointing and
    recitation almost perfect after it (``ALMOST_PERFECT``, per sequence)."""
    stages = [k for k, v in summary.items() if isinstance(v, dict) and "number" in v]
    last = summary[stages[-1]]
    values = {"do-nothing": last["number"]["do_nothing"],
              "pointing": last["gesture"]["pointing"],
              "recitation": last["number"]["recitation"]}
    ours = "; ".join(f"{k} {_pct(v)}" for k, v in values.items())
    if len(stages) > 1:
        ours += (f" (pointing after {stages[0].replace('_', ' ')}: "
                 f"{_pct(summary[stages[0]]['gesture']['pointing'])})")
    holds = ", ".join(f"{k} {'yes' if v >= ALMOST_PERFECT else 'no'}"
                      for k, v in values.items())
    return [["pre-training", "do-nothing, pointing and recitation almost perfect (Fig. 7)",
             "", ours, holds]]


def kept_rows(stats: dict) -> list[list[str]]:
    """Skills 1-3 "close to 100 %" through the main trainings (``ALMOST_PERFECT``): at
    the end, and at their lowest evaluation point, per study at its chosen L."""
    rows = []
    for n, st in stats.items():
        kept = st["by_length"][str(st["chosen_length"])]["kept_skills"]
        parts, end_short, later_short, low_short = [], [], [], []
        for key, word in KEPT_WORDS.items():
            v = kept[key]
            parts.append(f"{word} {_pct(v['end'])} at the end, lowest {_pct(v['lowest'])} "
                         f"at {v['lowest_at']}, from {v['lowest_from']} on "
                         f"{_pct(v['lowest_later'])}")
            end_short += [word] if v["end"] < ALMOST_PERFECT else []
            later_short += [word] if v["lowest_later"] < ALMOST_PERFECT else []
            low_short += [word] if v["lowest"] < ALMOST_PERFECT else []
        no = lambda short: f"no ({', '.join(short)})" if short else "yes"
        holds = (f"at the end: {no(end_short)}; from {v['lowest_from']} on: "
                 f"{no(later_short)}; throughout: {no(low_short)}")
        rows.append([f"Study {n}", "skills 1-3 close to 100 % through the main training",
                     "", "; ".join(parts), holds])
    return rows


def length_rows(st: dict) -> list[list[str]]:
    """Study 3's length search: the paper's L = 1050 closest to the children's 70 %."""
    paper = reference.PAPER[3]
    by_L = st["mean_counting_by_length"]
    L = st["chosen_length"]
    ours = (f"chosen L = {L} ({_pct(by_L[str(L)])}); by L: "
            + ", ".join(f"{x} {_pct(v)}" for x, v in by_L.items()))
    return [["Study 3", f"the length closest to the children's 70 % is L = {paper['length']}",
             "; ".join(f"L = {L}: {100 * v:g} %" for L, v in sorted(
                 paper["mean_counting"].items(), key=lambda kv: int(kv[0]))), ours,
             "yes" if L == paper["length"] else "no"]]


def _paper_numbers(study: int, finding: str) -> str:
    """The paper's numbers for one of ``report.findings`` (by its id), where it gives
    them for this study: its per-condition tests, else its ANOVA and Tukey tests."""
    p = reference.PAPER[study]
    if finding in ("distance", "set_size", "children"):
        return "; ".join(f"{report.SHORT[s]} {v}" for s, v in p.get(finding, {}).items())
    return f"ANOVA {p['anova']}; Tukey " + "; ".join(
        f"{report.SHORT[a]} vs {report.SHORT[b]} {p['tukey'][f'{a}-{b}']}"
        for a, b in (q.split("-") for q in report.PAIRS))


def study_rows(study: int, st: dict) -> list[list[str]]:
    L = st["chosen_length"]
    at = st["by_length"][str(L)]
    a = at["anova"]
    anova = report.fmt_stat(f"F({a['df'][0]}, {a['df'][1]})", a["F"], a["p"], a["df"][1])
    rows = []
    for i, f in enumerate(report.findings(study, at)):
        ours = (f"L = {L}: " if study == 3 else "") + f.numbers + (
            f"; ANOVA {anova}" if i == 0 else "")
        paper = _paper_numbers(study, f.id)
        if rows and paper == rows[0][2]:
            paper = "(as above)"
        rows.append([f"Study {study}", f.statement, paper, ours, "yes" if f.holds else "no"])
    return rows


HEADER = ["study", "finding (paper)", "paper", "ours", "holds?"]


def findings_table(base: str | Path, scale: str = "paper", configs: dict | None = None,
                   pretraining: Config | None = None) -> list[str]:
    """The findings table of the pre-training and Studies 1-3 in ``base`` (folders named
    as ``folder_names``), as markdown lines: results/README.md's table. A folder made with other
    values than ``configs`` / ``pretraining`` (default: the packaged studies at
    ``scale``, today's defaults) says so in its rows."""
    base = Path(base)
    names = folder_names(scale)
    pre = base / names["pretraining"] / "summary.json"
    if not pre.exists():
        raise JcountError(f"{pre.parent} holds no pre-training summary: run `jcount paper "
                          f"--out {base}` (or `jcount pretrain`) first")
    stats, earlier = {}, {}
    for n in STUDIES:
        loaded = analysis.load_run(base / names[n])
        stats[n] = analysis.study_statistics(loaded)
        expected = configs[n] if configs else studies.study_config(n, scale)
        if loaded.config.digest() != expected.digest():
            earlier[f"Study {n}"] = f"Study {n} ({OTHER_VALUES})"
    summary = read_json(pre, "pre-training summary")
    expected = pretraining or studies.pretraining_config(scale)
    if summary.get("pretraining_key") != expected.pretraining_key():
        earlier["pre-training"] = f"pre-training ({OTHER_VALUES})"
    rows = pretraining_rows(summary) + kept_rows(stats)
    for n in STUDIES:
        rows += (length_rows(stats[n]) if len(stats[n]["lengths"]) > 1 else [])
        rows += study_rows(n, stats[n])
    # a folder made with values other than today's defaults says so in its rows
    rows = [[earlier.get(r[0], r[0])] + r[1:] for r in rows]
    return report.markdown_table(HEADER, rows)


OTHER_VALUES = "not today's defaults: its config.toml"


def seeds_of(base: Path, scale: str) -> list[int]:
    return read_run_config(base / folder_names(scale)[1] / "config.toml")[1]


def index_text(out: Path, scale: str, seeds, configs: dict | None = None,
               pretraining: Config | None = None) -> str:
    names = folder_names(scale)
    timing = _read_timing(out)
    first, last = seeds[0], seeds[-1]
    lines = ["# The whole paper", "",
             f"The pre-training and Studies 1-3, seeds {first}-{last} ({len(seeds)}), scale "
             f"`{scale}`: `jcount paper --seeds {len(seeds)}"
             + (f" --first-seed {first}" if first else "") + f" --scale {scale} --out "
             f"{out}` (resumable: a complete study is kept, one in progress resumed). "
             "\"a > b\": a higher mean and Tukey p < 0.05; \"almost perfect\", \"close to "
             f"100 %\": at least {_pct(ALMOST_PERFECT)} of the sequences right.", "",
             "| stage | folder | wall |", "|---|---|---|"]
    for key in ("pretraining",) + STUDIES:
        name = names[key]
        link = f"[`{name}/`]({name}/report.md)" if key != "pretraining" else f"`{name}/`"
        wall = timing.get("pretraining" if key == "pretraining" else f"study{key}")
        if wall is not None:
            took = f"{wall / 60:.1f} min"
        elif key != "pretraining" and (out / name / "summary.json").exists():
            own = read_json(out / name / "summary.json", "summary file").get("wall_s")
            took = f"{own / 60:.1f} min (its own run, not in this one)" if own else "n/a"
        else:
            took = "(not in this run)"
        lines.append(f"| {key if key == 'pretraining' else f'Study {key}'} | {link} | "
                     f"{took} |")
    lines += time_lines(out, names)
    lines += ["", "## The paper's findings, here", ""] + findings_table(out, scale, configs,
                                                                          pretraining)
    return "\n".join(lines) + "\n"


KINDS = ("train", "evaluate", "render", "first_calls", "checkpoint", "other")


def time_lines(out: Path, names: dict) -> list[str]:
    """Where each study's time went (its summary's ``time_s``: ``training.timed``),
    minutes per kind of work; a study whose summary predates it is left out."""
    rows = []
    for n in STUDIES:
        path = out / names[n] / "summary.json"
        spent = read_json(path, "summary file").get("time_s") if path.exists() else None
        if not spent:
            continue
        for part in ("pretraining", "main"):
            t = spent[part]
            rows.append([f"Study {n}, {part}"] + [f"{t.get(k, 0.0) / 60:.1f}" for k in KINDS])
    if not rows:
        return []
    return (["", "Where the time went (minutes; first calls: compiling a program and its "
                 "first run; other: loading the cache, statistics, writing the files):", ""]
            + report.markdown_table(["stage"] + [k.replace("_", " ") for k in KINDS], rows))


def write_index(out: str | Path, scale: str, seeds=None, configs: dict | None = None,
                pretraining: Config | None = None) -> Path:
    out = Path(out)
    seeds = list(seeds) if seeds is not None else seeds_of(out, scale)
    path = out / "report.md"
    with atomic_path(path) as tmp:
        tmp.write_text(index_text(out, scale, seeds, configs, pretraining))
    return path


def readme_table(readme: str | Path = "results/README.md") -> list[str]:
    """The findings table in ``results/README.md``, between its markers."""
    text = Path(readme).read_text().splitlines()
    try:
        start = text.index(README_START) + 1
        end = text.index(README_END)
    except ValueError:
        raise JcountError(f"{readme} has no findings table between {README_START!r} and "
                          f"{README_END!r}") from None
    return text[start:end]


README_START = "<!-- jcount paper: the findings table (generated; jcount paper --out results) -->"
README_END = "<!-- end of the findings table -->"
