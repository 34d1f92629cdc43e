"""EnbPI: ensemble batch prediction intervals for time series (Xu and Xie, ICML 2021).

The algorithm, as pure JAX functions over explicit state:

1. **fit** (:func:`fit`): ``B`` bootstrap models of a base regressor (block bootstrap, carried as
   row counts, see :mod:`conformal.bootstrap`), never refitted. Each training row ``i`` gets the
   *leave-one-out* (LOO) prediction: the mean over the models whose resample left ``i`` out (NaN
   when none did; MAPIE drops such rows from the quantiles, and so do we). The conformity score
   is the LOO residual, absolute ``|y - f_{-i}|`` (``score="absolute"``, the paper's Eq. 14) or
   signed ``y - f_{-i}`` (``score="signed"``, the journal version and MAPIE's default).
2. **predict** (:func:`predict`): a new point's centre is the mean over training rows of their LOO
   aggregates, which for mean aggregation is one fixed weight vector over the models:
   ``f(x) = sum_b w_b f_b(x)`` (``w`` = mean over rows of the row's normalised out-of-bag mask).
3. **intervals** (:mod:`conformal.online`): the centre plus a quantile of a sliding window of
   the last ``T`` scores (:mod:`conformal.window`); symmetric ``f +- q_{1-alpha}(|r|)`` or
   asymmetric ``[f + q_beta(r), f + q_{1-alpha+beta}(r)]`` with ``beta = alpha/2`` or optimised
   to minimise the width (MAPIE's 100-value search). Levels carry MAPIE's finite-sample correction.
4. **online** (:mod:`conformal.online`: ``online_step``, ``run_online``): one jitted function of
   an ``OnlineState``; every ``s`` steps the ``s`` newest scores (against the ensemble centre,
   MAPIE's ``update(..., ensemble=True)``) replace the oldest ones.

Options beyond MAPIE: horizon ``H >= 1`` (one window per horizon), one window per time-of-day
slot (``n_slots > 1`` equal blocks of the day: a target at time-of-day phase ``p``, ``0 <= p <
steps_per_day``, belongs to slot ``p * n_slots // steps_per_day``; its score goes to that slot's
window and its interval reads that window), and windows shorter than the training set. With
``H = 1``, one slot, the whole training set as the window and the same resamples and base
model, the intervals are MAPIE 1.6.0's
``TimeSeriesRegressor(method="enbpi", agg_function="mean")`` with ``update(X, y,
ensemble=True)`` (checked to 1e-9 in the tests).

Shapes: ``n`` training rows, ``m`` rows, ``d`` features, ``H`` horizons, ``B`` models, ``S``
slots, ``T`` window length. Functions are unbatched over series; vmap at the call site.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from conformal.regressors import Regressor
from conformal.window import min_scores

__all__ = ["EnbPIConfig", "EnbPIFit", "fit", "fit_blocks", "predict"]


@dataclass(frozen=True)
class EnbPIConfig:
    """EnbPI hyperparameters (static: hashable, fixes shapes).

    Attributes:
      n_models: bootstrap models ``B``.
      block_length: bootstrap block length (rows).
      alpha: miscoverage; intervals aim at ``1 - alpha`` coverage.
      window: residual window length ``T`` (per slot when ``n_slots > 1``); ``None`` keeps every
        training residual (MAPIE's choice).
      n_slots: ``1`` for one window; ``S > 1`` for one window per block of the day.
      steps_per_day: time-of-day phases per day (48 at 30 minutes); slots split them equally.
      score: ``"absolute"`` (symmetric intervals) or ``"signed"`` (asymmetric).
      beta: lower-tail mass of signed intervals; ``None`` means ``alpha / 2``.
      optimize_beta: signed only: pick ``beta`` minimising the width at every step.
      n_betas: size of the ``beta`` search grid (MAPIE: 100).
      update_every: ``s``, steps between window updates.
    """

    n_models: int = 20
    block_length: int = 48
    alpha: float = 0.05
    window: int | None = 672
    n_slots: int = 1
    steps_per_day: int = 48
    score: str = "absolute"
    beta: float | None = None
    optimize_beta: bool = False
    n_betas: int = 100
    update_every: int = 1

    def __post_init__(self):
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f"alpha must lie in (0, 1), got {self.alpha}")
        if self.score not in ("absolute", "signed"):
            raise ValueError(f"score must be 'absolute' or 'signed', got {self.score!r}")
        if self.optimize_beta and self.score != "signed":
            raise ValueError("optimize_beta needs score='signed' (symmetric scores have no beta)")
        if self.beta is not None and not 0.0 <= self.beta <= self.alpha:
            raise ValueError(f"beta must lie in [0, alpha], got {self.beta}")
        for name in (
            "n_models",
            "block_length",
            "n_slots",
            "steps_per_day",
            "update_every",
            "n_betas",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.window is not None and self.window < 1:
            raise ValueError(f"window must be >= 1 or None, got {self.window}")
        if self.n_slots > self.steps_per_day:
            raise ValueError(
                f"n_slots ({self.n_slots}) cannot exceed steps_per_day ({self.steps_per_day})"
            )

    def slot_of(self, phase):
        """Window index of time-of-day phase(s) ``phase`` (NumPy or JAX ints)."""
        return (phase % self.steps_per_day) * self.n_slots // self.steps_per_day

    @property
    def min_window(self) -> int:
        """Fewest scores a window needs for a finite interval at this ``alpha``."""
        if self.score == "absolute":
            return min_scores(1.0 - self.alpha)
        beta = self.alpha / 2 if self.beta is None else self.beta
        return max(min_scores(1.0 - self.alpha + beta), min_scores(1.0 - beta))


class EnbPIFit(NamedTuple):
    """A fitted ensemble.

    Attributes:
      params: the ``B`` models' parameters, stacked on a leading axis.
      weights: [B] aggregation weights of a new point's centre.
      loo: [n, H] LOO predictions of the training rows (NaN: no model left the row out).
      scores: [n, H] conformity scores of the training rows (NaN where ``loo`` is).
    """

    params: Any
    weights: jax.Array
    loo: jax.Array
    scores: jax.Array


# ---------------------------------------------------------------------------- fitting
@partial(jax.jit, static_argnums=0, static_argnames="score")
def fit(regressor: Regressor, key, X, Y, counts, *, score: str = "absolute") -> EnbPIFit:
    """Fit the ``B`` bootstrap models and the LOO predictions and scores (jitted).

    Args:
      regressor: the base model.
      key: PRNG key (split over the models; ridge ignores it).
      X: [n, d] training features; Y: [n, H] training targets.
      counts: [B, n] bootstrap counts (:func:`conformal.bootstrap.block_bootstrap`).
      score: ``"absolute"`` or ``"signed"`` residuals (``EnbPIConfig.score``).
    """
    keys = jax.random.split(key, counts.shape[0])
    # One model after the other: a vmap over B would hold B weighted copies of X at once
    # ([B, n, d]), which vmapping over many series multiplies again.
    params = jax.lax.map(lambda kc: regressor.fit(kc[0], X, Y, kc[1]), (keys, counts))
    return _loo(regressor, params, X, Y, counts, score)


@partial(jax.jit, static_argnums=(0, 5), static_argnames="score")
def fit_blocks(
    regressor: Regressor, key, X, Y, block_counts, block_length: int, *, score: str = "absolute"
) -> EnbPIFit:
    """:func:`fit` for block-bootstrap counts given per block (jitted).

    Rows ``[k l, (k + 1) l)`` form block ``k``; the trailing ``n % l`` rows are in no block
    (out of bag for every model). With a regressor that has ``block_stats``/``fit_stats``
    (ridge), each block's statistics are computed once and each model costs ``O(K d^2)``
    instead of ``O(n d^2)``; otherwise this expands the counts to rows and calls
    :func:`fit`.

    Args:
      block_counts: [B, K] times each block is drawn (:func:`conformal.bootstrap.block_counts`).
      block_length: ``l``.
    """
    from conformal.bootstrap import expand_block_counts

    n = X.shape[0]
    counts = expand_block_counts(block_counts, n, block_length)
    if regressor.block_stats is None or regressor.fit_stats is None:
        return fit(regressor, key, X, Y, counts, score=score)
    k = block_counts.shape[1]
    rows = k * block_length
    stats = regressor.block_stats(
        X[:rows].reshape(k, block_length, X.shape[1]),
        Y[:rows].reshape(k, block_length, Y.shape[1]),
    )
    keys = jax.random.split(key, block_counts.shape[0])
    params = jax.vmap(regressor.fit_stats, in_axes=(0, None, 0))(keys, stats, block_counts)
    return _loo(regressor, params, X, Y, counts, score)


def _loo(regressor, params, X, Y, counts, score):
    """LOO predictions, aggregation weights and scores of fitted models."""
    preds = jax.vmap(regressor.predict, in_axes=(0, None))(params, X)  # [B, n, H]
    oob = (counts == 0).astype(X.dtype).T  # [n, B]
    n_oob = oob.sum(axis=1)
    has = n_oob > 0
    loo = jnp.einsum("nb,bnh->nh", oob, preds) / jnp.where(has, n_oob, 1.0)[:, None]
    loo = jnp.where(has[:, None], loo, jnp.nan)
    row_w = oob / jnp.where(has, n_oob, 1.0)[:, None]
    weights = row_w.sum(axis=0) / jnp.maximum(has.sum(), 1)
    resid = Y - loo
    if score not in ("absolute", "signed"):
        raise ValueError(f"score must be 'absolute' or 'signed', got {score!r}")
    scores = jnp.abs(resid) if score == "absolute" else resid
    return EnbPIFit(params=params, weights=weights, loo=loo, scores=scores)


@partial(jax.jit, static_argnums=0)
def predict(regressor: Regressor, fitted: EnbPIFit, X) -> jax.Array:
    """Ensemble centres of new rows: [m, d] -> [m, H] (a single row [d] -> [H]).

    A linear base model (``regressor.combine``) is folded into one model first: the same
    weighted mean of the models' predictions, at the cost of one."""
    single = X.ndim == 1
    X = X[None] if single else X
    if regressor.combine is not None:
        out = regressor.predict(regressor.combine(fitted.params, fitted.weights), X)
    else:
        preds = jax.vmap(regressor.predict, in_axes=(0, None))(fitted.params, X)
        out = jnp.einsum("b,bmh->mh", fitted.weights.astype(preds.dtype), preds)
    return out[0] if single else out
