"""Parity with MAPIE 1.6.0's EnbPI (``TimeSeriesRegressor(method="enbpi")``) given the same
bootstrap resamples and base model: point forecasts and bounds to 1e-9 at every online step,
symmetric (absolute scores), asymmetric (signed scores, beta = alpha/2) and beta-optimised
intervals, updates every step and every 3 steps, with out-of-bag-for-none training rows."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

mapie = pytest.importorskip("mapie")
from mapie.conformity_scores import AbsoluteConformityScore  # noqa: E402
from mapie.regression import TimeSeriesRegressor  # noqa: E402
from mapie.subsample import BlockBootstrap  # noqa: E402
from sklearn.linear_model import Ridge  # noqa: E402
from tolerances import MAPIE_ATOL  # noqa: E402

from conformal import EnbPIConfig, counts_from_indices, make_enbpi, ridge  # noqa: E402


def test_mapie_version_is_pinned():
    assert mapie.__version__ == "1.6.0"


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    n, m, d = 300, 40, 4
    X = rng.normal(size=(n + m, d))
    y = X @ rng.normal(size=d) + rng.standard_t(3, size=n + m)
    return X[:n], y[:n], X[n:], y[n:]


@pytest.mark.parametrize(
    ("score", "optimize_beta", "update_every"),
    [("absolute", False, 1), ("signed", False, 1), ("signed", True, 1), ("absolute", False, 3)],
)
def test_intervals_equal_mapie(data, score, optimize_beta, update_every):
    Xtr, ytr, Xte, yte = data
    n, alpha, B = Xtr.shape[0], 0.1, 8
    cv = BlockBootstrap(n_resamplings=B, length=7, overlapping=False, random_state=3)
    counts = counts_from_indices([tr for tr, _ in cv.split(Xtr)], n)
    assert (counts.sum(axis=0) == 0).any()  # trailing rows out of bag for every model

    ref = TimeSeriesRegressor(
        Ridge(alpha=1.0),
        method="enbpi",
        cv=cv,
        agg_function="mean",
        conformity_score=AbsoluteConformityScore(sym=score == "absolute"),
    )
    cfg = EnbPIConfig(
        n_models=B,
        block_length=7,
        alpha=alpha,
        window=None,
        score=score,
        optimize_beta=optimize_beta,
        update_every=update_every,
    )
    enbpi = make_enbpi(cfg, ridge(1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref.fit(Xtr, ytr)
    Xj, yj = jnp.asarray(Xtr), jnp.asarray(ytr)[:, None]
    if update_every == 1:
        fitted = enbpi.fit(jax.random.key(0), Xj, yj, jnp.asarray(counts))
    else:  # the library's block path: MAPIE's blocks are ours ([k l, (k+1) l), tail left out)
        per_block = jnp.asarray(counts[:, : (n // 7) * 7 : 7])
        fitted = enbpi.fit_blocks(jax.random.key(0), Xj, yj, per_block)
    np.testing.assert_allclose(
        np.asarray(fitted.scores[:, 0]), ref.conformity_scores_, atol=MAPIE_ATOL, equal_nan=True
    )
    state = jax.tree.map(jnp.asarray, enbpi.init(fitted, np.zeros(n, int)))
    step = jax.jit(lambda s, x, yy: enbpi.step(fitted, s, x, yy, 0))
    worst = 0.0
    for t in range(Xte.shape[0]):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            y_hat, bounds = ref.predict(
                Xte[t : t + 1],
                ensemble=True,
                confidence_level=1 - alpha,
                optimize_beta=optimize_beta,
            )
            if (t + 1) % update_every == 0:
                a = t + 1 - update_every
                ref.update(Xte[a : t + 1], yte[a : t + 1], ensemble=True)
        state, (c, lo, hi) = step(state, jnp.asarray(Xte[t]), yte[t])
        worst = max(
            worst,
            abs(float(c[0]) - y_hat[0]),
            abs(float(lo[0]) - bounds[0, 0, 0]),
            abs(float(hi[0]) - bounds[0, 1, 0]),
        )
    assert worst < MAPIE_ATOL
