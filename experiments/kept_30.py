"""Issue "Pointing survives every stage's start", its 30-seed targets read from run
folders: after each pre-training, pointing (mean, and every seed) and recitation's and
do-nothing's words; through each main training (at its chosen L), pointing's gesture at
its lowest, its lowest from iteration 200 on and its end, and recitation's and
do-nothing's words at their lowest (``analysis.kept_skills``, mean over seeds).

    python experiments/kept_30.py results/study1 results/study2 results/study3 \\
        results/study2-seeds30 [--out results/evidence/kept-30]

writes OUT.json and OUT.md (the table, each target's yes or no)."""
from __future__ import annotations

import argparse
from pathlib import Path


from jcount.findings import analysis
from jcount.io import read_json
from jcount.multiverse.gate import pretraining_readings as pretraining
from jcount.multiverse.gate import readings as _readings

from _common import write_result

# the targets
PRE_MEAN, PRE_SEED, PRE_WORDS = 0.97, 0.90, 0.99
MAIN_LOWEST, MAIN_LATER, MAIN_END, MAIN_WORDS = 0.50, 0.90, 0.95, 0.90


def pretraining_of_summary(summary: dict) -> dict:
    """The same from a pre-training's own folder (``jcount pretrain``: no main stage),
    its summary's per-seed accuracies."""
    out = {}
    for name in ("gesture_pretraining", "recitation_pretraining"):
        g, n = summary[name]["gesture_by_seed"], summary[name]["number_by_seed"]
        out[name] = _readings(g["pointing"], n["recitation"], n["do_nothing"])
    return out


def main_training(run) -> dict:
    st = analysis.study_statistics(run)
    L = st["chosen_length"]
    kept = st["by_length"][str(L)].get("kept_skills")
    return {"length": L, "kept": kept}


def holds(pre: dict, main: dict | None) -> dict:
    last = pre["recitation_pretraining"]
    out = {f"{name}: pointing >= {PRE_MEAN} (mean), every seed >= {PRE_SEED}":
           v["pointing"] >= PRE_MEAN and v["pointing_lowest_seed"] >= PRE_SEED
           for name, v in pre.items()}
    out[f"after the pre-training: recitation and do-nothing >= {PRE_WORDS}"] = (
        min(last["recitation"], last["do_nothing"]) >= PRE_WORDS)
    if main and main["kept"]:
        k = main["kept"]
        p = k["pointing gesture"]
        out[f"main: pointing never below {MAIN_LOWEST}"] = p["lowest"] >= MAIN_LOWEST
        out[f"main: pointing >= {MAIN_LATER} from {p['lowest_from']} on"] = (
            p["lowest_later"] >= MAIN_LATER)
        out[f"main: pointing >= {MAIN_END} at the end"] = p["end"] >= MAIN_END
        out[f"main: words never below {MAIN_WORDS}"] = min(
            k["recitation number"]["lowest"], k["do_nothing number"]["lowest"]) >= MAIN_WORDS
    return out


def table(result: dict) -> list[str]:
    pct = lambda x: f"{100 * x:.1f} %"
    lines = ["| run | seeds | after gesture pre-training: pointing (lowest seed) | after "
             "recitation pre-training: pointing (lowest seed), recitation, do-nothing | main "
             "at L: pointing lowest (at), from 200 on, end | words lowest | targets met |",
             "|---|---|---|---|---|---|---|"]
    for name, r in result.items():
        g, c = r["pretraining"]["gesture_pretraining"], r["pretraining"]["recitation_pretraining"]
        k = (r["main"] or {}).get("kept") or {}
        p = k.get("pointing gesture")
        main = (f"L = {r['main']['length']}: {pct(p['lowest'])} ({p['lowest_at']}), "
                f"{pct(p['lowest_later'])}, {pct(p['end'])}" if p else "")
        words = (pct(min(k["recitation number"]["lowest"], k["do_nothing number"]["lowest"]))
                 if p else "")
        met = sum(r["holds"].values())
        lines.append(f"| {name} | {r['seeds']} | {pct(g['pointing'])} "
                     f"({g['pointing_lowest_seed']:.3f}) | {pct(c['pointing'])} "
                     f"({c['pointing_lowest_seed']:.3f}), {pct(c['recitation'])}, "
                     f"{pct(c['do_nothing'])} | {main} | {words} | {met} of "
                     f"{len(r['holds'])}: " + "; ".join(
                         f"{q} {'yes' if ok else '**no**'}" for q, ok in r["holds"].items())
                     + " |")
    return lines


def run_main(folders, out: Path) -> None:
    result = {}
    for folder in folders:
        summary = read_json(Path(folder) / "summary.json", "summary")
        if "study" not in summary:                          # a pre-training's folder
            pre, main, seeds = pretraining_of_summary(summary), None, summary["seed_list"]
        else:
            run = analysis.load_run(folder)
            pre, main, seeds = pretraining(run), main_training(run), run.seeds
        seeds = f"{min(seeds)}-{max(seeds)}"
        result[Path(folder).name] = {"seeds": seeds, "pretraining": pre, "main": main,
                                     "holds": holds(pre, main)}
    write_result(out.with_suffix(".json"), result)
    out.with_suffix(".md").write_text("\n".join(table(result)) + "\n")
    print("\n".join(table(result)))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--out", default="results/evidence/kept-30")
    a = ap.parse_args()
    run_main(a.folders, Path(a.out))
