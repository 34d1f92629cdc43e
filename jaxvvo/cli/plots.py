"""Every figure of the command line, one function each, saved as PNG.

* EnbPI intervals (``jaxvvo conformal``): :func:`plot_interval` (the paper's Fig. 7, a PV unit,
  and Fig. 8, total load) and :func:`plot_coverage_by_hour`;
* training (``jaxvvo train``): :func:`plot_training`, reward and voltage deviation (Fig. 9);
  ``jaxvvo paper``: :func:`plot_training_methods`, the same for several learners (Figs. 9, 12,
  13), and :func:`plot_voltage_extremes`, every method's lowest and highest voltage per
  half-hour of the test sweep (Fig. 10);
* online testing (``jaxvvo evaluate``): :func:`plot_voltage_profile` (Fig. 10) and
  :func:`plot_actions` (Fig. 11);
* the MICP baseline (``jaxvvo micp``): :func:`plot_micp`, loss and voltages per half-hour.

Each draws on a bare :class:`matplotlib.figure.Figure` (no pyplot: no global backend or state is
touched) and returns the path written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

__all__ = [
    "plot_actions",
    "plot_coverage_by_hour",
    "plot_interval",
    "plot_micp",
    "plot_training",
    "plot_training_methods",
    "plot_voltage_extremes",
    "plot_voltage_profile",
    "two_day_window",
]


def _figure(width: float, height: float):
    fig = Figure(figsize=(width, height), dpi=120)
    return fig, fig.subplots()


def _save(fig: Figure, path, **kwargs) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, **kwargs)
    return path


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
    return _save(fig, path)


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
    return _save(fig, path)


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    window = max(1, min(window, x.shape[-1]))
    kernel = np.ones(window) / window
    return np.stack([np.convolve(row, kernel, mode="valid") for row in x])


def plot_training(path: str | Path, logs: dict, *, title: str) -> Path:
    """Offline training (Fig. 9): the reward per step and, where logged, the largest voltage
    deviation ``max(|v_max - 1|, |v_min - 1|)``, as daily moving averages over the seeds'
    ``[S, T]`` logs (line: the seeds' mean, band: their range)."""
    fig = Figure(figsize=(8, 5.5), constrained_layout=True)
    axes = fig.subplots(2, 1, sharex=True)
    panels = [("reward", "reward per step")]
    if "info/v_max" in logs and "info/v_min" in logs:
        dev = np.maximum(np.abs(logs["info/v_max"] - 1.0), np.abs(logs["info/v_min"] - 1.0))
        logs = {**logs, "max |v - 1| (pu)": dev}
        panels.append(("max |v - 1| (pu)", "max voltage deviation (pu)"))
    for ax, (name, label) in zip(axes, panels, strict=False):
        y = _smooth(np.asarray(logs[name], float), 48)
        mean, lo, hi = y.mean(0), y.min(0), y.max(0)
        x = np.arange(mean.size) + 48 // 2
        ax.plot(x, mean, lw=1.2)
        ax.fill_between(x, lo, hi, alpha=0.25, lw=0)
        ax.set_ylabel(label)
    axes[-1].set_xlabel("training sample (daily moving average; band: seeds' range)")
    fig.suptitle(f"{title}: offline training ({logs['reward'].shape[0]} seeds)")
    return _save(fig, path, dpi=120)


def _deviation(logs: dict) -> np.ndarray | None:
    if "info/v_max" not in logs or "info/v_min" not in logs:
        return None
    return np.maximum(np.abs(logs["info/v_max"] - 1.0), np.abs(logs["info/v_min"] - 1.0))


def plot_training_methods(path: str | Path, logs: dict, *, title: str) -> Path:
    """Offline training of several learners (the paper's Figs. 9, 12 and 13): reward per step
    and largest voltage deviation, daily moving averages of each learner's ``[S, T]`` logs
    (``logs`` maps a learner's name to them; line: the seeds' mean, band: their range)."""
    fig = Figure(figsize=(8, 6), constrained_layout=True)
    axes = fig.subplots(2, 1, sharex=True)
    for name, log in logs.items():
        for ax, y in zip(axes, (log["reward"], _deviation(log)), strict=True):
            if y is None:
                continue
            y = _smooth(np.asarray(y, float), 48)
            x = np.arange(y.shape[1]) + 48 // 2
            (line,) = ax.plot(x, y.mean(0), lw=1.1, label=name)
            ax.fill_between(x, y.min(0), y.max(0), alpha=0.15, lw=0, color=line.get_color())
    axes[0].set_ylabel("reward per step")
    axes[1].set_ylabel("max voltage deviation (pu)")
    axes[0].legend(fontsize=8, ncol=3)
    axes[-1].set_xlabel("training sample (daily moving average; band: seeds' range)")
    fig.suptitle(f"{title}: offline training")
    return _save(fig, path, dpi=120)


def plot_voltage_extremes(path: str | Path, steps: dict, *, title: str, v_min, v_max,
                          days: int = 7) -> Path:  # fmt: skip
    """Voltage in online testing (Fig. 10), one panel per method: the lowest and highest
    monitored voltage of each half-hour of the first ``days`` days of the sweep (seed 0 of
    ``steps``, a method's ``steps.csv`` frame with ``seed``, ``row``, ``v_min``, ``v_max``),
    the limits dashed."""
    n = len(steps)
    fig = Figure(figsize=(8, 1.6 * n + 0.8), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True, sharey=True))
    for ax, (name, frame) in zip(axes, steps.items(), strict=True):
        f = frame[frame["seed"] == frame["seed"].min()].sort_values("row")
        f = f[f["row"] < f["row"].min() + days * 48]
        hours = (f["row"].to_numpy() - f["row"].min()) / 2
        ax.fill_between(hours, f["v_min"], f["v_max"], step="post", alpha=0.4, lw=0)
        for lim in (v_min, v_max):
            ax.axhline(float(lim), color="k", ls="--", lw=0.8)
        ax.set_ylabel(name, fontsize=8)
    axes[-1].set_xlabel("hour of the test sweep (band: lowest to highest monitored voltage, pu)")
    fig.suptitle(f"{title}: voltages in online testing")
    return _save(fig, path, dpi=120)


