"""EnbPI's bootstrap ensemble: fit the ``B`` models, their leave-one-out predictions and
scores, and the ensemble centre of new rows.

The ``B`` bootstrap models of a base regressor (block bootstrap, carried as row counts, see
:mod:`conformal.bootstrap`) are fitted once and never refitted. Each training row ``i`` gets the
*leave-one-out* (LOO) prediction: the mean over the models whose resample left ``i`` out (NaN
when none did; MAPIE drops such rows from the quantiles, and so do we). The conformity score is
the LOO residual, absolute ``|y - f_{-i}|`` or signed ``y - f_{-i}``. A new row's centre is the
mean over training rows of their LOO aggregates, which for mean aggregation is one fixed weight
vector over the models: ``f(x) = sum_b w_b f_b(x)`` (``w`` = mean over rows of the row's
normalised out-of-bag mask).

The functions here are the jitted kernels behind :func:`conformal.make_enbpi`'s ``fit``,
``fit_blocks`` and ``predict``; call them through the factory. Shapes: ``n`` training rows,
``m`` rows, ``d`` features, ``H`` horizons, ``B`` models, ``K`` blocks.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from conformal.bootstrap import expand_block_counts
from conformal.regressors import Regressor

__all__ = ["EnbPIFit"]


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


@partial(jax.jit, static_argnums=0, static_argnames="score")
def _fit(regressor: Regressor, key, X, Y, counts, *, score: str) -> EnbPIFit:
    """The ``B`` models on row counts ``counts`` [B, n], then their LOO predictions and scores."""
    keys = jax.random.split(key, counts.shape[0])
    # One model after the other: a vmap over B would hold B weighted copies of X at once
    # ([B, n, d]), which vmapping over many series multiplies again.
    params = jax.lax.map(lambda kc: regressor.fit(kc[0], X, Y, kc[1]), (keys, counts))
    return _loo(regressor, params, X, Y, counts, score)


@partial(jax.jit, static_argnums=(0, 5), static_argnames="score")
def _fit_blocks(
    regressor: Regressor, key, X, Y, block_counts, block_length: int, *, score: str
) -> EnbPIFit:
    """:func:`_fit` from counts per block [B, K] of ``block_length`` rows.

    With a regressor that has ``block_stats``/``fit_stats`` (ridge), each block's statistics
    are computed once and each model costs ``O(K d^2)`` instead of ``O(n d^2)``; otherwise the
    counts are expanded to rows for :func:`_fit`.
    """
    n = X.shape[0]
    counts = expand_block_counts(block_counts, n, block_length)
    if regressor.block_stats is None or regressor.fit_stats is None:
        return _fit(regressor, key, X, Y, counts, score=score)
    n_blocks = block_counts.shape[1]
    rows = n_blocks * block_length
    stats = regressor.block_stats(
        X[:rows].reshape(n_blocks, block_length, X.shape[1]),
        Y[:rows].reshape(n_blocks, block_length, Y.shape[1]),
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
def _predict(regressor: Regressor, fitted: EnbPIFit, X) -> jax.Array:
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
