"""Small synthetic case series with DESIGN.md's CaseSeries fields, for the environment tests."""

from typing import NamedTuple

import numpy as np


class SyntheticSeries(NamedTuple):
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
    """Half-hourly loads (snapshot x a daily shape x noise) and PV (a bell from 6 h to 18 h, up
    to the 500 kW rating), forecasts with 5 % noise and +-10 % bounds; starts on a Monday."""
    rng = np.random.default_rng(seed)
    t = days * 48
    time = np.datetime64("2016-01-04T00:00") + np.arange(t) * np.timedelta64(30, "m")
    hour = (np.arange(t) % 48) / 2
    shape = 0.55 + 0.35 * np.exp(-(((hour - 19) / 3) ** 2)) + 0.2 * np.exp(-(((hour - 8) / 2) ** 2))
    L, G = len(engine.loads), len(engine.pvs)
    mult = shape[:, None] * rng.uniform(0.85, 1.15, (t, L))
    load_kw = engine.load_kw0 * mult
    load_kvar = engine.load_kvar0 * mult
    sun = np.clip(np.sin(np.pi * (hour - 6) / 12), 0, None)
    pv_kw = 500 * sun[:, None] * rng.uniform(0.6, 1.0, (t, G))
    hat = lambda x: x * rng.uniform(0.95, 1.05, x.shape)  # noqa: E731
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
