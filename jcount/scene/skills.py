"""The six simulated skills (paper, "Simulated skills", Table 2; decisions.md "Skills").

Skills are identified by an integer id (0..5, the paper's number minus one), which may be a
traced array so one batch can mix skills. For a layout with n balls in columns
c_1 < ... < c_n and time steps t = 0..14:

- counting number target: min(t + 1, n) (the last word is held); recitation: min(t + 1, 10);
- pointing gesture target (pointing, count-point): posture(c_{t+1}) for t < n, then base;
- puppet: the hand a perfect self-pointing network would see, posture(c_t) for
  1 <= t <= n, nothing otherwise, drawn in addition to the network's own hand (a
  puppet-trained network keeps its own at base).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError
from jcount.scene import layouts
from jcount.scene.postures import BASE

N_STEPS = 15
MAX_WORD = 10
class Skill(NamedTuple):
    """One skill of the paper's Table 2, with everything the code reads of it: its
    triggers, what its targets ask, and how reports and figures name and draw it."""
    name: str                  # its id in configs, metrics and files
    triggers: tuple            # (visual trigger, gesture trigger, number trigger)
    points: bool               # gesture target: point at the balls
    counts: bool               # number target: count the balls
    recites: bool              # number target: recite 1..10
    puppet: bool               # the puppet's hand is in the image too
    label: str                 # in reports ("counting with pointing")
    short: str                 # in figures and short cells ("pointing")
    colour: str                # in figures (matplotlib's)


# The paper's Table 2, in its order (a skill's id is its row: the paper's number - 1).
RECORDS = (
    Skill("do_nothing", (0, 0, 0), False, False, False, False,
          "do nothing", "do nothing", "tab:grey"),
    Skill("pointing", (1, 1, 0), True, False, False, False,
          "pointing", "pointing", "tab:grey"),
    Skill("recitation", (0, 0, 1), False, False, True, False,
          "recitation", "recitation", "tab:grey"),
    Skill("count_point", (1, 1, 1), True, True, False, False,
          "counting with pointing", "pointing", "tab:blue"),
    Skill("count_nopoint", (1, 0, 1), False, True, False, False,
          "counting without pointing", "no pointing", "tab:orange"),
    # as counting without pointing, but a perfect hand is in the image
    Skill("puppet", (1, 0, 1), False, True, False, True,
          "counting with a pointing puppet", "puppet", "tab:green"),
)
SKILLS = tuple(s.name for s in RECORDS)
COUNTING = tuple(s.name for s in RECORDS if s.counts)
BY_NAME = {s.name: s for s in RECORDS}
# the arrays a program indexes by a (traced) skill id: one row per record, derived here
TRIGGERS = np.array([s.triggers for s in RECORDS], np.float32)
_POINTS = np.array([s.points for s in RECORDS], bool)
_COUNTS = np.array([s.counts for s in RECORDS], bool)
_RECITES = np.array([s.recites for s in RECORDS], bool)
_PUPPET = np.array([s.puppet for s in RECORDS], bool)


def field_of(field: str, names=None) -> dict[str, object]:
    """{skill name: its record's ``field``} for ``names`` (default: every skill), in
    their order: the reports' labels, the figures' short names and colours."""
    return {n: getattr(BY_NAME[n], field) for n in (SKILLS if names is None else names)}


def own_and_puppet_hands() -> tuple[str, ...]:
    """The skills whose sequences can show the own hand (a pointing gesture target) and
    the puppet's at once. None today: the puppet's own target is base. The fast encoders'
    teacher-forced path has no two-hand frames, so it refuses any such skill
    (``encoders.unroll``)."""
    return tuple(SKILLS[i] for i in np.flatnonzero(_POINTS & _PUPPET))


def skill_id(name: str) -> int:
    """The id of a skill by its name (``SKILLS``) or its number in the paper ("1".."6")."""
    if isinstance(name, str) and name.isdigit() and 1 <= int(name) <= len(SKILLS):
        return int(name) - 1
    if name not in SKILLS:
        raise JcountError(f"unknown skill {name!r}; known: {', '.join(SKILLS)} (or 1..6)")
    return SKILLS.index(name)


class Targets(NamedTuple):
    """What a batch of (layout, skill) pairs asks of the network. Shapes for batch [B]."""
    trigger: jax.Array      # [B, 2] float32 (gesture trigger, number trigger)
    visual: jax.Array       # [B] float32: draw the visual-trigger line
    number: jax.Array       # [B, 15] int32 number word per step (0..10)
    gesture: jax.Array      # [B, 15] int32 target posture per step (0..10 column, 11 base)
    puppet_hand: jax.Array  # [B, 15] int32 the puppet's hand per step (11 = none)


def targets(columns: jax.Array, skill: jax.Array) -> Targets:
    """Targets for layouts ``columns`` [B, 11] under skills ``skill`` [B] (ints 0..5)."""
    skill = jnp.asarray(skill, jnp.int32)
    t = jnp.arange(N_STEPS)                                  # [15]
    n = layouts.numerosity(columns)[:, None]                 # [B, 1]
    order = layouts.ball_columns(columns)                    # [B, 11] c_1..c_n, then 11
    take = lambda i: jnp.take_along_axis(order, jnp.minimum(i, 10), axis=1)

    counts = jnp.asarray(_COUNTS)[skill][:, None]
    recites = jnp.asarray(_RECITES)[skill][:, None]
    number = jnp.where(counts, jnp.minimum(t + 1, n),
                       jnp.where(recites, jnp.minimum(t + 1, MAX_WORD), 0))

    step = jnp.broadcast_to(t, order.shape[:1] + (N_STEPS,))
    pointing = jnp.where(step < n, take(step), BASE)         # posture(c_{t+1}) while t < n
    gesture = jnp.where(jnp.asarray(_POINTS)[skill][:, None], pointing, BASE)

    seen = jnp.where((step >= 1) & (step <= n), take(jnp.maximum(step - 1, 0)), BASE)
    puppet = jnp.asarray(_PUPPET)[skill]
    puppet_hand = jnp.where(puppet[:, None], seen, BASE)

    trig = jnp.asarray(TRIGGERS)[skill]
    return Targets(trig[:, 1:], trig[:, 0], number.astype(jnp.int32),
                   gesture.astype(jnp.int32), puppet_hand.astype(jnp.int32))


def nearest_posture(gesture: jax.Array, postures: jax.Array) -> jax.Array:
    """Index (0..11) of the posture [12, 7] nearest to gesture outputs [..., 7]."""
    d = jnp.sum((gesture[..., None, :] - postures) ** 2, axis=-1)
    return jnp.argmin(d, axis=-1)
