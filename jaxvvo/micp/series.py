"""Where the MICP baseline's half-hours come from: :func:`half_hour_series`, one function.

``source="profiles"`` (the default) is the project's data: :func:`jaxvvo.data.build_case_series`
of the case (SimBench 2016 profiles mapped onto its loads and PV units, EnbPI forecasts), so
``--split test`` runs the same online-test half-hours the agents are evaluated on, planning on
the forecasts (``*_hat``) and judged on what then happens (the actual values).

``source="synthetic"`` is :func:`jaxvvo.data.synthetic_series` (the project's synthetic series
for tests and quick checks: snapshot loads times a daily shape and noise, PV a sine bell, 5 %
forecast noise), ``days`` days long.

Either way the result is the project's :class:`~jaxvvo.data.CaseSeries` (the MICP reads its
``load_kw``, ``load_kvar``, ``pv_kw``, their ``*_hat``, ``hours`` and ``split``), its
``source`` one line naming where the half-hours come from.
"""

from __future__ import annotations

import numpy as np

from jaxvvo.data import CaseSeries, build_case_series, synthetic_series

__all__ = ["half_hour_series"]


def half_hour_series(engine, *, source: str = "profiles", days: int = 10) -> CaseSeries:
    """The half-hour series of a compiled case (see the module docstring).

    Args:
      engine: an :class:`~jaxvvo.grid.opendss.OpenDSSCase`.
      source: ``"profiles"`` (the project's data, :mod:`jaxvvo.data`) or ``"synthetic"``.
      days: length of the synthetic series.
    """
    if source == "profiles":
        series = build_case_series(engine)
        first = np.datetime_as_string(series.time[0], unit="m")
        return series.replace(source=f"jaxvvo.data profiles from {first} UTC, EnbPI forecasts")
    if source == "synthetic":
        return synthetic_series(engine, days=days)
    raise ValueError(f"time-series source {source!r} is unknown; use 'profiles' or 'synthetic'")
