"""How a study's rerun on another machine compares with the committed run: the same
code and config (but for the run order of the metrics) on another CPU, whose XLA
programs round differently. Per stage, the first iteration at which each seed's losses
differ and their relative difference at iterations 0, 100 and the end; the pre-trainings'
final accuracies; for a length search, each length's mean counting accuracy in both
runs, and the chosen length; the headline statistics of both. Runs are matched by seed
and length, so a run order of another ``search.per_program`` compares alike.

    jcount study 3 --seeds 30 --scale paper --out /tmp/s3        # on the other machine
    python experiments/other_machine.py /tmp/s3 results/study3 \\
        --out results/evidence/other-machine.json

Run it on the machine that made the first folder: it records that machine's CPU."""
from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

from _common import write_result
from jcount.bench import _cpu_name


def _cpu() -> dict:
    """The CPU's name (``bench._cpu_name``), family, model and vector extensions: what
    decides how XLA's programs round (the name alone may be only "AMD EPYC")."""
    info = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = (part.strip() for part in line.partition(":"))
            if key in ("cpu family", "model", "flags") and key not in info:
                info[key] = value
    except OSError:
        pass
    flags = info.pop("flags", "").split()
    return {"cpu family": info.get("cpu family"), "model": info.get("model"),
            "model name": _cpu_name(),
            "flags": {"avx2": "avx2" in flags, "avx512f": "avx512f" in flags},
            "machine": platform.machine()}


def _runs_by_length(z, stage: str) -> dict[int, np.ndarray]:
    lengths = z[f"{stage}/lengths"]
    return {int(L): np.flatnonzero(lengths == L) for L in np.unique(lengths)}


def _loss_divergence(a, b, length: int) -> dict:
    """a, b: [seeds, iterations, 2] losses of the same runs, of ``length`` iterations."""
    rel = np.abs(a - b) / np.maximum(np.abs(b), np.finfo(np.float32).tiny)
    rel = np.where(np.isnan(a) & np.isnan(b), 0.0, rel)
    first = [int(np.flatnonzero(r.max(-1) > 0)[0]) if (r > 0).any() else None for r in rel]
    at = {str(i): float(np.nanmax(rel[:, i])) for i in (0, 1, 10, 100) if i < length}
    at["last"] = float(np.nanmax(rel[:, length - 1]))
    return {"first_differing_iteration_by_seed": first, "max_relative_difference_at": at,
            "bit_identical": all(f is None for f in first)}


def compare(new: Path, old: Path) -> dict:
    a, b = np.load(new / "metrics.npz"), np.load(old / "metrics.npz")
    sa, sb = (json.loads((p / "summary.json").read_text()) for p in (new, old))
    out = {"new": str(new), "old": str(old), "stages": {}}
    for stage in [str(s) for s in b["stages"]]:
        la, lb = _runs_by_length(a, stage), _runs_by_length(b, stage)
        assert la.keys() == lb.keys(), (stage, la.keys(), lb.keys())
        out["stages"][stage] = {str(L): _loss_divergence(a[f"{stage}/loss"][la[L]],
                                                         b[f"{stage}/loss"][lb[L]], L)
                                for L in la}
    out["pretraining_final"] = {"new": sa.get("pretraining"), "old": sb.get("pretraining")}
    st_a, st_b = sa.get("statistics", {}), sb.get("statistics", {})
    if "mean_counting_by_length" in st_b:
        out["mean_counting_by_length"] = {
            L: {"new": round(st_a["mean_counting_by_length"][L], 4),
                "old": round(v, 4)} for L, v in st_b["mean_counting_by_length"].items()}
        out["chosen_length"] = {"new": st_a.get("chosen_length"),
                                "old": st_b.get("chosen_length")}
    out["headline"] = {k: {"new": sa.get(k), "old": sb.get(k)}
                       for k in ("length", "count_point", "count_nopoint", "puppet")}
    out["anova"] = {"new": st_a.get("anova"), "old": st_b.get("anova")}
    out["new_run"] = {k: sa.get(k) for k in ("commit", "wall_s", "peak_rss_gb", "time_s")}
    out["old_run"] = {k: sb.get(k) for k in ("commit", "wall_s", "peak_rss_gb")}
    out["machine_of_new"] = _cpu()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("new", type=Path, help="the rerun's folder (made on this machine)")
    ap.add_argument("old", type=Path, help="the committed run's folder")
    ap.add_argument("--out", default="results/evidence/other-machine.json")
    a = ap.parse_args()
    result = compare(a.new, a.old)
    write_result(a.out, result)


if __name__ == "__main__":
    main()
