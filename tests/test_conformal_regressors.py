"""Base regressors: ridge equals scikit-learn's Ridge on the resampled (repeated) rows; the MLP
fits a nonlinear function a linear model cannot."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import BLOCK_STATS_ATOL, FLOAT64_ULP, SKLEARN_RIDGE_ATOL

from conformal import mlp, ridge


def test_ridge_equals_sklearn_on_repeated_rows():
    sklearn = pytest.importorskip("sklearn.linear_model")
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 6))
    Y = X @ rng.normal(size=(6, 2)) + 0.3 * rng.normal(size=(200, 2)) + 5.0
    counts = rng.integers(0, 3, size=200)
    reg = ridge(2.0)
    params = jax.jit(reg.fit)(
        jax.random.key(0), jnp.asarray(X), jnp.asarray(Y), jnp.asarray(counts)
    )
    rows = np.repeat(np.arange(200), counts)
    ref = sklearn.Ridge(alpha=2.0).fit(X[rows], Y[rows])
    np.testing.assert_allclose(np.asarray(params["coef"]), ref.coef_.T, atol=SKLEARN_RIDGE_ATOL)
    np.testing.assert_allclose(
        np.asarray(params["intercept"]), ref.intercept_, atol=SKLEARN_RIDGE_ATOL
    )
    Xt = rng.normal(size=(5, 6))
    np.testing.assert_allclose(
        np.asarray(reg.predict(params, jnp.asarray(Xt))), ref.predict(Xt), atol=SKLEARN_RIDGE_ATOL
    )
    assert ridge(2.0) is reg  # equal settings, one object: jit caches hit


def test_mlp_fits_a_nonlinear_function():
    rng = np.random.default_rng(1)
    X = rng.uniform(-2, 2, size=(400, 2))
    Y = (np.sin(2 * X[:, :1]) * X[:, 1:] ** 2) + 0.05 * rng.normal(size=(400, 1))
    w = jnp.ones(400)
    err = {}
    for name, reg in (("mlp", mlp((32, 32), steps=400, learning_rate=1e-2)), ("ridge", ridge())):
        p = jax.jit(reg.fit)(jax.random.key(0), jnp.asarray(X), jnp.asarray(Y), w)
        err[name] = float(np.mean((np.asarray(reg.predict(p, jnp.asarray(X))) - Y) ** 2))
    assert err["mlp"] < 0.25 * err["ridge"]
    assert err["mlp"] < 0.1


def test_block_statistics_fit_equals_row_weighted_fit():
    """Ridge from per-block sufficient statistics (block bootstrap) equals ridge on the same
    rows weighted by their block's count, also with large offsets in X and Y."""
    from conformal import EnbPIConfig, block_counts, expand_block_counts, make_enbpi

    rng = np.random.default_rng(2)
    n, d, length = 203, 5, 10  # 3 trailing rows in no block
    X = rng.normal(size=(n, d)) + 50.0
    Y = X @ rng.normal(size=(d, 2)) + rng.normal(size=(n, 2)) + 1e3
    per_block = block_counts(jax.random.key(1), n, n_models=6, block_length=length)
    counts = expand_block_counts(per_block, n, length)
    assert int(counts[:, -3:].sum()) == 0
    enbpi = make_enbpi(EnbPIConfig(n_models=6, block_length=length), ridge(0.5))
    a = enbpi.fit(jax.random.key(0), jnp.asarray(X), jnp.asarray(Y), counts)
    b = enbpi.fit_blocks(jax.random.key(0), jnp.asarray(X), jnp.asarray(Y), per_block)
    np.testing.assert_allclose(
        np.asarray(b.loo), np.asarray(a.loo), atol=BLOCK_STATS_ATOL, equal_nan=True
    )
    np.testing.assert_allclose(np.asarray(b.weights), np.asarray(a.weights), atol=FLOAT64_ULP)
    np.testing.assert_allclose(
        np.asarray(b.params["coef"]), np.asarray(a.params["coef"]), atol=BLOCK_STATS_ATOL
    )
