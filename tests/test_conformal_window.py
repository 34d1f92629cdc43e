"""Sorted ring-buffer windows: insertion against a brute-force window, wrap-around, quantiles
against NumPy/MAPIE's conformal quantile."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conformal.window import (
    insert,
    min_scores,
    order_statistic,
    order_table,
    slot_positions,
    window_from_history,
)


def _as_jax(w):
    return jax.tree.map(jnp.asarray, w)


def test_insert_wraps_around_and_stays_sorted():
    """3.5 laps of a length-7 ring: after every insert the sorted copy is the sorted last 7
    values, with ties and repeated values included."""
    rng = np.random.default_rng(0)
    length = 7
    history = list(rng.integers(0, 5, size=length).astype(float))  # ties on purpose
    w = _as_jax(window_from_history(np.array(history), length=length))
    step = jax.jit(lambda w, v: insert(w, v, 0))
    for k in range(int(3.5 * length)):
        v = float(rng.integers(0, 5)) + (0.5 if k % 3 == 0 else 0.0)
        w = step(w, v)
        history.append(v)
        last = np.array(history[-length:])
        np.testing.assert_array_equal(np.asarray(w.sorted[0]), np.sort(last))
        # The ring holds the same values in arrival order, oldest at head.
        ring = np.roll(np.asarray(w.ring[0]), -int(w.head[0]))
        np.testing.assert_array_equal(ring, last)
        assert int(w.count[0]) == length
    assert int(w.head[0]) == (int(3.5 * length)) % length


def test_missing_values_are_not_counted_and_are_replaced_first():
    w = _as_jax(window_from_history(np.array([1.0, 3.0]), length=5))  # 3 missing slots
    assert int(w.count[0]) == 2
    np.testing.assert_array_equal(np.asarray(w.sorted[0])[:2], [1.0, 3.0])
    assert np.all(np.isinf(np.asarray(w.sorted[0])[2:]))
    for v, expect in ((2.0, 3), (0.5, 4), (4.0, 5), (9.0, 5)):
        w = insert(w, v, 0)
        assert int(w.count[0]) == expect
    # After 4 inserts into a 5-window seeded [nan nan nan 1 3]: oldest dropped in order.
    np.testing.assert_array_equal(np.asarray(w.sorted[0]), [0.5, 2.0, 3.0, 4.0, 9.0])
    w = insert(w, np.nan, 0)  # a missing score leaves the window one shorter
    assert int(w.count[0]) == 4
    np.testing.assert_array_equal(np.asarray(w.sorted[0])[:4], [0.5, 2.0, 4.0, 9.0])


def test_slots_are_independent_windows():
    scores = np.arange(12, dtype=float)
    slots = np.arange(12) % 3
    w = _as_jax(window_from_history(scores, slots, n_slots=3, length=2))
    np.testing.assert_array_equal(np.asarray(w.sorted), [[6, 9], [7, 10], [8, 11]])
    w = insert(w, -1.0, 1)
    np.testing.assert_array_equal(np.asarray(w.sorted), [[6, 9], [-1, 10], [8, 11]])
    idx = slot_positions(slots, n_slots=3, length=5, last=False)
    np.testing.assert_array_equal(idx[0], [0, 3, 6, 9, -1])


@pytest.mark.parametrize("level", [0.9, 0.95, 0.975, 0.5, 1 - 0.05 / 2])
def test_order_statistic_is_mapies_conformal_quantile(level):
    """k(n) = ceil(level (n + 1)); the k-th smallest equals np.nanquantile(..., ceil(level
    (n+1))/n, method="lower") (MAPIE 1.6.0's _compute_regression_quantile)."""
    rng = np.random.default_rng(1)
    length = 60
    table = order_table(level, length)
    for n in range(1, length + 1):
        vals = rng.normal(size=n)
        srt = np.concatenate([np.sort(vals), np.full(length - n, np.inf)])
        got = float(order_statistic(jnp.asarray(srt), n, int(table[n])))
        q = math.ceil(level * (n + 1)) / n
        if q > 1:
            assert got == np.inf
        else:
            assert got == np.nanquantile(vals, q, method="lower")
        # Lower tail: the k-th largest equals -quantile(-x) (MAPIE's reverse=True side).
        got_lo = float(order_statistic(jnp.asarray(srt), n, int(table[n]), largest=True))
        if q <= 1:
            assert got_lo == -np.nanquantile(-vals, q, method="lower")
        else:
            assert got_lo == -np.inf


def test_min_scores():
    assert min_scores(0.95) == 19
    assert min_scores(0.9) == 9
    assert math.ceil(0.95 * (19 + 1)) <= 19 and math.ceil(0.95 * (18 + 1)) > 18


def test_masked_insert_changes_nothing():
    w = _as_jax(window_from_history(np.array([3.0, 1.0, 2.0]), length=3))
    same = insert(w, 7.0, 0, False)
    for a, b in zip(jax.tree.leaves(w), jax.tree.leaves(same)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    moved = insert(w, 7.0, 0, True)
    np.testing.assert_array_equal(np.asarray(moved.sorted[0]), [1.0, 2.0, 7.0])
