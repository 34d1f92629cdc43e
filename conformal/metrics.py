"""Interval quality: coverage and width, overall and by time-of-day slot.

All functions are NumPy (reporting, not training) and ignore entries where ``mask`` is False or
any input is NaN.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["SlotReport", "by_slot", "coverage", "mean_width"]


def _mask(y, lower, upper, mask):
    y, lower, upper = (np.asarray(a, dtype=float) for a in (y, lower, upper))
    ok = ~(np.isnan(y) | np.isnan(lower) | np.isnan(upper))
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    return y, lower, upper, ok


def coverage(y, lower, upper, mask=None) -> float:
    """Fraction of ``lower <= y <= upper`` (NaN when nothing is counted)."""
    y, lower, upper, ok = _mask(y, lower, upper, mask)
    if not ok.any():
        return float("nan")
    return float(np.mean((y[ok] >= lower[ok]) & (y[ok] <= upper[ok])))


def mean_width(lower, upper, mask=None) -> float:
    """Mean of ``upper - lower`` (NaN when nothing is counted)."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    _, _, _, ok = _mask(lower, lower, upper, mask)
    return float(np.mean((upper - lower)[ok])) if ok.any() else float("nan")


class SlotReport(NamedTuple):
    """Per-slot coverage, mean width and number of counted points, each [S]."""

    coverage: np.ndarray
    width: np.ndarray
    count: np.ndarray


def by_slot(y, lower, upper, slots, n_slots: int, mask=None) -> SlotReport:
    """Coverage and width per time-of-day slot (e.g. hour of day: ``slots = step // 2``)."""
    y, lower, upper, ok = _mask(y, lower, upper, mask)
    slots = np.asarray(slots)
    cov, wid, cnt = (np.full(n_slots, np.nan), np.full(n_slots, np.nan), np.zeros(n_slots, int))
    for s in range(n_slots):
        sel = ok & (slots == s)
        cnt[s] = int(sel.sum())
        if cnt[s]:
            cov[s] = np.mean((y[sel] >= lower[sel]) & (y[sel] <= upper[sel]))
            wid[s] = np.mean(upper[sel] - lower[sel])
    return SlotReport(coverage=cov, width=wid, count=cnt)