def plot_actions(path: str | Path, record: dict, *, title: str) -> Path:
    """One day of control actions (Fig. 11): taps, capacitor states, inverter Q fractions of a
    sweep record (``taps[T, R]``, ``caps[T, C]``, ``q[T, G]``)."""
    day = min(48, len(record["reward"]))
    hours = np.arange(day) / 2
    fig = Figure(figsize=(8, 6), constrained_layout=True)
    axes = fig.subplots(3, 1, sharex=True)
    for key, ax, label in (
        ("taps", axes[0], "regulator tap"),
        ("caps", axes[1], "capacitor on"),
        ("q", axes[2], "inverter Q (fraction)"),
    ):
        values = np.asarray(record[key])[:day]
        for j in range(values.shape[1]):
            ax.step(hours, values[:, j], where="post", label=f"{key} {j}")
        ax.set_ylabel(label)
        if values.shape[1] > 1:
            ax.legend(fontsize=7, ncol=4)
    axes[-1].set_xlabel("hour of the first day of the split")
    fig.suptitle(f"{title}: control actions over one day")
    return _save(fig, path, dpi=120)


def plot_voltage_profile(
    path: str | Path, record: dict, monitored, *, title: str, v_min, v_max
) -> Path:
    """Voltage profile (Fig. 10): each monitored phase's range and mean over a sweep record's
    ``vpu[T, N]``, with the limits (pu) dashed."""
    v = np.asarray(record["vpu"])[:, np.asarray(monitored, bool)]
    x = np.arange(v.shape[1])
    fig = Figure(figsize=(8, 4), constrained_layout=True)
    ax = fig.subplots()
    ax.fill_between(x, v.min(0), v.max(0), alpha=0.3, lw=0, label="min-max over the steps")
    ax.plot(x, v.mean(0), lw=1.2, label="mean")
    for lim in (v_min, v_max):
        ax.axhline(float(lim), color="k", ls="--", lw=0.8)
    ax.set_xlabel("monitored phase voltage (node order of the case)")
    ax.set_ylabel("voltage (pu)")
    ax.legend(fontsize=8)
    fig.suptitle(f"{title}: voltage profile in online testing")
    return _save(fig, path, dpi=120)


def plot_micp(path: str | Path, records, monitored, *, title: str, v_min, v_max) -> Path:
    """The MICP baseline per half-hour (:class:`jaxvvo.micp.baseline` records): exact loss at
    the actual and at the planned injections and the model's loss, and the monitored voltages'
    range and mean (exact, actual injections) with the limits dotted."""
    hours = [r.time for r in records]
    v = np.stack([r.judgement.vpu[monitored] for r in records])
    fig = Figure(figsize=(8, 6))
    a, b = fig.subplots(2, 1, sharex=True)
    a.plot(hours, [r.judgement.loss_kw for r in records], label="exact, actual injections")
    a.plot(hours, [r.planned.loss_kw for r in records], ":", label="exact, planned injections")
    a.plot(hours, [r.planned.model_loss_kw for r in records], "--", label="DistFlow model")
    a.set_ylabel("loss (kW)")
    a.legend()
    b.fill_between(hours, v.min(axis=1), v.max(axis=1), alpha=0.3, label="min-max")
    b.plot(hours, v.mean(axis=1), label="mean")
    for lim in (v_min, v_max):
        b.axhline(lim, color="k", lw=0.8, ls=":")
    b.set_xlabel("hour of the series")
    b.set_ylabel("voltage (pu)")
    b.legend()
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, dpi=120)
