"""A small synthetic case series with the :class:`~jaxvvo.data.CaseSeries` array contract, for
tests, benchmarks and quick checks (``jaxvvo micp --series synthetic``) that must not depend on
the SimBench download or the EnbPI fits.

:func:`synthetic_series` gives ``days`` days of half-hours starting on Monday 2016-01-04:

* every load is its snapshot kW and kvar times one daily shape
  ``0.55 + 0.35 exp(-((h - 19) / 3)^2) + 0.2 exp(-((h - 8) / 2)^2)`` (evening peak about 0.9
  of the snapshot) times its own noise ``U(0.85, 1.15)`` per half-hour;
* every PV unit gives ``kw_rated sin(pi (h - 6) / 12)`` between 6 and 18 h times ``U(0.6, 1)``;
* forecasts are the actuals times ``U(0.95, 1.05)`` (independent draws for kW, kvar and PV),
  with bounds at -10 % and +10 % of the forecast;
* splits: two days of history, then 70 % of the rest for training, the remainder for test.

Deterministic for a given ``seed``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["SyntheticSeries", "synthetic_series"]


class SyntheticSeries(NamedTuple):
    """The arrays of the :class:`~jaxvvo.data.CaseSeries` contract, stored plainly.

    Attributes:
      time: [T] ``datetime64`` half-hour starts.
      load_kw, load_kvar: [T, L] actual loads (``engine.loads`` order); pv_kw: [T, G] actual PV.
      load_kw_hat, load_kvar_hat, pv_kw_hat: forecasts; ``*_lo``, ``*_hi``: their bounds.
      splits: ``{"history", "train", "test"}`` -> ``(start, stop)`` step indices.
    """

    time: np.ndarray
    load_kw: np.ndarray
    load_kvar: np.ndarray
    pv_kw: np.ndarray
    load_kw_hat: np.ndarray
    load_kvar_hat: np.ndarray
    pv_kw_hat: np.ndarray
    load_kw_lo: np.ndarray
    load_kvar_lo: np.ndarray
    pv_kw_lo: np.ndarray
    load_kw_hi: np.ndarray
    load_kvar_hi: np.ndarray
    pv_kw_hi: np.ndarray
    splits: dict


def synthetic_series(engine, days: int = 10, seed: int = 0) -> SyntheticSeries:
    """The synthetic series of a compiled case (see the module docstring).

    Args:
      engine: an :class:`~jaxvvo.grid.opendss.OpenDSSCase` (its snapshot loads and PV ratings).
      days: number of days (at least 3: two of history, then training and test).
      seed: seed of the noise.
    """
    if days < 3:
        raise ValueError(f"days must be >= 3 (two days of history, train, test), not {days}")
    rng = np.random.default_rng(seed)
    t = days * 48
    time = np.datetime64("2016-01-04T00:00") + np.arange(t) * np.timedelta64(30, "m")
    hour = (np.arange(t) % 48) / 2
    shape = 0.55 + 0.35 * np.exp(-(((hour - 19) / 3) ** 2)) + 0.2 * np.exp(-(((hour - 8) / 2) ** 2))
    L = len(engine.loads)
    mult = shape[:, None] * rng.uniform(0.85, 1.15, (t, L))
    load_kw = engine.load_kw0 * mult
    load_kvar = engine.load_kvar0 * mult
    sun = np.clip(np.sin(np.pi * (hour - 6) / 12), 0, None)
    rated = np.array([pv.kw_rated for pv in engine.case.pvs], dtype=float)
    pv_kw = rated[None, :] * sun[:, None] * rng.uniform(0.6, 1.0, (t, len(rated)))

    def hat(x):
        return x * rng.uniform(0.95, 1.05, x.shape)

    lkw, lkv, pkw = hat(load_kw), hat(load_kvar), hat(pv_kw)
    n_hist = 2 * 48
    n_train = n_hist + int(0.7 * (t - n_hist))
    return SyntheticSeries(
        time=time,
        load_kw=load_kw,
        load_kvar=load_kvar,
        pv_kw=pv_kw,
        load_kw_hat=lkw,
        load_kvar_hat=lkv,
        pv_kw_hat=pkw,
        load_kw_lo=0.9 * lkw,
        load_kvar_lo=0.9 * lkv,
        pv_kw_lo=0.9 * pkw,
        load_kw_hi=1.1 * lkw,
        load_kvar_hi=1.1 * lkv,
        pv_kw_hi=1.1 * pkw,
        splits={"history": (0, n_hist), "train": (n_hist, n_train), "test": (n_train, t)},
    )
