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
SKILLS = ("do_nothing", "pointing", "recitation", "count_point", "count_nopoint", "puppet")
COUNTING = ("count_point", "count_nopoint", "puppet")
# (visual trigger, gesture trigger, number trigger), the paper's Table 2.
TRIGGERS = np.array([
    (0, 0, 0),  # 1 do nothing
    (1, 1, 0),  # 2 pointing
    (0, 0, 1),  # 3 recitation
    (1, 1, 1),  # 4 counting with pointing
    (1, 0, 1),  # 5 counting without pointing
    (1, 0, 1),  # 6 puppet (as 5, but a perfect hand is in the image)
], np.float32)
_POINTS = np.array([0, 1, 0, 1, 0, 0], bool)     # gesture target: point at the balls
_COUNTS = np.array([0, 0, 0, 1, 1, 1], bool)     # number target: count the balls
_RECITES = np.array([0, 0, 1, 0, 0, 0], bool)    # number target: recite 1..10
_PUPPET = np.array([0, 0, 0, 0, 0, 1], bool)     # the puppet's hand is in the image too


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
