"""EnbPI on whole series: features, fit on a leading part, LOO intervals there, online after.

:func:`enbpi_series` is what the data pipeline and the CLI call: given series ``y`` [..., n]
(leading axes: many series sharing one time axis) it returns, for every time ``t``, the
forecast of ``y[t], ..., y[t + H - 1]`` issued just before ``t`` and its EnbPI interval:

* ``t < max_lag``: no forecast (phase 0, NaN);
* fitting part (targets before ``n_fit``): the LOO prediction and the LOO interval (phase 1),
  see :class:`conformal.EnbPI`'s ``loo_intervals``; rows no model left out are centred on the
  ensemble prediction instead;
* the rest: the online intervals (phase 2), the window updated every ``s`` steps.

Series are processed ``chunk`` at a time (the lag features of one series at 30 minutes for a
year are 7 MB in float64), each chunk one jitted, vmapped fit and one vmapped ``lax.scan``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from conformal.bootstrap import block_counts
from conformal.config import EnbPIConfig
from conformal.enbpi import make_enbpi
from conformal.features import FeatureSpec, lag_features
from conformal.regressors import Regressor, ridge

__all__ = ["SeriesIntervals", "SeriesModel", "enbpi_series"]

PHASE_NONE, PHASE_LOO, PHASE_ONLINE = 0, 1, 2


@dataclass(frozen=True)
class SeriesModel:
    """Everything that defines the intervals of a series (static).

    Attributes:
      features: lagged features and horizon.
      enbpi: EnbPI settings; its ``steps_per_day`` must be the features'.
      regressor: base model (default ridge, ``l2 = 1``).
      clip: ``(low, high)`` physical limits applied to centres and bounds (``None``: none),
        e.g. ``(0, None)`` for a load, ``(0, 1)`` for per-unit PV. Clipping to limits the
        truth respects never loses coverage.
      normalize: run EnbPI on ``y / mean|y|`` (mean over the fitting part) and scale the
        results back, so the ridge penalty means the same whatever the unit (kW, MW, per
        unit); the intervals are otherwise unchanged by the scale.
    """

    features: FeatureSpec = field(default_factory=FeatureSpec)
    enbpi: EnbPIConfig = field(default_factory=EnbPIConfig)
    regressor: Regressor = field(default_factory=ridge)
    clip: tuple[float | None, float | None] = (None, None)
    normalize: bool = True

    def __post_init__(self):
        if self.enbpi.steps_per_day != self.features.steps_per_day:
            raise ValueError(
                f"steps_per_day differs: features {self.features.steps_per_day}, "
                f"EnbPI {self.enbpi.steps_per_day}"
            )

    @property
    def key(self) -> str:
        """A stable text identity (for caches and reports)."""
        return (
            f"{self.features}|{self.enbpi}|{self.regressor.name}|clip={self.clip}"
            f"|normalize={self.normalize}"
        )


class SeriesIntervals(NamedTuple):
    """Forecasts and intervals aligned with the series.

    Attributes:
      center, lower, upper: [..., n, H]; ``[t, h]`` is about ``y[t + h]``, issued before ``t``.
      phase: [n] int8, 0 no forecast, 1 fitting part (LOO), 2 online part.
      n_fit: samples of the fitting part (targets ``< n_fit`` are fitted on).
    """

    center: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    phase: np.ndarray
    n_fit: int


class _FitKey(NamedTuple):
    """What the fit depends on (static), so models differing only in their windows share
    one compiled fit."""

    features: FeatureSpec
    regressor: Regressor
    n_models: int
    block_length: int
    score: str

    def enbpi(self):
        # The fit reads only these three fields of the configuration; the rest stay at their
        # defaults so that the key, not the windows, decides what is compiled.
        config = EnbPIConfig(
            n_models=self.n_models, block_length=self.block_length, score=self.score
        )
        return make_enbpi(config, self.regressor)


@partial(jax.jit, static_argnums=(0, 4))
def _fit_chunk(fk: _FitKey, keys, y, sow, n_rows_fit):
    ensemble = fk.enbpi()

    def one(key, ys):
        X, Y = lag_features(fk.features, ys, sow)
        k_boot, k_fit = jax.random.split(key)
        per_block = block_counts(
            k_boot, n_rows_fit, n_models=fk.n_models, block_length=fk.block_length
        )
        fitted = ensemble.fit_blocks(k_fit, X[:n_rows_fit], Y[:n_rows_fit], per_block)
        centers = ensemble.predict(fitted, X)
        return fitted, centers, Y[:, 0]

    return jax.vmap(one)(keys, y)


@partial(jax.jit, static_argnums=(0, 1))
def _online_chunk(cfg: EnbPIConfig, regressor: Regressor, state, centers, ys, slots):
    run = make_enbpi(cfg, regressor).run
    return jax.vmap(run, in_axes=(0, 0, 0, None))(state, centers, ys, slots)


def _check_lengths(model: SeriesModel, n: int, n_fit: int) -> int:
    spec, cfg = model.features, model.enbpi
    window_length = make_enbpi(cfg, model.regressor).window_length
    rows = n_fit - spec.max_lag - spec.horizon + 1
    need = max(cfg.block_length, 2)
    if rows < need:
        raise ValueError(
            f"the fitting part ({n_fit} samples) leaves {rows} training rows after "
            f"{spec.max_lag} lags and horizon {spec.horizon}; need at least {need}"
        )
    per_slot = rows // cfg.n_slots
    if window_length(rows) < cfg.min_window or per_slot < cfg.min_window:
        raise ValueError(
            f"a residual window of {window_length(rows)} scores "
            f"({per_slot} training rows per slot) cannot give a finite {1 - cfg.alpha:.3g} "
            f"interval: alpha={cfg.alpha} needs at least {cfg.min_window} scores per window"
        )
    if n_fit >= n:
        raise ValueError(f"nothing left after the fitting part: n_fit={n_fit} >= n={n}")
    return rows


def _series_keys(key, count: int):
    """One key per series: split a single key, or check and flatten given per-series keys."""
    key = jnp.asarray(key)
    typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    if key.ndim == (0 if typed else 1):
        return jax.random.split(key, count)
    keys = key.reshape(-1) if typed else key.reshape(-1, key.shape[-1])
    if keys.shape[0] != count:
        raise ValueError(f"got {keys.shape[0]} keys for {count} series")
    return keys


def enbpi_series(
    y,
    step_of_week,
    n_fit: int,
    key,
    model: SeriesModel | None = None,
    *,
    chunk: int = 8,
    progress: bool = False,
) -> SeriesIntervals:
    """EnbPI forecasts and intervals of one or many series (host driver).

    Args:
      y: [..., n] series on one regular time axis (no NaN).
      step_of_week: [n] int index of each sample within its week (its value modulo
        ``steps_per_day`` is the time-of-day slot).
      n_fit: samples of the fitting part (the first ``n_fit``).
      key: PRNG key (split per series), or one key per series (shape ``y.shape[:-1]``).
      model: the model; default :class:`SeriesModel`.
      chunk: series fitted at once.
      progress: show a tqdm bar over chunks.
    """
    model = SeriesModel() if model is None else model
    spec, cfg = model.features, model.enbpi
    ensemble = make_enbpi(cfg, model.regressor)
    y = np.asarray(y)
    batch, n = y.shape[:-1], y.shape[-1]
    flat = y.reshape(-1, n)
    if not np.all(np.isfinite(flat)):
        raise ValueError("series contain NaN or infinite values; clean or repair them first")
    sow = np.asarray(step_of_week, dtype=np.int64)
    if sow.shape != (n,):
        raise ValueError(f"step_of_week must be [n={n}], got {sow.shape}")
    rows_fit = _check_lengths(model, n, n_fit)
    scale = np.ones((flat.shape[0], 1))
    if model.normalize:
        m = np.mean(np.abs(flat[:, :n_fit]), axis=1, keepdims=True)
        scale = np.where(m > 0, m, 1.0)
    flat = flat / scale
    rows = n - spec.max_lag - spec.horizon + 1
    t_rows = spec.max_lag + np.arange(rows)
    phase_rows = sow[t_rows] % spec.steps_per_day
    length = ensemble.window_length(rows_fit)

    keys = _series_keys(key, flat.shape[0])
    fit_key = _FitKey(spec, model.regressor, cfg.n_models, cfg.block_length, cfg.score)
    h = spec.horizon
    center = np.full((flat.shape[0], n, h), np.nan)
    lower, upper = center.copy(), center.copy()
    chunk = max(1, int(chunk))
    starts = range(0, flat.shape[0], chunk)
    if progress:
        starts = tqdm(starts, desc="EnbPI", unit="chunk")
    # Chunks hold a power of two of series (a short one padded with copies of its last
    # series), so runs over different numbers of series share compiled shapes.
    width = 1 << (min(chunk, flat.shape[0]) - 1).bit_length()
    for a in starts:
        b = min(a + chunk, flat.shape[0])
        idx = np.minimum(np.arange(a, a + width), b - 1)
        fitted, centers, first = _fit_chunk(
            fit_key, keys[idx], jnp.asarray(flat[idx]), jnp.asarray(sow), rows_fit
        )
        keep = b - a
        fitted = jax.tree.map(np.asarray, fitted)
        centers = np.asarray(centers)
        loo_c = np.where(np.isnan(fitted.loo), centers[:, :rows_fit], fitted.loo)
        lo_fit, hi_fit = ensemble.loo_intervals(
            fitted, phase_rows[:rows_fit], centers=loo_c, length=length
        )
        state = ensemble.init(fitted, phase_rows[:rows_fit], length=length)
        _, (lo_on, hi_on) = _online_chunk(
            cfg,
            model.regressor,
            jax.tree.map(jnp.asarray, state),
            jnp.asarray(centers[:, rows_fit:]),
            jnp.asarray(np.asarray(first)[:, rows_fit:]),
            jnp.asarray(phase_rows[rows_fit:]),
        )
        center[a:b, t_rows] = np.concatenate([loo_c, centers[:, rows_fit:]], axis=1)[:keep]
        lower[a:b, t_rows] = np.concatenate([np.asarray(lo_fit), np.asarray(lo_on)], 1)[:keep]
        upper[a:b, t_rows] = np.concatenate([np.asarray(hi_fit), np.asarray(hi_on)], 1)[:keep]

    center, lower, upper = (v * scale[:, :, None] for v in (center, lower, upper))
    low, high = model.clip
    if low is not None or high is not None:
        center, lower, upper = (np.clip(v, low, high) for v in (center, lower, upper))
    phase = np.zeros(n, dtype=np.int8)
    phase[t_rows[:rows_fit]] = PHASE_LOO
    phase[t_rows[rows_fit:]] = PHASE_ONLINE
    shape = (*batch, n, h)
    return SeriesIntervals(
        center=center.reshape(shape),
        lower=lower.reshape(shape),
        upper=upper.reshape(shape),
        phase=phase,
        n_fit=int(n_fit),
    )
