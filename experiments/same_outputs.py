"""Whether two folders of runs hold the same outputs, bit for bit: for each of
the paper's runs (``pretrain-paper``, ``study1``, ``study2``, ``study3``) every array of
``metrics.npz`` (NaN equal to NaN, same shape and dtype), every field of
``summary.json`` but those of the machine and the moment (commit, wall time, peak
memory, devices, time per stage), and ``statistics.json``.

    python experiments/same_outputs.py results/paper results [--json FILE]

compares a ``jcount paper --seeds 30 --scale paper`` (its default ``--out``) with the
committed studies run one by one. Exits 1 when anything differs."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from _common import write_result

NAMES = ("pretrain-paper", "study1", "study2", "study3")
# a summary's fields that belong to the machine and the moment, not to the outputs
MOMENT = {"commit", "wall_s", "peak_rss_gb", "devices", "time_s"}


def _same_array(a: np.ndarray, b: np.ndarray) -> bool:
    return (a.shape == b.shape and a.dtype == b.dtype
            and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))


def compare(new: Path, old: Path) -> dict:
    """{"pretrain-paper": {...}, ...}: per run, the arrays and fields that differ."""
    out = {}
    for name in NAMES:
        a, b = np.load(new / name / "metrics.npz"), np.load(old / name / "metrics.npz")
        sa = json.loads((new / name / "summary.json").read_text())
        sb = json.loads((old / name / "summary.json").read_text())
        fields = sorted((set(sa) | set(sb)) - MOMENT)
        r = {"arrays": len(a.files),
             "arrays_only_in_one": sorted(set(a.files) ^ set(b.files)),
             "arrays_different": [k for k in sorted(set(a.files) & set(b.files))
                                  if not _same_array(a[k], b[k])],
             "summary_fields": len(fields),
             "summary_fields_different": [k for k in fields if json.dumps(
                 sa.get(k), sort_keys=True) != json.dumps(sb.get(k), sort_keys=True)]}
        if (old / name / "statistics.json").exists():
            r["statistics_equal"] = (json.loads((new / name / "statistics.json").read_text())
                                     == json.loads((old / name / "statistics.json").read_text()))
        r["same"] = (not r["arrays_only_in_one"] and not r["arrays_different"]
                     and not r["summary_fields_different"] and r.get("statistics_equal", True))
        out[name] = r
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("new", type=Path)
    ap.add_argument("old", type=Path)
    ap.add_argument("--json", type=Path, help="also write the comparison here")
    args = ap.parse_args()
    result = compare(args.new, args.old)
    for name, r in result.items():
        print(f"{name}: {'bit-identical' if r['same'] else 'DIFFERENT'} ({r['arrays']} "
              f"arrays, {r['summary_fields']} summary fields"
              + (", statistics.json" if "statistics_equal" in r else "") + ")"
              + ("" if r["same"] else f": {r}"))
    if args.json:
        write_result(args.json, {"new": str(args.new), "old": str(args.old), "runs": result})
    return 0 if all(r["same"] for r in result.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
