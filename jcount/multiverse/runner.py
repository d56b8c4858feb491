"""``jcount multiverse FILE --out DIR``: each universe's pre-training and Studies 1 and 2
(``paper.run_paper``, one folder per universe under ``DIR/universes/``), its gate from
them; Study 3 for the admissible universes only; then every finding judged in each
admissible universe by the file's rule (``findings.effects``), the specification curve
(``findings.curve``) and ``DIR/multiverse.json`` and ``DIR/report.md``. Every study is
skipped when complete and resumed when in progress, so a killed run continues where it
stopped (``--resume`` is implied: the folders name what they hold)."""
from __future__ import annotations

import json
import re
import shutil
import sys
from pathlib import Path

from jcount import JcountError
from jcount.findings import analysis, curve, effects
from jcount.findings.report import FINDINGS
from jcount.io import atomic_path, code_commit, json_safe, read_json
from jcount.multiverse import gate as gate_mod
from jcount.multiverse.spec import Multiverse
from jcount.studies import paper


def slug(name: str) -> str:
    """A universe's folder name: its name in lower case, runs of other characters '-'."""
    return re.sub(r"[^a-z0-9.]+", "-", name.lower()).strip("-") or "universe"


def universe_dir(out: Path, name: str) -> Path:
    return Path(out) / "universes" / slug(name)


def _check_out(mv: Multiverse, path: Path, out: Path) -> None:
    """``out`` is new, or holds this same multiverse file's run."""
    if out.exists() and not out.is_dir():
        raise JcountError(f"--out {out} is a file, not a folder")
    kept = out / "multiverse.toml"
    if kept.exists() and kept.read_text() != path.read_text():
        raise JcountError(f"{out} holds the run of another multiverse file ({kept} differs "
                          f"from {path}); choose another --out")
    slugs = [slug(u.name) for u in mv.universes]
    twice = sorted({s for s in slugs if slugs.count(s) > 1})
    if twice:
        raise JcountError(f"two universes share the folder name {twice[0]!r}; rename one")


def run_multiverse(mv: Multiverse, path: str | Path, out: str | Path, *,
                   progress: bool = True) -> dict:
    """Run (or continue) the multiverse ``mv`` read from ``path`` into ``out``; returns
    what ``multiverse.json`` holds."""
    path, out = Path(path), Path(out)
    _check_out(mv, path, out)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "multiverse.toml").exists():
        with atomic_path(out / "multiverse.toml") as tmp:
            shutil.copyfile(path, tmp)
    names = paper.folder_names(mv.scale)
    universes = []
    for u in mv.universes:
        folder = universe_dir(out, u.name)
        if progress:
            print(f"jcount multiverse: {u.name} ({slug(u.name)})", file=sys.stderr)
        paper.run_paper(mv.seeds, folder, mv.scale, progress=progress, configs=u.configs,
                        pretraining=u.pretraining, only=(1, 2))
        runs = {n: analysis.load_run(folder / names[n]) for n in (1, 2)}
        verdict = gate_mod.judge_gate(mv.gate, gate_mod.pretraining_readings(runs[1]),
                                      {n: gate_mod.kept(r) for n, r in runs.items()})
        if verdict["admissible"]:
            paper.run_paper(mv.seeds, folder, mv.scale, progress=progress,
                            configs=u.configs, pretraining=u.pretraining)
        universes.append({"name": u.name, "folder": str(folder.relative_to(out)),
                          "knobs": u.knobs, "default": u.default, **verdict})
    result = {"multiverse": mv.name, "description": mv.description, "scale": mv.scale,
              "seeds": mv.seeds, "commit": code_commit(), "gate": mv.gate._asdict(),
              "rules": {f: r._asdict() for f, r in mv.rules.items()},
              "universes": universes, "findings": judge_findings(mv, out, universes)}
    with atomic_path(out / "multiverse.json") as tmp:
        tmp.write_text(json.dumps(json_safe(result), indent=1) + "\n")
    write_report(result, out)
    return result


