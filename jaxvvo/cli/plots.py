"""Figures of EnbPI intervals: the paper's Fig. 7 (a PV unit) and Fig. 8 (total load), and
coverage by hour of day. Matplotlib with the Agg backend, saved as PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_coverage_by_hour", "plot_interval", "two_day_window"]


def _figure(width: float, height: float):
    # A bare Figure (no pyplot): no global backend or state is touched.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=120)
    return fig, fig.subplots()


def two_day_window(time: np.ndarray, mask: np.ndarray, *, days: int = 2, start=None) -> slice:
    """Indices of ``days`` whole (UTC) days: from ``start`` (a date) or from the first
    midnight at or after the first ``True`` of ``mask``."""
    time = np.asarray(time)
    midnight = time == time.astype("datetime64[D]").astype(time.dtype)
    if start is not None:
        i0 = int(np.searchsorted(time, np.datetime64(str(start), "D").astype(time.dtype)))
    else:
        first = int(np.flatnonzero(mask)[0]) if np.any(mask) else 0
        later = np.flatnonzero(midnight[first:])
        i0 = first + int(later[0]) if later.size else first
    per_day = int(np.timedelta64(1, "D") / (time[1] - time[0]))
    i1 = min(i0 + days * per_day, time.shape[0])
    if i1 <= i0:
        raise ValueError(f"no {days} days to plot from {start or 'the test part'}")
    return slice(i0, i1)


def plot_interval(
    path: str | Path,
    time,
    y,
    center,
    lower,
    upper,
    *,
    title: str,
    ylabel: str,
    alpha: float = 0.05,
) -> Path:
    """Actual values, forecast and the ``1 - alpha`` interval over a time window, as PNG."""
    fig, ax = _figure(9, 3.6)
    t = np.asarray(time).astype("datetime64[m]").astype(object)
    ax.fill_between(
        t,
        lower,
        upper,
        color="tab:blue",
        alpha=0.25,
        lw=0,
        label=f"EnbPI {100 * (1 - alpha):.0f}% interval",
    )
    ax.plot(t, center, color="tab:blue", lw=1.4, label="forecast")
    ax.plot(t, y, color="black", lw=1.0, ls="--", label="actual")
    inside = (np.asarray(y) >= lower) & (np.asarray(y) <= upper)
    ax.set_title(f"{title} (covered {100 * inside.mean():.1f}% of these steps)")
    ax.set_ylabel(ylabel)
    ax.set_xlabel("time (UTC)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.autofmt_xdate()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def plot_coverage_by_hour(path: str | Path, reports: dict, *, alpha: float = 0.05) -> Path:
    """Coverage by hour of day of several series: ``reports`` maps a label to a
    :class:`conformal.SlotReport` over 24 hours."""
    fig, ax = _figure(8, 3.6)
    hours = np.arange(24)
    for label, rep in reports.items():
        ax.plot(hours, rep.coverage, marker="o", ms=3, label=label)
    ax.axhline(1 - alpha, color="black", lw=0.8, ls="--", label=f"target {1 - alpha:.2f}")
    ax.set_xlabel("hour of day (UTC)")
    ax.set_ylabel("coverage (test part)")
    ax.set_ylim(0.7, 1.0)
    ax.set_xticks(hours[::2])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
