"""Whether a refactor keeps the outputs bit for bit: ``make DIR`` runs a quick Study 2
(4 seeds), a tiny Study 3 length search (2 seeds, lengths 100 and 200, refined every 50,
then the chosen length again) and the quick sweep, each from an empty cache of its own
(``DIR/cache``), with the code checked out now; ``compare NEW OLD`` says whether two such
folders hold the same ``metrics.npz`` arrays, ``summary.json`` fields (but those of the
machine and the moment) and ``points.csv``.

    python experiments/refactor_outputs.py make /tmp/before      # at the commit before
    python experiments/refactor_outputs.py make /tmp/after       # at the refactor
    python experiments/refactor_outputs.py compare /tmp/after /tmp/before

Exits 1 when anything differs."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

# a summary's fields that belong to the machine and the moment, not to the outputs
MOMENT = {"commit", "wall_s", "peak_rss_gb", "devices", "time_s", "source", "clock",
          "points_x_seeds_per_hour"}

TINY_STUDY3 = """extends = 3
description = "a tiny length search (experiments/refactor_outputs.py)"

[quick]
main = 200
lengths = [100, 200]
refine = 50
"""

JOBS = {
    "study2": ["study", "2", "--seeds", "4", "--scale", "quick", "--no-report"],
    "study3": ["study", "{tiny}", "--seeds", "2", "--scale", "quick", "--no-report"],
    "sweep": ["sweep", "sweeps/quick.toml"],
}


def make(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=False)
    tiny = out / "study3_tiny.toml"
    tiny.write_text(TINY_STUDY3)
    env = {**os.environ, "JCOUNT_CACHE": str(out / "cache")}
    for name, args in JOBS.items():
        args = [a.format(tiny=tiny) for a in args] + ["--out", str(out / name)]
        print("jcount " + " ".join(args), flush=True)
        subprocess.run([sys.executable, "-c", "import sys; from jcount.cli import main; "
                        "sys.argv = ['jcount'] + sys.argv[1:]; main()", *args],
                       env=env, check=True)


def _same_array(a: np.ndarray, b: np.ndarray) -> bool:
    return (a.shape == b.shape and a.dtype == b.dtype
            and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))


def _summary(path: Path) -> dict:
    d = json.loads(path.read_text())
    return {k: v for k, v in d.items() if k not in MOMENT}


def compare(new: Path, old: Path) -> dict:
    """Per job: the files compared and what differs in them."""
    out = {}
    for name in JOBS:
        a_dir, b_dir = new / name, old / name
        diff, n = [], 0
        for f in sorted({p.relative_to(b_dir) for p in b_dir.rglob("*.npz")}
                        | {p.relative_to(a_dir) for p in a_dir.rglob("*.npz")}):
            if not (a_dir / f).exists() or not (b_dir / f).exists():
                diff.append(f"{f}: in one folder only")
                continue
            a, b = np.load(a_dir / f), np.load(b_dir / f)
            n += 1
            diff += [f"{f}:{k}" for k in sorted(set(a.files) | set(b.files))
                     if k not in a.files or k not in b.files or not _same_array(a[k], b[k])]
        for f in sorted({p.relative_to(b_dir) for p in b_dir.rglob("summary.json")}):
            n += 1
            sa, sb = _summary(a_dir / f), _summary(b_dir / f)
            diff += [f"{f}:{k}" for k in sorted(set(sa) | set(sb))
                     if json.dumps(sa.get(k), sort_keys=True)
                     != json.dumps(sb.get(k), sort_keys=True)]
        for f in ("points.csv",):
            if (b_dir / f).exists():
                n += 1
                if (a_dir / f).read_bytes() != (b_dir / f).read_bytes():
                    diff.append(f)
        out[name] = {"files": n, "different": diff}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("make").add_argument("out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("new", type=Path)
    c.add_argument("old", type=Path)
    args = ap.parse_args()
    if args.cmd == "make":
        make(args.out)
        return 0
    result = compare(args.new, args.old)
    for name, r in result.items():
        print(f"{name}: {'bit-identical' if not r['different'] else 'DIFFERENT'} "
              f"({r['files']} files)" + ("" if not r["different"] else f": {r['different']}"))
    return 0 if all(not r["different"] for r in result.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
