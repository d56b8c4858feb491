"""The anatomy of counting errors (decisions.md "Beyond the paper"): what a wrong counting
sequence's words did, and what its own pointing did at the same steps. Host numpy over
``beyond.trace``'s per-step decisions.

Words s_0..s_14 (s_-1 = 0) against the count min(t + 1, n); a wrong sequence is, by the
first that applies:
- "went_on": 1, 2, .., m in order and held, m > n (past the last ball);
- "after_count": its first n words are the count, 1..n, but it does not hold "n" after
  (it says a word more and comes back, or goes back to an earlier one): the count was
  right, the answer not held;
- "other": it says "zero" during a count, or a word lower than the one before;
- "skipped_word": a word follows the one before by two or more (one is left out; a
  count that starts at two skips "one");
- "repeated_word": it holds a word and then counts on (one word said twice);
- "stopped_early": 1, 2, .., m in order and held, m < n.

Pointing p_t (the posture nearest the gesture output) as the ball it points at: b_t = j
at ball c_j, 0 at base (no pointing), -1 at a column without a ball. Its next point is
expected at the ball after the last one it pointed at, last + 1, or base once that was
c_n. A step whose point is not the expected one is, by the first that applies:
- "off_ball": it points at a column without a ball;
- "stopped_early": base while balls are left;
- "pointed_past": a ball after its last point was at c_n (it goes on past the last ball);
- "skipped_ball": a ball after the expected one;
- "pointed_twice": a ball before the expected one (the same one again, or an earlier).
"""
from __future__ import annotations

import numpy as np

from jcount.scene.skills import N_STEPS
from jcount.scene.postures import BASE

WORD_ERRORS = ("skipped_word", "repeated_word", "stopped_early", "went_on", "after_count",
               "other")
POINT_ERRORS = ("off_ball", "stopped_early", "pointed_past", "skipped_ball",
                "pointed_twice")
NONE = -1


def count_targets(n: np.ndarray) -> np.ndarray:
    """[N, 15]: min(t + 1, n)."""
    return np.minimum(np.arange(N_STEPS)[None, :] + 1, np.asarray(n)[:, None])


def word_errors(said: np.ndarray, n: np.ndarray) -> np.ndarray:
    """[N] the index into ``WORD_ERRORS`` of each sequence's error (``NONE``: right) for
    words ``said`` [N, 15] counting ``n`` [N] balls."""
    said, n = np.asarray(said), np.asarray(n)
    d = np.diff(said, axis=1, prepend=0)                              # s_t - s_(t-1)
    right = np.all(said == count_targets(n), axis=1)
    other = np.any(said == 0, axis=1) | np.any(d < 0, axis=1)
    skipped = np.any(d >= 2, axis=1)
    rises_later = np.flip(np.maximum.accumulate(np.flip(d > 0, 1), axis=1), 1)  # any at >= t
    later = np.concatenate([rises_later[:, 1:], np.zeros_like(rises_later[:, :1])], axis=1)
    repeated = np.any((d == 0) & later, axis=1)
    last = said[:, -1]
    target = count_targets(n)
    counted = np.all((said == target) | (np.arange(said.shape[1])[None, :] >= n[:, None]),
                     axis=1)                                    # words t < n right
    in_order = ~(other | skipped | repeated)
    code = np.select([right, in_order & (last > n), counted, other, skipped, repeated,
                      last < n],
                     [NONE] + [WORD_ERRORS.index(k) for k in (
                         "went_on", "after_count", "other", "skipped_word",
                         "repeated_word", "stopped_early")], WORD_ERRORS.index("other"))
    return code.astype(np.int32)


def balls_pointed(pointed: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """[N, 15] the ball each step points at: j for ball c_j (1-based, left to right), 0 at
    base, -1 at a column without a ball. ``columns`` [N, 11] (``layouts``: -1 empty)."""
    pointed, columns = np.asarray(pointed), np.asarray(columns)
    has = columns >= 0
    rank = np.cumsum(has, axis=1) * has                                # c_j -> j, else 0
    at = np.take_along_axis(rank, np.minimum(pointed, columns.shape[1] - 1), axis=1)
    return np.where(pointed == BASE, 0, np.where(at > 0, at, -1)).astype(np.int32)


def point_errors(pointed: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """[N, 15] the index into ``POINT_ERRORS`` of each step's pointing error (``NONE``:
    the expected point) against its own earlier points (see the module)."""
    b = balls_pointed(pointed, columns)
    n = (np.asarray(columns) >= 0).sum(axis=1)
    out = np.full(b.shape, NONE, np.int32)
    last = np.zeros(len(b), np.int64)
    for t in range(b.shape[1]):
        done = last >= n
        expected = np.where(done, 0, last + 1)
        bt = b[:, t]
        out[:, t] = np.select(
            [bt == expected, bt < 0, bt == 0, done, bt > expected, True],
            [NONE, 0, 1, 2, 3, 4])
        last = np.where(bt > 0, bt, last)
    return out


def points_made(pointed: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """[N] how many steps point at a ball: what a count that follows its own pointing,
    one word per point, ends on."""
    return (balls_pointed(pointed, columns) > 0).sum(axis=1)


def first(flags: np.ndarray) -> np.ndarray:
    """[N] the first step where ``flags`` [N, 15] holds, or ``NONE``."""
    flags = np.asarray(flags)
    return np.where(flags.any(axis=1), flags.argmax(axis=1), NONE).astype(np.int32)


def first_word_error(said: np.ndarray, n: np.ndarray) -> np.ndarray:
    return first(np.asarray(said) != count_targets(n))


def first_point_error(pointed: np.ndarray, columns: np.ndarray) -> tuple[np.ndarray,
                                                                         np.ndarray]:
    """([N] the first step of a pointing error or ``NONE``, [N] its kind or ``NONE``)."""
    errs = point_errors(pointed, columns)
    step = first(errs != NONE)
    kind = np.where(step >= 0, np.take_along_axis(errs, np.maximum(step, 0)[:, None],
                                                  axis=1)[:, 0], NONE)
    return step, kind.astype(np.int32)
