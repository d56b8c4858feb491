"""Layouts: valid for every numerosity and row set; data sets are functions of a key."""
import jax
import numpy as np
import pytest

from jcount import JcountError
from jcount.scene import layouts


@pytest.mark.parametrize("rows", ["all", "close", "far", (2,), (0, 4)])
def test_layouts_valid_for_every_numerosity(rows):
    n = np.repeat(np.arange(11), 40)
    lay = layouts.sample_layouts(jax.random.PRNGKey(1), n, rows)
    cols = np.asarray(lay.columns)
    assert cols.shape == (n.size, 11) and cols.dtype == np.int8
    allowed = set(layouts.check_rows(rows))
    np.testing.assert_array_equal((cols >= 0).sum(1), n)  # one ball per column, n balls
    assert set(np.unique(cols[cols >= 0]).tolist()) <= allowed
    assert set(np.unique(cols).tolist()) <= allowed | {-1}
    if len(allowed) > 1:  # rows really are random among the allowed ones
        assert set(np.unique(cols[cols >= 0]).tolist()) == allowed


def test_columns_are_spread_over_all_positions():
    lay = layouts.sample_layouts(jax.random.PRNGKey(2), np.full(2000, 1))
    counts = np.bincount(np.argmax(np.asarray(lay.columns) >= 0, axis=1), minlength=11)
    assert counts.min() > 2000 / 11 * 0.7


def test_ball_columns_left_to_right():
    cols = np.full(11, -1, np.int8)
    cols[[9, 1, 4]] = 0
    assert np.asarray(layouts.ball_columns(cols)).tolist() == [1, 4, 9] + [11] * 8


def test_datasets_are_functions_of_their_key():
    a = layouts.training_set(jax.random.PRNGKey(5))
    b = layouts.training_set(jax.random.PRNGKey(5))
    c = layouts.training_set(jax.random.PRNGKey(6))
    assert a.columns.shape == (1000, 10, 11) and a.keys.shape == (1000, 10, 2)
    np.testing.assert_array_equal(a.columns, b.columns)
    np.testing.assert_array_equal(a.keys, b.keys)
    assert not np.array_equal(a.columns, c.columns)
    # every batch holds numerosities 1..10 in order
    want = np.tile(np.arange(1, 11), (1000, 1))
    np.testing.assert_array_equal(layouts.numerosity(a.columns), want)


def test_test_sets_close_and_far_rows():
    sets = layouts.test_sets(jax.random.PRNGKey(0))
    assert set(sets) == {"all", "close", "far"}
    for name, allowed in [("close", {0, 1}), ("far", {3, 4})]:
        cols = np.asarray(sets[name].columns)
        assert cols.shape == (50, 10, 11)
        assert set(np.unique(cols[cols >= 0]).tolist()) == allowed
    assert not np.array_equal(sets["close"].columns, sets["far"].columns)


def test_bad_numerosity_and_rows():
    key = jax.random.PRNGKey(0)
    with pytest.raises(JcountError, match=r"numerosity must be in 0..10, got \[11\]"):
        layouts.sample_layouts(key, np.array([3, 11]))
    with pytest.raises(JcountError, match="numerosity"):
        layouts.sample_layouts(key, np.array([-1]))
    with pytest.raises(JcountError, match="empty and cannot hold 4 balls"):
        layouts.sample_layouts(key, np.array([4]), ())
    with pytest.raises(JcountError, match=r"rows must be in 0..4, got \[5\]"):
        layouts.sample_layouts(key, np.array([4]), (0, 5))
    with pytest.raises(JcountError, match="unknown row set 'middle'"):
        layouts.sample_layouts(key, np.array([4]), "middle")
    # an empty row set can still hold 0 balls
    assert (np.asarray(layouts.sample_layouts(key, np.array([0]), ()).columns) == -1).all()


def test_sampling_jits_with_traced_numerosities():
    f = jax.jit(lambda k, n: layouts.sample_layouts(k, n, "far").columns)
    cols = np.asarray(f(jax.random.PRNGKey(3), np.arange(11)))
    np.testing.assert_array_equal((cols >= 0).sum(1), np.arange(11))
