"""Study 3's length search strategies (paper, Study 3; decisions.md "Coarse then fine",
"Bisection"), as pure functions of the mean counting accuracies (``analysis.mean_counting``)
at the lengths measured: which lengths a search trains next. The choice among what was
measured is ``analysis.choose_length``."""
from __future__ import annotations

from jcount.reference import CHILDREN_MEAN


def refine_lengths(means: dict[int, float], step: int,
                   target: float = CHILDREN_MEAN) -> list[int]:
    """The fine lengths of a coarse-then-fine search (architecture.md "The run"): every ``step``
    strictly between the two adjacent coarse lengths whose mean counting accuracies
    (``means``: coarse length -> mean) bracket ``target``, one of them the closest to it;
    where both neighbours of the closest bracket it, the one nearer the target. None where
    no neighbour does (every length above the target, or every one below: the search
    cannot narrow what the coarse grid did not bracket)."""
    Ls = sorted(means)
    off = {L: means[L] - target for L in Ls}
    c = min(range(len(Ls)), key=lambda i: (abs(off[Ls[i]]), Ls[i]))
    # (the other end, its distance from the target) of each bracketing neighbour
    ends = [(abs(off[Ls[j]]), Ls[j]) for j in (c - 1, c + 1)
            if 0 <= j < len(Ls) and off[Ls[j]] * off[Ls[c]] <= 0]
    if not ends:
        return []
    other = min(ends)[1]
    lo, hi = sorted((Ls[c], other))
    return list(range(lo + step, hi, step))


def bisect_search(lengths, refine: int, measure, target: float = CHILDREN_MEAN
                  ) -> dict[int, float]:
    """A length search by bisection (``search.strategy = "bisect"``): ``measure(L)``
    trains length ``L`` (every seed) and returns its mean counting accuracy. The
    longest of the coarse ``lengths`` first (the paper's L = 2000, which the report
    shows beside the chosen one); then bisection of the coarse grid for the two adjacent
    lengths whose means bracket ``target`` (the shorter below it, the longer at or above);
    then, with ``refine``, bisection of the lengths every ``refine`` between them.
    Returns each length it measured with its mean, in the order measured.

    It assumes the mean rises with L. Where the means over the grid's lengths (the
    coarse ones and, with ``refine``, those between the two that bracket the target, as
    the grid strategy trains them) cross the target once, the closest length it measured
    is the grid strategy's choice (``choose_length``): on each side of the crossing the
    lengths further from it are further from the target, and it measures the two
    lengths beside it. Where they cross more than once, it finds one crossing, and may
    choose a length that is not the grid's closest."""
    means: dict[int, float] = {}

    def at(L: int) -> float:
        if L not in means:
            means[L] = float(measure(L))
        return means[L]

    def bisect(grid: list[int], lo: int, hi: int) -> tuple[int, int]:
        # grid[lo] is below the target (lo = -1: none known to be), grid[hi] at or above
        while hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (lo, mid) if at(grid[mid]) >= target else (mid, hi)
        return lo, hi

    grid = sorted(lengths)
    if at(grid[-1]) < target:
        return means            # every length below the target: the longest is closest
    lo, hi = bisect(grid, -1, len(grid) - 1)
    if refine and lo >= 0:
        fine = [grid[lo], *range(grid[lo] + refine, grid[hi], refine), grid[hi]]
        bisect(fine, 0, len(fine) - 1)
    return means
