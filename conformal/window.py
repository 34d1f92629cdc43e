"""Residual windows: sliding windows of the last ``T`` conformity scores, kept sorted.

EnbPI (Xu and Xie, ICML 2021) builds each interval from a quantile of the last ``T`` residuals and
replaces the oldest residual by the newest one as the series goes on. Re-sorting the window at
every step costs ``O(T log T)``; here every window is kept twice, once in arrival order (a ring
buffer, to know which residual is the oldest) and once sorted, and an update deletes the oldest
value from the sorted copy and inserts the new one with two gathers (``O(T)``, no sort). A
quantile is then one gather.

A :class:`Window` holds ``S`` independent windows of length ``T`` (``S = 1`` for the plain
EnbPI window, ``S`` time-of-day slots for per-slot windows). Missing residuals (NaN: a training
point no bootstrap model left out) are kept as ``+inf`` at the end of the sorted copy and not
counted, as :func:`numpy.nanquantile` ignores NaN in MAPIE.

Quantile levels follow MAPIE 1.6.0 (``mapie.utils._compute_regression_quantile``): the level
``ceil(a (n + 1)) / n`` with ``method="lower"`` over the ``n`` valid scores, i.e. the
``k = ceil(a (n + 1))``-th smallest score (exactly: ``floor((n - 1) k / n) = k - 1`` for
``1 <= k <= n``). When ``k > n`` the quantile does not exist and is ``+inf`` (an unbounded
interval), where MAPIE raises. ``k`` is tabulated on the host in float64 for every ``n`` in
``0..T`` (:func:`order_table`), so the index is MAPIE's whatever dtype JAX computes in.

Shapes: ``S`` windows (slots), ``T`` window length; all functions are unbatched over series
(vmap at the call site).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "Window",
    "insert",
    "min_scores",
    "order_statistic",
    "order_table",
    "slot_positions",
    "window_from_history",
]


class Window(NamedTuple):
    """``S`` sliding windows of ``T`` scores.

    Attributes:
      ring: [S, T] scores in arrival order; ``ring[s, head[s]]`` is the oldest. NaN = missing.
      sorted: [S, T] the same scores ascending, missing ones as ``+inf`` at the end.
      head: [S] int32 position of the oldest score in ``ring``.
      count: [S] int32 number of valid (non-missing) scores.
    """

    ring: jax.Array
    sorted: jax.Array
    head: jax.Array
    count: jax.Array


def slot_positions(
    slots, *, n_slots: int, length: int, last: bool = True, valid=None
) -> np.ndarray:
    """Row indices filling each slot's window, oldest first: the last (or first) ``length``
    rows of each slot (only rows where ``valid``, if given), padded with ``-1`` (missing) at
    the oldest end (resp. the newest end).

    Args:
      slots: [n] int slot of each row in ``0..n_slots-1``.
      valid: [n] bool rows that may enter (default all).

    Returns:
      [S, T] int indices into the rows, ``-1`` for missing.
    """
    slots = np.asarray(slots)
    if length < 1:
        raise ValueError(f"window length must be >= 1, got {length}")
    ok = np.ones(slots.shape, bool) if valid is None else np.asarray(valid, bool)
    idx = np.full((n_slots, length), -1, dtype=np.int64)
    for s in range(n_slots):
        rows = np.flatnonzero((slots == s) & ok)
        if last:
            rows = rows[-length:]
            idx[s, length - rows.shape[0] :] = rows
        else:
            rows = rows[:length]
            idx[s, : rows.shape[0]] = rows
    return idx


def window_from_history(
    scores,
    slots=None,
    *,
    n_slots: int = 1,
    length: int,
    last: bool = True,
    skip_missing: bool = False,
):
    """The windows holding the last (or, with ``last=False``, the first) ``length`` scores of
    each slot, in arrival order.

    Host-side (NumPy) construction; leading axes of ``scores`` are batch axes (many series
    sharing the same time axis). A slot with fewer than ``length`` scores is padded with
    missing values, placed so that new scores replace them first. By default missing (NaN)
    scores keep their places (MAPIE's window of the last ``n`` rows); with ``skip_missing``
    the window takes the last ``length`` valid scores (then ``scores`` must be 1-D).

    Args:
      scores: [..., n] scores in time order (NaN = missing).
      slots: [n] int slot of each score in ``0..n_slots-1``; ``None`` puts all in slot 0.
      n_slots: number of windows ``S``.
      length: window length ``T``.

    Returns:
      A :class:`Window` of NumPy arrays with ``ring``/``sorted`` [..., S, T] and
      ``head``/``count`` [..., S].
    """
    scores = np.asarray(scores, dtype=float)
    n = scores.shape[-1]
    slots = np.zeros(n, dtype=int) if slots is None else np.asarray(slots)
    if slots.shape != (n,):
        raise ValueError(f"slots must be [n={n}], got {slots.shape}")
    valid = None
    if skip_missing:
        if scores.ndim != 1:
            raise ValueError("skip_missing needs one series of scores")
        valid = np.isfinite(scores)
    idx = slot_positions(slots, n_slots=n_slots, length=length, last=last, valid=valid)
    ring = np.where(idx >= 0, scores[..., np.maximum(idx, 0)], np.nan)
    valid = np.isfinite(ring)
    if last:
        head = np.zeros(n_slots, dtype=np.int32)
    else:
        written = (idx >= 0).sum(axis=1)
        head = (np.where(written >= length, 0, written) % length).astype(np.int32)
    batch = scores.shape[:-1]
    return Window(
        ring=ring,
        sorted=np.sort(np.where(valid, ring, np.inf), axis=-1),
        head=np.broadcast_to(head, (*batch, n_slots)).copy(),
        count=valid.sum(axis=-1).astype(np.int32),
    )


def _insert_row(ring, srt, head, count, value, valid=True):
    """One window: replace the oldest score by ``value`` (NaN = missing); with ``valid``
    False nothing changes (the oldest is put back in place: no whole-row select needed)."""
    length = ring.shape[0]
    oldest = ring[head]
    value = jnp.where(valid, value, oldest)
    old_key = jnp.where(jnp.isfinite(oldest), oldest, jnp.inf)
    is_num = jnp.isfinite(value)
    new_key = jnp.where(is_num, value, jnp.inf)
    # Delete ``old_key`` (any copy of it: equal values are interchangeable) and insert
    # ``new_key``: only the run between the two positions moves, by one place, so the new row
    # is the old one, or the old one shifted left or right, piece by piece (two binary
    # searches, two shifted copies, selects; no sort, no gather: 2x faster than a gather).
    # Both positions in one unrolled binary search (no while loop: cheaper per call).
    pos = jnp.searchsorted(srt, jnp.stack([old_key, new_key]), side="left", method="scan_unrolled")
    i_old, p0 = pos[0], pos[1]
    up = p0 > i_old  # the new value lands above the removed one
    p = jnp.where(up, p0 - 1, p0)
    k = jnp.arange(length)
    left = jnp.concatenate([srt[1:], srt[-1:]])  # left[k] = srt[k + 1]
    right = jnp.concatenate([srt[:1], srt[:-1]])  # right[k] = srt[k - 1]
    out = jnp.where(
        up & (k >= i_old) & (k < p),
        left,
        jnp.where(~up & (k > p) & (k <= i_old), right, srt),
    )
    out = jnp.where(k == p, new_key, out)
    count = count - jnp.isfinite(oldest).astype(count.dtype) + is_num.astype(count.dtype)
    ring = ring.at[head].set(value)
    head = (head + jnp.asarray(valid, head.dtype)) % length
    return ring, out, head, count


def insert(window: Window, value, slot=0, valid=True) -> Window:
    """Replace the oldest score of window ``slot`` by ``value`` (jittable, ``O(T)``).

    Args:
      window: the windows.
      value: scalar score (NaN inserts a missing value).
      slot: int window index in ``0..S-1``.
      valid: bool; False leaves the window as it is (for masked updates under jit/vmap).
    """
    row = _insert_row(
        window.ring[slot],
        window.sorted[slot],
        window.head[slot],
        window.count[slot],
        value,
        valid,
    )
    ring, srt, head, count = row
    return Window(
        ring=window.ring.at[slot].set(ring),
        sorted=window.sorted.at[slot].set(srt),
        head=window.head.at[slot].set(head),
        count=window.count.at[slot].set(count),
    )


def order_table(level: float, length: int) -> np.ndarray:
    """``k(n) = ceil(level (n + 1))`` for ``n = 0..length``, as MAPIE computes it (float64).

    ``k(n) > n`` marks a level the ``n`` scores cannot reach (unbounded quantile).

    Returns:
      [length + 1] int32.
    """
    if not 0.0 <= level <= 1.0:
        raise ValueError(f"quantile level must lie in [0, 1], got {level}")
    n = np.arange(length + 1, dtype=np.float64)
    k = np.ceil(level * (n + 1.0))
    # n = 0 has no valid quantile at any level; keep k > n so it reads as unbounded.
    k[0] = max(k[0], 1.0)
    return k.astype(np.int32)


def order_statistic(sorted_row, count, k, *, largest: bool = False):
    """The ``k``-th smallest (or, with ``largest``, the ``k``-th largest) of ``count`` valid
    scores of a sorted row, ``+inf`` (resp. ``-inf``) when ``k > count`` or ``k < 1``.

    Args:
      sorted_row: [T] ascending scores, missing ones ``+inf`` at the end.
      count: int number of valid scores.
      k: int order (1-based).
    """
    length = sorted_row.shape[0]
    ok = (k >= 1) & (k <= count)
    idx = jnp.where(largest, count - k, k - 1)
    val = sorted_row[jnp.clip(idx, 0, length - 1)]
    bad = -jnp.inf if largest else jnp.inf
    return jnp.where(ok, val, bad)


def min_scores(level: float) -> int:
    """Fewest valid scores whose conformal quantile at ``level`` exists (``ceil(level (n+1))
    <= n``): 19 for level 0.95, 39 for 0.975."""
    if not 0.0 <= level < 1.0:
        raise ValueError(f"quantile level must lie in [0, 1), got {level}")
    n = 1
    while math.ceil(level * (n + 1)) > n:
        n += 1
    return n
