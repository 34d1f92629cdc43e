"""Where the MICP baseline's half-hours come from: :func:`half_hour_series`, one function.

``source="profiles"`` (the default) is the project's data: :func:`jaxvvo.data.build_case_series`
of the case (SimBench 2016 profiles mapped onto its loads and PV units, EnbPI forecasts), so
``--split test`` runs the same online-test half-hours the agents are evaluated on, planning on
the forecasts (``*_hat``) and judged on what then happens (the actual values).

``source="synthetic"`` is :func:`jaxvvo.data.synthetic_series` (the project's synthetic series
for tests and quick checks: snapshot loads times a daily shape and noise, PV a sine bell, 5 %
forecast noise), ``days`` days long.

Either way the result is a :class:`HalfHourSeries`: the arrays the MICP reads, the time in
hours since the series starts, the splits as ``range`` objects and a line naming the source.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["HalfHourSeries", "half_hour_series"]


class HalfHourSeries(NamedTuple):
    """Half-hourly injections of a case (the fields the MICP needs of ``jaxvvo.data``'s
    ``CaseSeries``).

    Attributes:
      time: [T] hours since the start of the series (half-hour starts).
      load_kw, load_kvar: [T, L] actual loads; load_kw_hat, load_kvar_hat: their forecasts.
      pv_kw: [T, G] actual PV output; pv_kw_hat: its forecast.
      splits: ``{"history", "train", "test"}`` -> ``range`` of step indices.
      source: one line saying where the series comes from.
    """

    time: np.ndarray
    load_kw: np.ndarray
    load_kvar: np.ndarray
    pv_kw: np.ndarray
    load_kw_hat: np.ndarray
    load_kvar_hat: np.ndarray
    pv_kw_hat: np.ndarray
    splits: dict
    source: str


def half_hour_series(engine, *, source: str = "profiles", days: int = 10) -> HalfHourSeries:
    """The half-hour series of a compiled case (see the module docstring).

    Args:
      engine: an :class:`~jaxvvo.grid.opendss.OpenDSSCase`.
      source: ``"profiles"`` (the project's data, :mod:`jaxvvo.data`) or ``"synthetic"``.
      days: length of the synthetic series.
    """
    if source == "profiles":
        from jaxvvo.data import build_case_series

        cs = build_case_series(engine)
        splits = {name: getattr(cs.split, name) for name in ("history", "train", "test")}
        line = (
            f"jaxvvo.data profiles from {np.datetime_as_string(cs.time[0], unit='m')} UTC, "
            "EnbPI forecasts"
        )
    elif source == "synthetic":
        from jaxvvo.data import synthetic_series

        cs = synthetic_series(engine, days=days)
        splits = cs.splits
        line = f"jaxvvo.data.synthetic_series, {days} days (snapshot x daily shape, 5 % noise)"
    else:
        raise ValueError(f"time-series source {source!r} is unknown; use 'profiles' or 'synthetic'")
    time = np.asarray(cs.time)
    return HalfHourSeries(
        time=np.asarray((time - time[0]) / np.timedelta64(1, "h"), dtype=float),
        load_kw=np.asarray(cs.load_kw),
        load_kvar=np.asarray(cs.load_kvar),
        pv_kw=np.asarray(cs.pv_kw),
        load_kw_hat=np.asarray(cs.load_kw_hat),
        load_kvar_hat=np.asarray(cs.load_kvar_hat),
        pv_kw_hat=np.asarray(cs.pv_kw_hat),
        splits={name: range(*splits[name]) for name in ("history", "train", "test")},
        source=line,
    )
