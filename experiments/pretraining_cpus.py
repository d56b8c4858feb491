"""Pointing after each pre-training in run folders made on different machines
(results/evidence/pretraining-two-cpus.md): per folder, the mean over seeds and the three
lowest seeds of the pointing skill's gesture accuracy per sequence (standard test set,
mean over numerosities) at each pre-training's last point, and the first gesture loss of
the first seed (where two machines' rounding parts).

    python experiments/pretraining_cpus.py RUN_DIR RUN_DIR ...
"""
import sys

import numpy as np

from jcount.runfolder.metrics import METRICS
from jcount.scene.skills import SKILLS

STAGES = ("gesture_pretraining", "recitation_pretraining")


def pointing(path: str, stage: str) -> tuple[np.ndarray, np.ndarray]:
    with np.load(f"{path}/metrics.npz") as m:
        acc = m[f"{stage}/accuracy"][:, -1, 0, SKILLS.index("pointing"), :,
                                     METRICS.index("gesture")].mean(-1)
        return acc, m["seeds"]


def main(paths) -> None:
    print("| folder | " + " | ".join(f"after the {s.replace('_', ' ')}: mean, three "
                                       "lowest seeds" for s in STAGES) + " | its first seed's first gesture loss |")
    print("|---|" + "---|" * (len(STAGES) + 1))
    for path in paths:
        cells = []
        for stage in STAGES:
            acc, seeds = pointing(path, stage)
            order = np.argsort(acc, kind="stable")[:3]
            cells.append(f"{acc.mean():.3f}; " + ", ".join(
                f"{acc[i]:.3f}" + (f" (seed {int(seeds[i])})" if j == 0 else "")
                for j, i in enumerate(order)))
        with np.load(f"{path}/metrics.npz") as m:
            first = m["gesture_pretraining/loss"][0, 0, 1]
        print(f"| {path} | " + " | ".join(cells) + f" | {float(first)!r} |")


if __name__ == "__main__":
    main(sys.argv[1:])
