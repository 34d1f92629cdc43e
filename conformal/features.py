"""Lagged features of a univariate series, for the EnbPI base models.

Row ``j`` of the design matrix forecasts the ``H`` values ``y[t_j], ..., y[t_j + H - 1]`` from
what is known just before ``t_j``: the ``lags`` previous values ``y[t_j - 1], ..., y[t_j -
lags]``, optional seasonal lags ``y[t_j - L]`` (e.g. ``L = 336``, the same half-hour a week
before) and the time of ``t_j`` as ``sin/cos`` of its daily phase (and of its weekly phase, when
given). Rows start at the first ``t`` with every lag available and end where the last horizon
still has a target.

All functions are jittable (``lags`` and friends are static) and unbatched; vmap over series.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["FeatureSpec", "lag_features", "n_features"]


class FeatureSpec(NamedTuple):
    """Which features a row holds (static: it fixes shapes).

    Attributes:
      lags: consecutive lags ``1..lags``.
      seasonal_lags: further single lags (e.g. ``(336,)`` for one week at 30 minutes).
      daily: add ``sin/cos(2 pi slot / steps_per_day)`` of the target time.
      weekly: add ``sin/cos(2 pi (slot of the week) / (7 steps_per_day))``.
      steps_per_day: samples per day (48 at 30 minutes).
      horizon: ``H`` values forecast per row.
    """

    lags: int = 48
    seasonal_lags: tuple[int, ...] = ()
    daily: bool = True
    weekly: bool = False
    steps_per_day: int = 48
    horizon: int = 1

    @property
    def max_lag(self) -> int:
        return max((self.lags, *self.seasonal_lags))


def n_features(spec: FeatureSpec) -> int:
    """Number of columns ``d`` of :func:`lag_features`."""
    return spec.lags + len(spec.seasonal_lags) + 2 * spec.daily + 2 * spec.weekly


@partial(jax.jit, static_argnums=0)
def lag_features(spec: FeatureSpec, y, step_of_week) -> tuple[jax.Array, jax.Array]:
    """Design matrix and targets of a series.

    Args:
      spec: the features.
      y: [n] series.
      step_of_week: [n] int index of each sample within its week (``0 .. 7 steps_per_day - 1``;
        its value modulo ``steps_per_day`` is the time-of-day slot).

    Returns:
      ``X`` [m, d] and ``Y`` [m, H] with ``m = n - max_lag - H + 1``; row ``j`` has target start
      ``t_j = max_lag + j``.
    """
    y = jnp.asarray(y)
    n = y.shape[0]
    m = n - spec.max_lag - spec.horizon + 1
    if m < 1:
        raise ValueError(
            f"series of {n} samples is too short for {spec.max_lag} lags and horizon {spec.horizon}"
        )
    t = spec.max_lag + jnp.arange(m)
    cols = [y[t[:, None] - jnp.arange(1, spec.lags + 1)[None, :]]]
    if spec.seasonal_lags:
        cols.append(y[t[:, None] - jnp.asarray(spec.seasonal_lags)[None, :]])
    sow = jnp.asarray(step_of_week)[t]
    if spec.daily:
        phase = 2 * jnp.pi * (sow % spec.steps_per_day) / spec.steps_per_day
        cols.append(jnp.stack([jnp.sin(phase), jnp.cos(phase)], axis=1).astype(y.dtype))
    if spec.weekly:
        phase = 2 * jnp.pi * sow / (7 * spec.steps_per_day)
        cols.append(jnp.stack([jnp.sin(phase), jnp.cos(phase)], axis=1).astype(y.dtype))
    X = jnp.concatenate(cols, axis=1)
    Y = y[t[:, None] + jnp.arange(spec.horizon)[None, :]]
    return X, Y
