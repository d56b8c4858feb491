"""The puppet-incorrect condition (Alibali & DiRusso's condition 6, which the paper left
out; decisions.md "Beyond the paper"): the puppet skips a ball, or points at one ball
twice, and the network counts while watching it.

The puppet-correct hand (``skills.targets``) shows its j-th point at step j = 1..n: ball
c_j. An incorrect puppet's j-th point is at ball b_j, shown at steps j = 1..m:

- "skip" at ball k (1 <= k <= n, n >= 2): b = 1..k-1, k+1..n (m = n - 1 points);
- "double" at ball k (1 <= k <= n, n <= 9): b = 1..k, k, k+1..n (m = n + 1 points).

A count that follows the puppet ends one short after a skip and one long after a double
point (hence n <= 9 there: there is no word past ten). The number targets stay the
true count, min(t + 1, n): the network is right when it counts the balls, not the
puppet's points.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jcount.model.network import Sequences
from jcount.scene.skills import MAX_WORD, N_STEPS, skill_id, targets
from jcount.scene import layouts
from jcount.scene.postures import BASE

ERRORS = ("correct", "skip", "double")


def error_id(name: str) -> int:
    if name not in ERRORS:
        from jcount import JcountError
        raise JcountError(f"unknown puppet error {name!r}; known: {', '.join(ERRORS)}")
    return ERRORS.index(name)


def points_made(n, error) -> np.ndarray:
    """How many points the puppet makes: n, n - 1 (skip), n + 1 (double); what a count
    that follows it ends on."""
    return np.asarray(n) + np.select([np.asarray(error) == 1, np.asarray(error) == 2],
                                     [-1, 1], 0)


def valid(n, error, at) -> np.ndarray:
    """Whether ``error`` at ball ``at`` is possible with ``n`` balls (see the module)."""
    n, error, at = map(np.asarray, (n, error, at))
    inside = (at >= 1) & (at <= n)
    return np.select([error == 0, error == 1, error == 2],
                     [np.ones_like(inside), inside & (n >= 2), inside & (n <= MAX_WORD - 1)],
                     False)


def puppet_hands(columns: jax.Array, error: jax.Array, at: jax.Array) -> jax.Array:
    """The puppet's hand at each step, [B, 15] (11 = none), for layouts ``columns``
    [B, 11], errors ``error`` [B] (indices into ``ERRORS``) at balls ``at`` [B]
    (1-based; ignored when correct)."""
    error = jnp.asarray(error, jnp.int32)[:, None]
    at = jnp.asarray(at, jnp.int32)[:, None]
    n = layouts.numerosity(columns)[:, None]
    order = layouts.ball_columns(columns)                    # [B, 11] c_1..c_n, then 11
    j = jnp.arange(N_STEPS)[None, :]                         # the step, = the point's index
    ball = jnp.where(error == 1, jnp.where(j < at, j, j + 1),
                     jnp.where(error == 2, jnp.where(j <= at, j, j - 1), j))
    m = n + jnp.where(error == 1, -1, jnp.where(error == 2, 1, 0))
    shown = (j >= 1) & (j <= m)
    hand = jnp.take_along_axis(order, jnp.clip(ball - 1, 0, 10), axis=1)
    return jnp.where(shown, hand, BASE).astype(jnp.int32)


def puppet_sequences(columns: jax.Array, layout: jax.Array, error: jax.Array,
                     at: jax.Array) -> Sequences:
    """Puppet sequences (skill 6's triggers and number targets) of layouts ``layout`` [B]
    (indices into ``columns`` [L, 11]) whose puppet makes ``error`` at ball ``at``."""
    cols = columns[layout]
    tg = targets(cols, jnp.full(layout.shape, skill_id("puppet"), jnp.int32))
    return Sequences(layout, tg._replace(puppet_hand=puppet_hands(cols, error, at)))


# The training draws (``training_hands``) come from a stream of their own of each run's
# schedule key, so no other draw changes with them.
TRAINING_STREAM = 0x707570


def training_hands(key, share, iteration, columns: jax.Array, tg) -> jax.Array:
    """The puppet's hands [B, 15] of a training batch's sequences (targets ``tg``, their
    layouts ``columns`` [B, 11]): each puppet sequence errs with probability ``share``,
    a skip or a double point (each half the time, where both are possible) at a ball
    drawn uniformly; the others keep ``tg.puppet_hand``. Drawn from the run's ``key``
    at ``iteration``."""
    k = jax.random.fold_in(jax.random.fold_in(key, TRAINING_STREAM), iteration)
    k_err, k_kind, k_at = jax.random.split(k, 3)
    b = columns.shape[0]
    n = layouts.numerosity(columns)
    errs = jax.random.uniform(k_err, (b,)) < share
    kind = jnp.where(n <= 1, 2, jnp.where(n >= MAX_WORD, 1,
                                          1 + jax.random.bernoulli(k_kind, 0.5, (b,))))
    at = 1 + jnp.floor(jax.random.uniform(k_at, (b,)) * n).astype(jnp.int32)
    is_puppet = jnp.any(tg.puppet_hand != BASE, axis=1)       # a puppet sequence shows it
    error = jnp.where(errs & is_puppet, kind, 0)
    return jnp.where((error > 0)[:, None], puppet_hands(columns, error, jnp.minimum(at, n)),
                     tg.puppet_hand)


def enumerate_errors(n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every possible (layout, error, ball) for layouts of numerosities ``n`` [L]: the
    correct puppet once per layout, then each error at each ball it can happen at.
    Returns (layout, error, at), each [B] int32."""
    rows = [(i, 0, 0) for i in range(len(n))]
    for e in (1, 2):
        rows += [(i, e, k) for i, ni in enumerate(np.asarray(n)) for k in range(1, ni + 1)
                 if valid(ni, e, k)]
    return tuple(np.asarray(c, np.int32) for c in zip(*rows))
