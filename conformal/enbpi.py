"""EnbPI: ensemble batch prediction intervals for time series (Xu and Xie, ICML 2021).

:func:`make_enbpi` closes over one :class:`~conformal.EnbPIConfig` and one base
:class:`~conformal.Regressor` and returns :class:`EnbPI`, the algorithm as pure JAX functions
over explicit state::

    enbpi = make_enbpi(config, ridge(1.0))
    fitted = enbpi.fit_blocks(key, X_train, Y_train, block_counts)   # EnbPIFit
    state = enbpi.init(fitted, phases_train)                          # OnlineState (host)
    state, (center, lower, upper) = jax.jit(enbpi.step)(fitted, state, x, y, phase)
    state, (lower, upper) = enbpi.run(state, enbpi.predict(fitted, X_test), ys, phases)

1. **fit** (``fit``, ``fit_blocks``; :mod:`conformal.ensemble`): ``B`` bootstrap models of the
   base regressor (block bootstrap, carried as row counts, see :mod:`conformal.bootstrap`),
   never refitted. Each training row ``i`` gets the *leave-one-out* (LOO) prediction: the mean
   over the models whose resample left ``i`` out (NaN when none did; MAPIE drops such rows from
   the quantiles, and so do we). The conformity score is the LOO residual, absolute
   ``|y - f_{-i}|`` (``score="absolute"``, the paper's Eq. 14) or signed ``y - f_{-i}``
   (``score="signed"``, the journal version and MAPIE's default).
2. **predict**: a new point's centre is the mean over training rows of their LOO aggregates,
   which for mean aggregation is one fixed weight vector over the models:
   ``f(x) = sum_b w_b f_b(x)`` (``w`` = mean over rows of the row's normalised out-of-bag mask).
3. **intervals** (``interval``, ``loo_intervals``; :mod:`conformal.online`): the centre plus a
   quantile of a sliding window of the last ``T`` scores (:mod:`conformal.window`); symmetric
   ``f +- q_{1-alpha}(|r|)`` or asymmetric ``[f + q_beta(r), f + q_{1-alpha+beta}(r)]`` with
   ``beta = alpha/2`` or optimised to minimise the width (MAPIE's 100-value search). Levels
   carry MAPIE's finite-sample correction.
4. **online** (``init``, ``observe``, ``step``, ``run``): functions of an
   :class:`~conformal.OnlineState`; every ``s`` steps the ``s`` newest scores (against the
   ensemble centre, MAPIE's ``update(..., ensemble=True)``) replace the oldest ones.

Options beyond MAPIE: horizon ``H >= 1`` (one window per horizon), one window per time-of-day
slot (``n_slots > 1`` equal blocks of the day: a target at time-of-day phase ``p``, ``0 <= p <
steps_per_day``, belongs to slot ``p * n_slots // steps_per_day``; its score goes to that slot's
window and its interval reads that window), and windows shorter than the training set. With
``H = 1``, one slot, the whole training set as the window and the same resamples and base
model, the intervals are MAPIE 1.6.0's
``TimeSeriesRegressor(method="enbpi", agg_function="mean")`` with ``update(X, y,
ensemble=True)`` (checked to 1e-9 in the tests).

Shapes: ``n`` training rows, ``m`` rows, ``d`` features, ``H`` horizons, ``B`` models, ``K``
bootstrap blocks, ``S`` slots, ``T`` window length. Functions are unbatched over series; vmap
at the call site. Shapes and dtypes are checked (``chex``) when a function is called or traced;
a mismatch raises ``AssertionError``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import chex
import numpy as np

from conformal.config import EnbPIConfig
from conformal.ensemble import EnbPIFit, _fit, _fit_blocks, _predict
from conformal.online import (
    OnlineState,
    _init,
    _interval,
    _loo_intervals,
    _observe,
    _run,
    _window_length,
)
from conformal.regressors import Regressor

__all__ = ["EnbPI", "make_enbpi"]


class EnbPI(NamedTuple):
    """EnbPI of one configuration and base model (:func:`make_enbpi`): pure functions.

    Attributes:
      config: the hyperparameters; regressor: the base model.
      fit: ``fit(key, X[n, d], Y[n, H], counts[B, n]) -> EnbPIFit`` (jitted): the ``B`` models
        on row counts (:func:`~conformal.block_bootstrap`, or any sampler's through
        :func:`~conformal.counts_from_indices`), their LOO predictions and scores.
      fit_blocks: ``fit_blocks(key, X, Y, block_counts[B, n // block_length]) -> EnbPIFit``
        (jitted): the same from counts per block (:func:`~conformal.block_counts`); rows
        ``[k l, (k + 1) l)`` form block ``k``, the trailing ``n % l`` rows are in no block. A
        regressor with ``block_stats``/``fit_stats`` (ridge) fits each model in ``O(K d^2)``
        instead of ``O(n d^2)``.
      predict: ``predict(fitted, X[m, d]) -> [m, H]`` (a row [d] -> [H], jitted): ensemble
        centres.
      init: ``init(fitted, phases_train[n], *, length=None) -> OnlineState`` (host, NumPy):
        each window holds its slot's last ``T`` training scores; ``phases_train`` is the
        time-of-day phase of each training row's first target (ignored with one slot),
        ``length`` the window length (default ``window_length(n)``). Leading axes of
        ``fitted.scores`` beyond [n, H] are batch axes, carried on every field of the state.
      interval: ``interval(state, center[H], phase) -> (lower[H], upper[H])``: bounds of a row
        from the current windows (``phase``: int phase of its first target; horizon ``h`` is
        at ``phase + h``); ``-inf/+inf`` where a window is too short for ``alpha``.
      observe: ``observe(state, center[H], y, phase) -> OnlineState``: record a row's centres
        and the value ``y`` just revealed at its first target (phase ``phase``); ``y`` closes
        the horizon-``h`` forecast issued ``h`` rows ago, and every ``s`` rows the pending
        scores replace the oldest ones.
      step: ``step(fitted, state, x[d], y, phase) -> (state, (center, lower, upper))`` (each
        [H], jittable): one online step, ``predict`` then ``interval`` then ``observe``.
      run: ``run(state, centers[m, H], ys[m], phases[m]) -> (state, (lower, upper))`` (each
        [m, H]): the online intervals over a stream with precomputed centres, one
        ``lax.scan``.
      loo_intervals: ``loo_intervals(fitted, phases_train, *, centers=None, length=None) ->
        (lower, upper)`` (each [..., n, H]): intervals of the training rows around their LOO
        predictions. Row ``i`` uses the last ``T`` valid scores of its slot before ``i``
        (Eq. 13); rows before their slot has ``T`` scores use its first ``T`` (which then
        include their own). ``centers`` defaults to ``fitted.loo`` (NaN bounds where a row has
        none). Leading axes of ``fitted`` beyond [n, H] are batch axes.
      window_length: ``window_length(n_train) -> int``: the window length ``T`` after fitting
        on ``n_train`` rows (per slot).
    """

    config: EnbPIConfig
    regressor: Regressor
    fit: Callable[..., EnbPIFit]
    fit_blocks: Callable[..., EnbPIFit]
    predict: Callable
    init: Callable[..., OnlineState]
    interval: Callable
    observe: Callable[..., OnlineState]
    step: Callable
    run: Callable
    loo_intervals: Callable
    window_length: Callable[[int], int]


def make_enbpi(config: EnbPIConfig, regressor: Regressor) -> EnbPI:
    """EnbPI with hyperparameters ``config`` on the base model ``regressor`` (see
    :class:`EnbPI`)."""
    if not isinstance(config, EnbPIConfig):
        raise TypeError(f"config must be an EnbPIConfig, not {type(config).__name__}")
    if not isinstance(regressor, Regressor):
        raise TypeError(f"regressor must be a Regressor, not {type(regressor).__name__}")

    def check_rows(X, Y):
        chex.assert_rank([X, Y], 2)
        chex.assert_type([X, Y], float)
        chex.assert_equal_shape_prefix([X, Y], 1)

    def fit(key, X, Y, counts) -> EnbPIFit:
        check_rows(X, Y)
        chex.assert_type(counts, int)
        chex.assert_shape(counts, (config.n_models, X.shape[0]))
        return _fit(regressor, key, X, Y, counts, score=config.score)

    def fit_blocks(key, X, Y, block_counts) -> EnbPIFit:
        check_rows(X, Y)
        chex.assert_type(block_counts, int)
        chex.assert_shape(block_counts, (config.n_models, X.shape[0] // config.block_length))
        return _fit_blocks(
            regressor, key, X, Y, block_counts, config.block_length, score=config.score
        )

    def predict(fitted: EnbPIFit, X):
        chex.assert_rank(X, {1, 2})
        chex.assert_type(X, float)
        return _predict(regressor, fitted, X)

    def init(fitted: EnbPIFit, phases_train, *, length: int | None = None) -> OnlineState:
        chex.assert_shape(phases_train, (np.shape(fitted.scores)[-2],))
        return _init(config, fitted, phases_train, length=length)

    def interval(state: OnlineState, center, phase):
        chex.assert_rank([center, phase], [1, 0])
        return _interval(config, state, center, phase)

    def observe(state: OnlineState, center, y, phase) -> OnlineState:
        chex.assert_rank([center, y, phase], [1, 0, 0])
        return _observe(config, state, center, y, phase)

    def step(fitted: EnbPIFit, state: OnlineState, x, y, phase):
        chex.assert_rank([x, y, phase], [1, 0, 0])
        center = _predict(regressor, fitted, x)
        lower, upper = _interval(config, state, center, phase)
        return _observe(config, state, center, y, phase), (center, lower, upper)

    def run(state: OnlineState, centers, ys, phases):
        chex.assert_rank([centers, ys, phases], [2, 1, 1])
        chex.assert_equal_shape_prefix([centers, ys, phases], 1)
        return _run(config, state, centers, ys, phases)

    def loo_intervals(fitted: EnbPIFit, phases_train, *, centers=None, length=None):
        chex.assert_shape(phases_train, (np.shape(fitted.scores)[-2],))
        if centers is not None:
            chex.assert_shape(centers, np.shape(fitted.scores))
        return _loo_intervals(config, fitted, phases_train, centers=centers, length=length)

    def window_length(n_train: int) -> int:
        return _window_length(config, n_train)

    return EnbPI(
        config=config,
        regressor=regressor,
        fit=fit,
        fit_blocks=fit_blocks,
        predict=predict,
        init=init,
        interval=interval,
        observe=observe,
        step=step,
        run=run,
        loo_intervals=loo_intervals,
        window_length=window_length,
    )
