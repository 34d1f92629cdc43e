"""Base regressors of the EnbPI ensemble, as pairs of pure functions.

A :class:`Regressor` is ``fit(key, X, Y, weights) -> params`` and ``predict(params, X) -> Y``,
both jittable and vmappable, so the ``B`` bootstrap models are one ``jax.vmap`` of ``fit`` over
bootstrap counts (the row weights). Shapes: ``n`` rows, ``d`` features, ``H`` horizons.

* :func:`ridge`: closed-form ridge regression with an unpenalised intercept, the same estimator
  as scikit-learn's ``Ridge(alpha=l2)`` fitted on the resampled rows (rows repeated ``w`` times
  are the same as rows weighted by ``w``). The default base model.
* :func:`mlp`: a small flax MLP trained full-batch with Adam on standardised inputs and targets,
  for nonlinear series.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import linen as nn

__all__ = ["Regressor", "mlp", "ridge"]


class Regressor(NamedTuple):
    """A base model: ``fit(key, X[n, d], Y[n, H], weights[n]) -> params`` and
    ``predict(params, X[m, d]) -> [m, H]``. ``name`` identifies it in caches and reports.

    Optionally, for block-bootstrap ensembles: ``block_stats(Xb[K, l, d], Yb[K, l, H]) ->
    stats`` (whatever the model needs from each block, computed once) and
    ``fit_stats(key, stats, block_weights[K]) -> params``, the same fit as ``fit`` with row
    weights constant within blocks, at a cost that does not grow with the rows per model. And
    ``combine(stacked_params, weights[B]) -> params``: one model whose prediction is the
    weighted mean of the models' (linear models), so an ensemble centre costs one model.
    """

    fit: Callable[..., Any]
    predict: Callable[..., jax.Array]
    name: str
    block_stats: Callable[..., Any] | None = None
    fit_stats: Callable[..., Any] | None = None
    combine: Callable[..., Any] | None = None


def _weighted_moments(X, Y, w):
    w = w.astype(X.dtype)
    total = jnp.sum(w)
    mu_x = (w @ X) / total
    mu_y = (w @ Y) / total
    return w, mu_x, mu_y


@functools.cache  # equal settings give the same object, so jit caches hit across calls
def ridge(l2: float = 1.0) -> Regressor:
    """Ridge regression ``min_w sum_i w_i |y_i - b - x_i W|^2 + l2 |W|^2``, intercept ``b`` not
    penalised, solved from the normal equations (Cholesky).

    Args:
      l2: penalty (scikit-learn's ``alpha``), ``>= 0``.
    """
    if l2 < 0:
        raise ValueError(f"ridge penalty must be >= 0, got {l2}")

    def fit(key, X, Y, weights):
        del key
        w, mu_x, mu_y = _weighted_moments(X, Y, weights)
        Xc = X - mu_x[None, :]
        gram = Xc.T @ (w[:, None] * Xc) + l2 * jnp.eye(X.shape[1], dtype=X.dtype)
        rhs = Xc.T @ (w[:, None] * (Y - mu_y[None, :]))
        factor = jax.scipy.linalg.cho_factor(gram)
        coef = jax.scipy.linalg.cho_solve(factor, rhs)
        return {"coef": coef, "intercept": mu_y - mu_x @ coef}

    def predict(params, X):
        return X @ params["coef"] + params["intercept"][None, :]

    def block_stats(Xb, Yb):
        # Shift by the overall means first: the fit does not change (the intercept absorbs
        # it) and the per-model centring below then cancels little.
        x0 = Xb.mean(axis=(0, 1))
        y0 = Yb.mean(axis=(0, 1))
        Xs, Ys = Xb - x0[None, None, :], Yb - y0[None, None, :]
        return {
            "x0": x0,
            "y0": y0,
            "n": jnp.full(Xb.shape[0], Xb.shape[1], Xb.dtype),
            "sx": Xs.sum(axis=1),
            "sy": Ys.sum(axis=1),
            "sxx": jnp.einsum("kld,kle->kde", Xs, Xs),
            "sxy": jnp.einsum("kld,klh->kdh", Xs, Ys),
        }

    def fit_stats(key, stats, block_weights):
        del key
        w = block_weights.astype(stats["sx"].dtype)
        total = w @ stats["n"]
        mx = (w @ stats["sx"]) / total
        my = (w @ stats["sy"]) / total
        d = mx.shape[0]
        gram = jnp.einsum("k,kde->de", w, stats["sxx"]) - total * jnp.outer(mx, mx)
        gram = gram + l2 * jnp.eye(d, dtype=gram.dtype)
        rhs = jnp.einsum("k,kdh->dh", w, stats["sxy"]) - total * jnp.outer(mx, my)
        coef = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(gram), rhs)
        intercept = (my + stats["y0"]) - (mx + stats["x0"]) @ coef
        return {"coef": coef, "intercept": intercept}

    def combine(params, weights):
        w = weights.astype(params["coef"].dtype)
        return {
            "coef": jnp.einsum("b,bdh->dh", w, params["coef"]),
            "intercept": w @ params["intercept"],
        }

    return Regressor(
        fit=fit,
        predict=predict,
        name=f"ridge(l2={l2:g})",
        block_stats=block_stats,
        fit_stats=fit_stats,
        combine=combine,
    )


class _MLP(nn.Module):
    hidden: tuple[int, ...]
    outputs: int

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.gelu(nn.Dense(width)(x))
        return nn.Dense(self.outputs)(x)


@functools.cache
def mlp(
    hidden: tuple[int, ...] = (64, 64),
    *,
    steps: int = 500,
    learning_rate: float = 3e-3,
    weight_decay: float = 1e-4,
) -> Regressor:
    """A small MLP (GELU) trained full batch with AdamW on the weighted squared error.

    Inputs and targets are standardised with the weighted moments of the training rows (kept in
    the params), so one learning rate suits any series scale.

    Args:
      hidden: widths of the hidden layers.
      steps: full-batch optimiser steps.
      learning_rate, weight_decay: AdamW settings.
    """
    hidden = tuple(int(h) for h in hidden)
    tx = optax.adamw(learning_rate, weight_decay=weight_decay)

    def fit(key, X, Y, weights):
        w, mu_x, mu_y = _weighted_moments(X, Y, weights)
        total = jnp.sum(w)
        sd_x = jnp.sqrt((w @ (X - mu_x[None, :]) ** 2) / total) + 1e-8
        sd_y = jnp.sqrt((w @ (Y - mu_y[None, :]) ** 2) / total) + 1e-8
        xs = (X - mu_x[None, :]) / sd_x[None, :]
        ys = (Y - mu_y[None, :]) / sd_y[None, :]
        net = _MLP(hidden, Y.shape[1])
        params = net.init(key, xs[:1])
        opt_state = tx.init(params)

        def loss(p):
            err = net.apply(p, xs) - ys
            return jnp.sum(w[:, None] * err**2) / (total * Y.shape[1])

        def train(carry, _):
            p, s = carry
            g = jax.grad(loss)(p)
            updates, s = tx.update(g, s, p)
            return (optax.apply_updates(p, updates), s), None

        (params, _), _ = jax.lax.scan(train, (params, opt_state), None, length=steps)
        return {"net": params, "mu_x": mu_x, "sd_x": sd_x, "mu_y": mu_y, "sd_y": sd_y}

    def predict(params, X):
        net = _MLP(hidden, params["mu_y"].shape[0])
        out = net.apply(params["net"], (X - params["mu_x"][None, :]) / params["sd_x"][None, :])
        return out * params["sd_y"][None, :] + params["mu_y"][None, :]

    return Regressor(fit=fit, predict=predict, name=f"mlp(hidden={hidden}, steps={steps})")
