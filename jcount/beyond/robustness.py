"""The robustness of the findings (decisions.md "Beyond the paper"): the same study run
more than once (another set of seeds, another rendering of the scene), and which of its
findings hold in every run: the paper's (``report.findings``) and, where ``jcount
beyond`` has analysed a run, those beyond it (``beyond_report.findings``).
``jcount robustness RUN_DIR RUN_DIR ... --out DIR`` writes ``report.md`` and
``robustness.json`` there."""
from __future__ import annotations

import json
from pathlib import Path

from jcount import JcountError
from jcount.beyond import beyond_report
from jcount.findings import analysis, report
from jcount.io import atomic_path, code_commit, json_safe


def _describe(run: analysis.Run) -> str:
    first, last = run.seeds[0], run.seeds[-1]
    return (f"seeds {first}-{last}" + (f", rendering {run.config.rendering}"
                                        if run.config.rendering != "standard" else ""))


def compare(run_dirs) -> dict:
    """Each run's findings, side by side: {"runs": [...], "paper": [[statement, [holds
    per run], [numbers per run]], ...], "beyond": same or None}."""
    if len(run_dirs) < 2:
        raise JcountError("robustness compares runs: give two or more run folders")
    runs = [analysis.load_run(d) for d in run_dirs]
    studies = {r.config.study for r in runs}
    if len(studies) > 1:
        raise JcountError(f"the runs are of different studies ({sorted(studies)}): "
                          f"compare runs of one study")
    study = studies.pop()
    paper, beyond, meta = {}, {}, []
    for r in runs:
        st = analysis.study_statistics(r)
        L = st["chosen_length"]
        for f in report.findings(study, st["by_length"][str(L)]):
            paper.setdefault(f.statement, []).append((f.holds, f.numbers))
        where = beyond_report.default_out(r.path)
        found = (where / "beyond.json").exists()
        if found:
            _, bj = beyond_report.load_beyond(where)
            for q, ok, nums in beyond_report.findings(bj["statistics"]):
                beyond.setdefault(q, []).append((ok, nums))
        meta.append({"run": str(r.path), "what": _describe(r), "seeds": len(r.seeds),
                     "length": L, "beyond": str(where) if found else None})
    full = lambda d: [[q, [ok for ok, _ in v], [n for _, n in v]] for q, v in d.items()
                      if len(v) == len(runs)]
    return {"study": study, "runs": meta, "paper": full(paper),
            "beyond": full(beyond) or None, "commit": code_commit()}


def report_text(cmp: dict, command: str) -> str:
    runs = cmp["runs"]
    lines = [f"# The robustness of Study {cmp['study']}'s findings", "",
             f"This report: `{command}`. Each run's findings as its own report states "
             f"them; a finding is robust when it comes out the same way in every run.", ""]
    lines += ["| run | what | seeds | L | beyond the paper |", "|---|---|---|---|---|"]
    lines += [f"| `{m['run']}` | {m['what']} | {m['seeds']} | {m['length']} | "
              f"{'`' + m['beyond'] + '`' if m['beyond'] else '(not analysed)'} |"
              for m in runs]
    for title, rows in (("The paper's findings", cmp["paper"]),
                        ("Beyond the paper", cmp["beyond"])):
        if not rows:
            continue
        lines += ["", f"## {title}", "",
                  "| finding | " + " | ".join(f"run {i + 1}" for i in range(len(runs)))
                  + " | in every run |", "|---|" + "---|" * (len(runs) + 1)]
        for q, oks, _ in rows:
            same = "holds" if all(oks) else "does not hold" if not any(oks) else "**differs**"
            lines.append(f"| {q} | " + " | ".join("yes" if ok else "no" for ok in oks)
                         + f" | {same} |")
        lines += ["", "Numbers:", ""]
        for q, _, nums in rows:
            lines.append(f"- {q}: " + "; ".join(f"run {i + 1}: {n}"
                                                for i, n in enumerate(nums)))
    return "\n".join(lines) + "\n"


def write_robustness(run_dirs, out: str | Path) -> Path:
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise JcountError(f"--out {out} is a file, not a folder")
    cmp = compare(run_dirs)
    command = f"jcount robustness {' '.join(map(str, run_dirs))} --out {out}"
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "robustness.json") as tmp:
        tmp.write_text(json.dumps(json_safe({**cmp, "command": command}), indent=1) + "\n")
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(report_text(cmp, command))
    return out / "report.md"
