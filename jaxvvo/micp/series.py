"""Where the MICP baseline's half-hours come from: :func:`half_hour_series`, one function.

``source="profiles"`` (the default) is the project's data: :func:`jaxvvo.data.build_case_series`
of the case (SimBench 2016 profiles mapped onto its loads and PV units, EnbPI forecasts), so
``--split test`` runs the same online-test half-hours the agents are evaluated on, planning on
the forecasts (``*_hat``) and judged on what then happens (the actual values).

``source="synthetic"`` is a small deterministic stand-in for quick checks, ``days`` days of 48
half-hours:

* every load is its snapshot kW and kvar times one daily shape
  ``m(h) = 0.45 + 0.20 g(h; 8, 1.5) + 0.10 g(h; 13, 2.5) + 0.40 g(h; 19.5, 2)`` (``g`` a
  Gaussian bump with centre and width in hours) normalised to a daily peak of 1, times a day
  factor from :data:`LOAD_DAY_FACTORS` (weekday/weekend pattern);
* every PV unit gives ``kw_rated * sin(pi (h - 6) / 12)^1.5`` between 6:00 and 18:00 times a
  day's clear-sky fraction from :data:`PV_DAY_FACTORS`;
* forecasts equal actuals (no uncertainty: the MICP plans on what then happens);
* splits: no history, ``train`` the first 70 % of the half-hours, ``test`` the rest.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["LOAD_DAY_FACTORS", "PV_DAY_FACTORS", "HalfHourSeries", "half_hour_series"]

#: Daily load level, cycling over the days of the synthetic series.
LOAD_DAY_FACTORS = (1.00, 0.96, 1.03, 0.98, 1.05, 0.90, 0.86)
#: Daily PV clear-sky fraction, cycling over the days.
PV_DAY_FACTORS = (1.00, 0.85, 0.60, 0.95, 0.75, 1.00, 0.40)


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


def _bump(h, centre, width):
    return np.exp(-0.5 * ((h - centre) / width) ** 2)


def load_shape(hours: np.ndarray) -> np.ndarray:
    """Daily load multiplier at ``hours`` (0-24), peak 1."""

    def raw(h):
        return 0.45 + 0.20 * _bump(h, 8, 1.5) + 0.10 * _bump(h, 13, 2.5) + 0.40 * _bump(h, 19.5, 2)

    return raw(np.asarray(hours, dtype=float)) / raw(np.arange(48) / 2 + 0.25).max()


def pv_shape(hours: np.ndarray) -> np.ndarray:
    """Clear-sky PV output per unit of rating at ``hours`` (0-24)."""
    h = np.asarray(hours, dtype=float)
    return np.where((h > 6) & (h < 18), np.clip(np.sin(np.pi * (h - 6) / 12), 0, 1) ** 1.5, 0.0)


def half_hour_series(engine, *, source: str = "profiles", days: int = 7) -> HalfHourSeries:
    """The half-hour series of a compiled case (see the module docstring).

    Args:
      engine: an :class:`~jaxvvo.opendss.OpenDSSCase` (its snapshot loads and PV ratings).
      source: ``"profiles"`` (the project's data, :mod:`jaxvvo.data`) or ``"synthetic"``.
      days: length of the synthetic series.
    """
    if source == "profiles":
        return _from_case_series(engine)
    if source != "synthetic":
        raise ValueError(f"time-series source {source!r} is unknown; use 'profiles' or 'synthetic'")
    if days < 1:
        raise ValueError(f"days must be >= 1, not {days}")
    t = np.arange(48 * days) / 2.0
    hour = t % 24 + 0.25
    day = (t // 24).astype(int)
    lf = np.asarray(LOAD_DAY_FACTORS)[day % len(LOAD_DAY_FACTORS)] * load_shape(hour)
    pf = np.asarray(PV_DAY_FACTORS)[day % len(PV_DAY_FACTORS)] * pv_shape(hour)
    rated = np.array([pv.kw_rated for pv in engine.case.pvs])
    load_kw = lf[:, None] * engine.load_kw0[None, :]
    load_kvar = lf[:, None] * engine.load_kvar0[None, :]
    pv_kw = pf[:, None] * rated[None, :]
    n_train = round(0.7 * len(t))
    return HalfHourSeries(
        time=t,
        load_kw=load_kw,
        load_kvar=load_kvar,
        pv_kw=pv_kw,
        load_kw_hat=load_kw.copy(),
        load_kvar_hat=load_kvar.copy(),
        pv_kw_hat=pv_kw.copy(),
        splits={"history": range(0), "train": range(0, n_train), "test": range(n_train, len(t))},
        source=(
            f"synthetic: snapshot loads x daily shape, PV sine^1.5 6-18 h, {days} days, "
            "forecast = actual"
        ),
    )


def _from_case_series(engine) -> HalfHourSeries:
    from jaxvvo.data import build_case_series

    cs = build_case_series(engine)
    t0 = cs.time[0]
    hours = (cs.time - t0) / np.timedelta64(1, "h")
    splits = {name: range(*getattr(cs.split, name)) for name in ("history", "train", "test")}
    return HalfHourSeries(
        time=np.asarray(hours, dtype=float),
        load_kw=np.asarray(cs.load_kw),
        load_kvar=np.asarray(cs.load_kvar),
        pv_kw=np.asarray(cs.pv_kw),
        load_kw_hat=np.asarray(cs.load_kw_hat),
        load_kvar_hat=np.asarray(cs.load_kvar_hat),
        pv_kw_hat=np.asarray(cs.pv_kw_hat),
        splits=splits,
        source=f"jaxvvo.data profiles from {np.datetime_as_string(t0, unit='m')} UTC, "
        "EnbPI forecasts (plan on the forecast, judged on the actual)",
    )
