"""Evaluation metrics of a VVO policy over test steps, as the paper's Tables III-V report them.

Shared by the MICP baseline and the agents' evaluation, so that every row of a results table is
computed the same way:

* power loss: mean and standard deviation over the steps, in MW (:func:`loss_stats`);
* voltage violation ratio, Eq. (22): phase voltages outside ``[v_min, v_max]`` over all
  steps, divided by ``steps x monitored phases``, in percent (:func:`vvr`, or
  :func:`vvr_from_counts` of per-step counts); strict inequalities, so a voltage exactly at a
  limit is not a violation;
* minimum, maximum and mean voltage over the monitored phases and all steps (:func:`voltage_stats`);
* seconds per step (:func:`summarize`).

Voltages are ``vpu[T, N]`` per-unit magnitudes with a boolean ``monitored[N]`` mask (for
OpenDSS results, :attr:`jaxvvo.grid.opendss.OpenDSSCase.monitored`). A non-finite voltage (a power
flow that did not converge) is an error, never silently counted. :func:`write_table` prints the
rows as an aligned table and writes them as CSV.

:func:`violation_counts` is the one violation counter of the project: written with array
operators and methods only, it counts numpy arrays as well as JAX arrays inside ``jit`` and
``vmap`` (the environment's reward, :mod:`jaxvvo.env.reward`, counts with it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = [
    "MetricsRow",
    "format_table",
    "loss_stats",
    "summarize",
    "violation_counts",
    "voltage_stats",
    "vvr",
    "vvr_from_counts",
    "write_table",
]


def _checked(vpu, monitored) -> tuple[np.ndarray, np.ndarray]:
    """``(vpu[T, N], monitored[N])`` as numpy, the monitored voltages checked finite."""
    v = np.atleast_2d(np.asarray(vpu, dtype=float))
    mask = np.asarray(monitored, dtype=bool)
    if mask.shape != (v.shape[-1],):
        raise ValueError(f"monitored has shape {mask.shape}, expected ({v.shape[-1]},)")
    if not mask.any():
        raise ValueError("no monitored phase voltages")
    bad = np.flatnonzero(~np.isfinite(v[:, mask]).all(axis=1))
    if bad.size:
        raise ValueError(
            f"non-finite voltages at steps {bad[:10].tolist()} (did the power flow converge?)"
        )
    return v, mask


def _voltages(vpu, monitored) -> np.ndarray:
    v, mask = _checked(vpu, monitored)
    return v[:, mask]


def loss_stats(loss_kw, *, ddof: int = 0) -> tuple[float, float]:
    """(mean, standard deviation) of per-step losses ``loss_kw[T]`` (kW), in MW.

    ``ddof=0`` is the population standard deviation over the test steps.
    """
    loss = np.asarray(loss_kw, dtype=float).ravel() / 1000.0
    if loss.size == 0 or not np.isfinite(loss).all():
        raise ValueError("losses must be a non-empty array of finite numbers")
    std = float(np.std(loss, ddof=ddof)) if loss.size > ddof else float("nan")
    return float(np.mean(loss)), std


def violation_counts(vpu, monitored, *, v_min=0.95, v_max=1.05):
    """Monitored phase voltages strictly outside ``[v_min, v_max]``, per step.

    Args:
      vpu: ``[..., N]`` voltage magnitudes (pu): a numpy array, or a JAX array (also traced,
        inside ``jit``/``vmap``).
      monitored: ``[N]`` bool array, the phases that count (numpy or JAX).
      v_min, v_max: limits (pu), numbers or scalar arrays.

    Returns:
      ``[...]`` integer counts, of ``vpu``'s array kind. Nothing is checked here (it runs
      traced): a NaN voltage compares false and is not counted, so a caller with failed solves
      decides what they count (:func:`vvr` raises; the environment counts every monitored phase).
    """
    outside = (vpu < v_min) | (vpu > v_max)
    if outside.ndim > 1:  # explicit broadcast: JAX may be set to refuse implicit rank promotion
        monitored = monitored.reshape((1,) * (outside.ndim - 1) + outside.shape[-1:])
    return (outside & monitored).sum(axis=-1)


def vvr_from_counts(counts, n_monitored: int) -> float:
    """Voltage violation ratio, Eq. (22), in percent, of per-step violation counts ``[T]``:
    ``100 sum(counts) / (T n_monitored)``."""
    return 100.0 * float(np.sum(counts)) / (np.size(counts) * n_monitored)


def vvr(vpu, monitored, *, v_min: float = 0.95, v_max: float = 1.05) -> float:
    """Voltage violation ratio, Eq. (22), in percent: violations / (steps x monitored phases)."""
    v, mask = _checked(vpu, monitored)
    counts = violation_counts(v, mask, v_min=v_min, v_max=v_max)
    return vvr_from_counts(counts, int(mask.sum()))


def voltage_stats(vpu, monitored) -> tuple[float, float, float]:
    """(min, max, mean) of the monitored phase voltages over all steps (pu)."""
    sel = _voltages(vpu, monitored)
    return float(sel.min()), float(sel.max()), float(sel.mean())


@dataclass(frozen=True)
class MetricsRow:
    """One algorithm's results on one case (a row of Tables III-V plus run time).

    ``extra`` holds method-specific columns (e.g. the MICP's gap), kept in order.
    """

    name: str
    steps: int
    loss_mean_mw: float
    loss_std_mw: float
    vvr_pct: float
    v_min_pu: float
    v_max_pu: float
    v_mean_pu: float
    seconds_per_step: float
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = asdict(self)
        extra = d.pop("extra")
        return {**d, **extra}


def summarize(
    name: str,
    loss_kw,
    vpu,
    monitored,
    seconds,
    *,
    v_min: float = 0.95,
    v_max: float = 1.05,
    **extra,
) -> MetricsRow:
    """The metrics row of ``T`` steps.

    Args:
      name: the algorithm's label.
      loss_kw: [T] exact losses (kW).
      vpu: [T, N] exact voltage magnitudes (pu).
      monitored: [N] phases that count.
      seconds: [T] wall time per step (s), or one total for all steps.
      v_min, v_max: limits (pu).
      extra: further columns.
    """
    loss = np.asarray(loss_kw, dtype=float).ravel()
    v = np.atleast_2d(np.asarray(vpu, dtype=float))
    if v.shape[0] != loss.size:
        raise ValueError(f"{loss.size} losses but {v.shape[0]} voltage rows")
    secs = np.asarray(seconds, dtype=float).ravel()
    per_step = float(secs.sum() / loss.size) if secs.size in (1, loss.size) else float("nan")
    if secs.size not in (1, loss.size):
        raise ValueError(f"seconds has {secs.size} entries for {loss.size} steps")
    mean, std = loss_stats(loss)
    vmin, vmax, vmean = voltage_stats(v, monitored)
    return MetricsRow(
        name=name,
        steps=int(loss.size),
        loss_mean_mw=mean,
        loss_std_mw=std,
        vvr_pct=vvr(v, monitored, v_min=v_min, v_max=v_max),
        v_min_pu=vmin,
        v_max_pu=vmax,
        v_mean_pu=vmean,
        seconds_per_step=per_step,
        extra=dict(extra),
    )


def _fmt(value) -> str:
    if isinstance(value, float | np.floating):
        if not np.isfinite(value):
            return str(value)
        a = abs(float(value))
        return f"{value:.4g}" if a == 0 or 1e-3 <= a < 1e5 else f"{value:.3e}"
    return str(value)


def format_table(rows: Sequence[MetricsRow]) -> str:
    """Rows as an aligned text table (columns: the union of the rows' fields, in order)."""
    dicts = [r.as_dict() for r in rows]
    cols: list[str] = []
    for d in dicts:
        cols += [k for k in d if k not in cols]
    cells = [[_fmt(d.get(c, "")) for c in cols] for d in dicts]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]

    def line(vals):
        return "  ".join(v.rjust(w) for v, w in zip(vals, widths, strict=True))

    return "\n".join([line(cols), line(["-" * w for w in widths]), *(line(r) for r in cells)])


def write_table(rows: Sequence[MetricsRow], path: str | Path | None = None) -> str:
    """Format ``rows`` (returned) and, with ``path``, write them as CSV (full precision)."""
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        pd.DataFrame([r.as_dict() for r in rows]).to_csv(path, index=False)
    return format_table(rows)
