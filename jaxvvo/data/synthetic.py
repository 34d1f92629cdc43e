"""A small synthetic :class:`~jaxvvo.data.CaseSeries`, for tests, benchmarks and quick checks
(``jaxvvo micp --series synthetic``) that must not depend on the SimBench download or the EnbPI
fits.

:func:`synthetic_series` gives ``days`` days of half-hours starting on Monday 2016-01-04, one
series per load and per PV unit:

* every load is its snapshot kW and kvar times one daily shape
  ``0.55 + 0.35 exp(-((h - 19) / 3)^2) + 0.2 exp(-((h - 8) / 2)^2)`` (evening peak about 0.9
  of the snapshot) times its own noise ``U(0.85, 1.15)`` per half-hour;
* every PV unit gives ``kw_rated sin(pi (h - 6) / 12)`` between 6 and 18 h times ``U(0.6, 1)``;
* forecasts are the actual series times ``U(0.95, 1.05)`` (independent draws per load and per
  PV unit; a load's kW and kvar share theirs, at constant power factor), with bounds at -10 %
  and +10 % of the forecast;
* split: two days of history, then 70 % of the rest for training, the remainder for test.

Deterministic for a given ``seed``.
"""

from __future__ import annotations

import numpy as np

from jaxvvo.data.case_series import CaseSeries, Split

__all__ = ["synthetic_series"]

_START = "2016-01-04T00:00:00"  # a Monday
_STEP_MINUTES = 30


def _daily_shape(hour: np.ndarray) -> np.ndarray:
    return 0.55 + 0.35 * np.exp(-(((hour - 19) / 3) ** 2)) + 0.2 * np.exp(-(((hour - 8) / 2) ** 2))


def _sun(hour: np.ndarray) -> np.ndarray:
    return np.clip(np.sin(np.pi * (hour - 6) / 12), 0, None)


def _split(n_steps: int) -> Split:
    n_history = 2 * 48
    train_end = n_history + int(0.7 * (n_steps - n_history))
    return Split(history=(0, n_history), train=(n_history, train_end), test=(train_end, n_steps))


def synthetic_series(engine, days: int = 10, seed: int = 0) -> CaseSeries:
    """The synthetic series of a compiled case (see the module docstring).

    Args:
      engine: an :class:`~jaxvvo.grid.opendss.OpenDSSCase` (its snapshot loads and PV ratings).
      days: number of days (at least 3: two of history, then training and test).
      seed: seed of the noise.
    """
    if days < 3:
        raise ValueError(f"days must be >= 3 (two days of history, train, test), not {days}")
    rng = np.random.default_rng(seed)
    n_steps = days * 48
    hour = (np.arange(n_steps) % 48) / 2
    n_loads = len(engine.loads)
    rated = np.array([pv.kw_rated for pv in engine.case.pvs], dtype=float)
    load = _daily_shape(hour)[:, None] * rng.uniform(0.85, 1.15, (n_steps, n_loads))
    pv = _sun(hour)[:, None] * rng.uniform(0.6, 1.0, (n_steps, rated.shape[0]))
    load_hat = load * rng.uniform(0.95, 1.05, load.shape)
    pv_hat = pv * rng.uniform(0.95, 1.05, pv.shape)
    return CaseSeries(
        profile=load,
        profile_hat=load_hat,
        profile_lo=0.9 * load_hat,
        profile_hi=1.1 * load_hat,
        load_profile=np.arange(n_loads, dtype=np.int32),
        load_kw_base=np.asarray(engine.load_kw0, dtype=float),
        load_kvar_base=np.asarray(engine.load_kvar0, dtype=float),
        pv=pv,
        pv_hat=pv_hat,
        pv_lo=0.9 * pv_hat,
        pv_hi=1.1 * pv_hat,
        pv_profile=np.arange(rated.shape[0], dtype=np.int32),
        pv_kw_rated=rated,
        split=_split(n_steps),
        time0=_START,
        step_minutes=_STEP_MINUTES,
        load_names=tuple(engine.loads),
        load_buses=tuple(engine.load_buses),
        pv_names=tuple(engine.pvs),
        profile_names=tuple(engine.loads),
        pv_profile_names=tuple(engine.pvs),
        source=f"jaxvvo.data.synthetic_series, {days} days (snapshot x daily shape, 5 % noise)",
        models=("synthetic", "synthetic"),
    )