def judge_findings(mv: Multiverse, out: Path, universes: list[dict]) -> list[dict]:
    """Each finding of each study that states it, in every admissible universe."""
    names = paper.folder_names(mv.scale)
    admissible = [u for u in universes if u["admissible"]]
    values = {}
    for u in admissible:
        for n in (1, 2, 3):
            run = analysis.load_run(out / u["folder"] / names[n])
            # the study's own length (Study 3's chosen one), as its summary records it
            values[(u["name"], n)] = effects.seed_values(run, run.summary["length"])
    rows = []
    for finding, studies_of in FINDINGS.items():
        rule = mv.rules[finding]
        for n in studies_of:
            verdicts = [effects.judge(rule, values[(u["name"], n)]) for u in admissible]
            k, total = effects.holds_in(verdicts)
            joint = (effects.joint_test(rule, [values[(u["name"], n)] for u in admissible])
                     if admissible else None)
            rows.append({"study": n, "finding": finding, "holds_in": [k, total],
                         "joint": joint, "verdicts": [
                             {"universe": u["name"], **v} for u, v in zip(admissible,
                                                                         verdicts)]})
    return rows


def load_result(out: str | Path) -> dict:
    return read_json(Path(out) / "multiverse.json", "multiverse result")


def figures(result: dict, out: str | Path) -> list[Path]:
    """One specification curve per study: ``figures/curve-study<N>.png``."""
    out = Path(out)
    admissible = [u for u in result["universes"] if u["admissible"]]
    if not admissible:
        return []
    knobs = [u["knobs"] for u in admissible]
    default = next((i for i, u in enumerate(admissible) if u["default"]), None)
    rules = {f: effects.Rule(**r) for f, r in result["rules"].items()}
    rules = {f: r._replace(pairs=tuple(tuple(p) for p in r.pairs)) for f, r in rules.items()}
    paths = []
    for n in (1, 2, 3):
        rows = [r for r in result["findings"] if r["study"] == n]
        verdicts = {r["finding"]: r["verdicts"] for r in rows}
        paths.append(curve.draw(verdicts, knobs, out / "figures" / f"curve-study{n}.png",
                                default=default, rules=rules))
    return paths


def _pct(x) -> str:
    return f"{100 * x:.1f}"


def report_text(result: dict) -> str:
    """``report.md``: the gate of every universe, then each finding's verdict in each
    admissible universe, "holds in k of n", the defaults' effect and the joint test."""
    from jcount.findings.report import markdown_table
    lines = [f"# Multiverse `{result['multiverse']}`", "", result["description"], "",
             f"{len(result['universes'])} universes, seeds {result['seeds'][0]}-"
             f"{result['seeds'][-1]}, scale {result['scale']}, commit {result['commit']}.",
             "", "## The gate (the preconditions alone)", ""]
    whats = [c["what"] for c in result["universes"][0]["checks"]] if result["universes"] else []
    rows = [[u["name"] + (" (defaults)" if u["default"] else ""),
             ", ".join(f"`{k}` = {json.dumps(v)}" for k, v in u["knobs"].items()) or "",
             *[f"{c['value']:.3f}" + ("" if c["ok"] else " **<** " + f"{c['at_least']}")
               for c in u["checks"]], "yes" if u["admissible"] else "**no**"]
            for u in result["universes"]]
    lines += markdown_table(["universe", "knobs", *whats, "admissible"], rows)
    lines += ["", "## The findings", "",
              "Effect: the deciding pair's difference of means in points (its interval: "
              "Tukey's 95 % for an ordering, Student's 95 % for set size, the 90 % one of "
              "an equivalence); joint: the specification curve's test (median effect "
              "against shuffled labels), none for an equivalence.", ""]
    rows = []
    for r in result["findings"]:
        k, n = r["holds_in"]
        d = next((v for v in r["verdicts"] if v["universe"] in {
            u["name"] for u in result["universes"] if u["default"]}), None)
        eff = (f"{_pct(d['effect'])} [{_pct(d['low'])}, {_pct(d['high'])}] "
               f"({'holds' if d['holds'] else 'does not hold'})" if d else "")
        joint = r["joint"]
        rows.append([f"Study {r['study']}", r["finding"], f"{k} of {n}", eff,
                     f"median {_pct(joint['median'])}, p = {joint['p']:.3g}" if joint
                     else "n/a",
                     "; ".join(f"{v['universe']} {'yes' if v['holds'] else 'no'} "
                               f"{_pct(v['effect'])}" for v in r["verdicts"])])
    lines += markdown_table(["study", "finding", "holds in", "the defaults' effect",
                             "joint", "each universe: verdict, effect"], rows)
    lines += ["", "## Figures", ""] + [f"![Study {n}](figures/curve-study{n}.png)"
                                       for n in (1, 2, 3)]
    return "\n".join(lines) + "\n"


def write_report(result: dict, out: str | Path) -> Path:
    out = Path(out)
    figures(result, out)
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(report_text(result))
    return out / "report.md"
