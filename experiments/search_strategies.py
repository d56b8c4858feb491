"""Study 3's length search by bisection (``search.strategy = "bisect"``) against the
grid (every coarse length, then every fine one of the bracket), replayed on the
committed searches' per-length means: which lengths each trains, what it costs in
run-iterations per seed (the chosen length's second training, with its curves,
included), and which L each chooses.

    python experiments/search_strategies.py

writes ``results/evidence/search-strategies.json``. A replay is what a run would do:
each length's runs are the same whichever program trains them (the same pre-trained
networks, training and test sets; tests/test_run.py holds a length in a search to the
length alone, and a bisection's runs to the plain search's), so a bisection run on the
same seeds reads the means the grid recorded. A search's run costs what a run alone
does per run-iteration (``experiments/search_cost.py``), so run-iterations are the
training's cost; each bisection step is a program of its own (one compile, all of the
same shape)."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

from jcount import reference
from jcount.findings import lengths

from _common import write_result

ROOT = Path(__file__).resolve().parents[1]
COARSE = [250, 500, 750, 1000, 1250, 1500, 1750, 2000]
# the committed length searches of seeds 0-29: (label, where its means are, how to read them)
SEARCHES = [
    ("results/study3 (fifth phase's defaults)", "results/study3/statistics.json", None),
    ("results/study3 at 7a66cf9 (fourth phase's defaults)",
     "7a66cf9:results/study3/statistics.json", None),
    ("results/study3 at 5e853fa (the first calibrated pre-training)",
     "5e853fa:results/study3/statistics.json", None),
    ("results/bench/paper_e2e's run (7a66cf9's defaults, an AVX-512 CPU)",
     "results/bench/paper_e2e/study3-vs-committed.json", "new"),
]


def _means(where: str, side: str | None) -> dict[int, float]:
    text = (subprocess.run(["git", "show", where], cwd=ROOT, check=True, capture_output=True,
                           text=True).stdout if ":" in where else (ROOT / where).read_text())
    by_length = json.loads(text)["mean_counting_by_length"]
    return {int(L): (m[side] if side else m) for L, m in by_length.items()}


def _closest(means: dict[int, float]) -> int:
    return min(means, key=lambda L: (abs(means[L] - reference.CHILDREN_MEAN), L))


def _crosses_once(means: dict[int, float], lengths: list[int]) -> bool:
    above = [means[L] >= reference.CHILDREN_MEAN for L in sorted(lengths)]
    return sum(a != b for a, b in zip(above, above[1:])) <= 1


def replay(means: dict[int, float], refine: int = 50) -> dict:
    grid = {L: means[L] for L in COARSE}
    fine = lengths.refine_lengths(grid, refine)
    grid.update({L: means[L] for L in fine})
    order = []
    bisect = lengths.bisect_search(COARSE, refine, lambda L: order.append(L) or means[L])
    grid_L, bisect_L = _closest(grid), _closest(bisect)
    cost = lambda lengths, L: sum(lengths) + L
    return {"grid": {"trained": sorted(grid), "run_iterations": cost(grid, grid_L),
                     "chosen": grid_L},
            "bisect": {"trained_in_order": order, "run_iterations": cost(order, bisect_L),
                       "chosen": bisect_L},
            "same_L": grid_L == bisect_L,
            "cost_ratio": round(cost(order, bisect_L) / cost(grid, grid_L), 3),
            "grid_crosses_70_once": _crosses_once(grid, list(grid))}


def main() -> None:
    out = {"target": reference.CHILDREN_MEAN, "coarse": COARSE, "refine": 50, "searches": {}}
    for label, where, side in SEARCHES:
        r = replay(_means(where, side))
        out["searches"][label] = {"source": where + (f" ({side})" if side else ""), **r}
        g, b = r["grid"], r["bisect"]
        print(f"{label}: grid {len(g['trained'])} lengths, {g['run_iterations']} "
              f"run-iterations, L = {g['chosen']}; bisection {b['trained_in_order']}, "
              f"{b['run_iterations']}, L = {b['chosen']} ({r['cost_ratio']}x)")
    write_result(ROOT / "results/evidence/search-strategies.json", out)


if __name__ == "__main__":
    main()
