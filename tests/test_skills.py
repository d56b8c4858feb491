"""Targets of every skill, worked out by hand (decisions.md "Skills")."""
import jax.numpy as jnp
import numpy as np
import pytest

from jcount import JcountError
from jcount.scene import skills
from jcount.scene.postures import BASE, gesture_targets

# 3 balls in columns 1, 4, 9 (rows arbitrary).
LAYOUT = np.full(11, -1, np.int8)
LAYOUT[[1, 4, 9]] = [2, 0, 4]
B = BASE


def _targets(skill):
    return skills.targets(jnp.asarray(LAYOUT[None]), jnp.asarray([skill]))


def test_triggers_match_the_paper_table():
    want = {  # (visual, gesture, number)
        "do_nothing": (0, 0, 0), "pointing": (1, 1, 0), "recitation": (0, 0, 1),
        "count_point": (1, 1, 1), "count_nopoint": (1, 0, 1), "puppet": (1, 0, 1)}
    for name, (v, g, n) in want.items():
        t = _targets(skills.skill_id(name))
        assert float(t.visual[0]) == v
        assert t.trigger[0].tolist() == [g, n]


def test_do_nothing():
    t = _targets(0)
    assert t.number[0].tolist() == [0] * 15
    assert t.gesture[0].tolist() == [B] * 15
    assert t.puppet_hand[0].tolist() == [B] * 15


def test_pointing():
    t = _targets(1)
    assert t.number[0].tolist() == [0] * 15
    assert t.gesture[0].tolist() == [1, 4, 9] + [B] * 12


def test_recitation():
    t = _targets(2)
    assert t.number[0].tolist() == [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 10, 10, 10, 10, 10]
    assert t.gesture[0].tolist() == [B] * 15


def test_count_point():
    t = _targets(3)
    assert t.number[0].tolist() == [1, 2, 3] + [3] * 12
    assert t.gesture[0].tolist() == [1, 4, 9] + [B] * 12
    assert t.puppet_hand[0].tolist() == [B] * 15


def test_count_nopoint():
    t = _targets(4)
    assert t.number[0].tolist() == [1, 2, 3] + [3] * 12
    assert t.gesture[0].tolist() == [B] * 15


def test_puppet_shows_the_hand_of_the_ball_counted_last():
    t = _targets(5)
    assert t.number[0].tolist() == [1, 2, 3] + [3] * 12
    assert t.gesture[0].tolist() == [B] * 15
    # nothing at t = 0, posture(c_t) for 1 <= t <= n, nothing after
    assert t.puppet_hand[0].tolist() == [B, 1, 4, 9] + [B] * 11


def test_mixed_batch_and_empty_and_full_layouts():
    empty = np.full(11, -1, np.int8)
    full = np.zeros(11, np.int8)
    full[3] = -1  # 10 balls: every column but 3
    cols = jnp.asarray(np.stack([empty, full, full, LAYOUT]))
    t = skills.targets(cols, jnp.asarray([3, 3, 2, 5]))
    assert t.number[0].tolist() == [0] * 15  # counting nothing: 0 words
    assert t.gesture[0].tolist() == [B] * 15
    assert t.number[1].tolist() == list(range(1, 11)) + [10] * 5
    assert t.gesture[1].tolist() == [0, 1, 2, 4, 5, 6, 7, 8, 9, 10] + [B] * 5
    assert t.number[2].tolist() == list(range(1, 11)) + [10] * 5
    assert t.puppet_hand[3].tolist() == [B, 1, 4, 9] + [B] * 11


def test_skill_names_and_unknown_skill():
    assert [skills.skill_id(n) for n in skills.SKILLS] == list(range(6))
    assert skills.skill_id("6") == 5
    with pytest.raises(JcountError, match="unknown skill 'counting'"):
        skills.skill_id("counting")


def test_one_record_per_skill_and_every_table_derived_from_them():
    """The arrays a program indexes by a skill id (JAX clamps an index past the end, so
    a missing row would read its neighbour's) and the names the reports and figures use
    are one row per skill, read from the one table of records; the labels are the
    paper's conditions."""
    from jcount.beyond import beyond_figures, beyond_statistics
    from jcount.findings import analysis, study_figures
    n = len(skills.RECORDS)
    assert skills.SKILLS == tuple(r.name for r in skills.RECORDS) and n == 6
    for table in (skills.TRIGGERS, skills._POINTS, skills._COUNTS, skills._RECITES,
                  skills._PUPPET):
        assert table.shape[0] == n
    assert skills.COUNTING == ("count_point", "count_nopoint", "puppet")
    for names in (analysis.LABELS, study_figures.SHORT, study_figures.COLORS,
                  beyond_figures.SHORT, beyond_figures.COLORS, beyond_statistics.LABEL):
        assert set(names) <= set(skills.SKILLS)
    assert analysis.LABELS == {"count_point": "counting with pointing",
                               "count_nopoint": "counting without pointing",
                               "puppet": "counting with a pointing puppet"}
    assert len(set(study_figures.COLORS.values())) == 3    # the conditions apart
    with pytest.raises(KeyError):
        skills.field_of("label", ["counting"])


def test_nearest_posture():
    post = jnp.asarray(gesture_targets())
    assert skills.nearest_posture(post, post).tolist() == list(range(12))
    halfway = 0.7 * post[4] + 0.3 * post[5]
    assert int(skills.nearest_posture(halfway, post)) == 4
