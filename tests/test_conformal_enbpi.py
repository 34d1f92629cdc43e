"""EnbPI core: the online update against a brute-force reference (horizons, slots, update
period), LOO intervals against a brute-force reference, coverage on synthetic series with a
known noise law, vmap against a loop."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import ENBPI_BATCH_ATOL, FLOAT64_EXACT

from conformal import (
    EnbPIConfig,
    FeatureSpec,
    SeriesModel,
    block_bootstrap,
    coverage,
    enbpi_series,
    lag_features,
    make_enbpi,
    ridge,
)


def _ar_series(n, rng, noise="normal", phi=0.7):
    e = rng.standard_t(4, size=n) if noise == "t" else rng.normal(size=n)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = phi * y[t - 1] + e[t]
    return y


def _conformal(window, level):
    vals = np.asarray(window, dtype=float)
    vals = np.sort(vals[np.isfinite(vals)])  # missing (NaN) scores are not counted
    n = vals.shape[0]
    k = math.ceil(level * (n + 1))
    return vals[k - 1] if 1 <= k <= n else np.inf


def _reference_online(cfg, scores_train, phases_train, centers, ys, phases, horizon):
    """Plain-Python EnbPI: deques per (horizon, slot), scores of forecast j-h closed by y_j."""
    length = scores_train.shape[0]  # window = None in these tests: per-slot count
    windows = {}
    for h in range(horizon):
        for s in range(cfg.n_slots):
            sel = [
                scores_train[i, h]
                for i in range(len(phases_train))
                if cfg.slot_of(phases_train[i] + h) == s and np.isfinite(scores_train[i, h])
            ]
            windows[h, s] = sel[-(cfg.window or length) :]  # the last T valid scores
    level = 1 - cfg.alpha
    pending = {h: [] for h in range(horizon)}
    lo, hi = np.zeros_like(centers), np.zeros_like(centers)
    for j in range(centers.shape[0]):
        for h in range(horizon):
            q = _conformal(windows[h, cfg.slot_of(phases[j] + h)], level)
            lo[j, h], hi[j, h] = centers[j, h] - q, centers[j, h] + q
        for h in range(horizon):
            if j - h >= 0:
                pending[h].append((abs(ys[j] - centers[j - h, h]), cfg.slot_of(phases[j])))
        if (j + 1) % cfg.update_every == 0:
            for h in range(horizon):
                for score, s in pending[h]:
                    windows[h, s] = [*windows[h, s][1:], score]
                pending[h] = []
    return lo, hi


@pytest.mark.parametrize(("horizon", "n_slots", "update_every"), [(1, 1, 1), (1, 6, 5), (3, 4, 3)])
def test_online_matches_reference(horizon, n_slots, update_every):
    rng = np.random.default_rng(3)
    spd = 12
    spec = FeatureSpec(lags=5, steps_per_day=spd, horizon=horizon)
    cfg = EnbPIConfig(
        n_models=6,
        block_length=4,
        alpha=0.1,
        window=15,
        n_slots=n_slots,
        steps_per_day=spd,
        update_every=update_every,
    )
    y = _ar_series(700, rng)
    sow = np.arange(700) % (7 * spd)
    X, Y = lag_features(spec, jnp.asarray(y), jnp.asarray(sow))
    n_train = 400
    counts = block_bootstrap(jax.random.key(0), n_train, n_models=6, block_length=4)
    enbpi = make_enbpi(cfg, ridge(0.5))
    fitted = enbpi.fit(jax.random.key(1), X[:n_train], Y[:n_train], counts)
    phases = (spec.max_lag + np.arange(X.shape[0])) % spd
    state = jax.tree.map(jnp.asarray, enbpi.init(fitted, phases[:n_train]))
    centers = enbpi.predict(fitted, X[n_train:])
    _, (lo, hi) = jax.jit(enbpi.run)(state, centers, Y[n_train:, 0], jnp.asarray(phases[n_train:]))
    ref_lo, ref_hi = _reference_online(
        cfg,
        np.asarray(fitted.scores),
        phases[:n_train],
        np.asarray(centers),
        np.asarray(Y[n_train:, 0]),
        phases[n_train:],
        horizon,
    )
    np.testing.assert_allclose(np.asarray(lo), ref_lo, rtol=0, atol=FLOAT64_EXACT)
    np.testing.assert_allclose(np.asarray(hi), ref_hi, rtol=0, atol=FLOAT64_EXACT)

    # One jitted step at a time gives the same as the scan.
    step = jax.jit(lambda s, x, yy, p: enbpi.step(fitted, s, x, yy, p))
    for j in range(12):
        state, (c, l1, _) = step(state, X[n_train + j], Y[n_train + j, 0], phases[n_train + j])
        np.testing.assert_allclose(np.asarray(l1), ref_lo[j], atol=FLOAT64_EXACT)
        np.testing.assert_allclose(np.asarray(c), np.asarray(centers[j]), atol=FLOAT64_EXACT)


def test_loo_intervals_match_reference():
    rng = np.random.default_rng(4)
    spd = 8
    cfg = EnbPIConfig(
        n_models=5, block_length=3, alpha=0.2, window=10, n_slots=2, steps_per_day=spd
    )
    spec = FeatureSpec(lags=3, steps_per_day=spd)
    y = _ar_series(260, rng)
    X, Y = lag_features(spec, jnp.asarray(y), jnp.asarray(np.arange(260) % (7 * spd)))
    counts = block_bootstrap(jax.random.key(5), X.shape[0], n_models=5, block_length=3)
    enbpi = make_enbpi(cfg, ridge(1.0))
    fitted = enbpi.fit(jax.random.key(0), X, Y, counts)
    phases = (spec.max_lag + np.arange(X.shape[0])) % spd
    lo, hi = enbpi.loo_intervals(fitted, phases)
    scores, loo = np.asarray(fitted.scores[:, 0]), np.asarray(fitted.loo[:, 0])
    slots = np.asarray(cfg.slot_of(phases))
    for i in range(X.shape[0]):
        same = np.flatnonzero((slots == slots[i]) & np.isfinite(scores))  # valid scores only
        before = same[same < i]
        win = scores[same[:10]] if before.shape[0] < 10 else scores[before[-10:]]
        q = _conformal(win, 0.8)
        if np.isnan(loo[i]):
            assert np.isnan(float(lo[i, 0]))
        else:
            assert float(hi[i, 0]) == pytest.approx(loo[i] + q, abs=FLOAT64_EXACT)
            assert float(lo[i, 0]) == pytest.approx(loo[i] - q, abs=FLOAT64_EXACT)


@pytest.mark.parametrize("noise", ["normal", "t"])
def test_coverage_on_series_with_known_noise(noise):
    """AR(1) with unit-variance Gaussian or Student-t(4) innovations: the interval must cover
    1 - alpha of the online part (binomial sd 0.004 at n = 3000) and its half-width must be
    the noise's (1 - alpha/2) quantile within 10 %, since the one-step error is the
    innovation."""
    rng = np.random.default_rng(11 if noise == "normal" else 12)
    y = _ar_series(5000, rng, noise=noise)
    model = SeriesModel(
        features=FeatureSpec(lags=3, daily=False, steps_per_day=48),
        enbpi=EnbPIConfig(n_models=10, block_length=20, alpha=0.1, window=500),
        regressor=ridge(1e-3),
        normalize=False,
    )
    res = enbpi_series(y, np.arange(5000) % 336, 2000, jax.random.key(0), model)
    test = res.phase == 2
    cov = coverage(y, res.lower[:, 0], res.upper[:, 0], test)
    assert abs(cov - 0.9) < 0.02
    half = np.mean((res.upper[:, 0] - res.lower[:, 0])[test]) / 2
    from scipy import stats

    q = stats.norm.ppf(0.95) if noise == "normal" else stats.t.ppf(0.95, 4)
    assert half == pytest.approx(q, rel=0.1)


def test_per_slot_windows_follow_hour_dependent_noise():
    """Noise sd 0.2 in half the day and 2.0 in the other half: one window over-covers the calm
    half and under-covers the noisy one; one window per half-day covers both."""
    rng = np.random.default_rng(7)
    spd, n = 24, 24 * 200
    phase = np.arange(n) % spd
    sd = np.where(phase < 12, 0.2, 2.0)
    y = np.sin(2 * np.pi * phase / spd) * 3 + sd * rng.normal(size=n)
    spec = FeatureSpec(lags=2, steps_per_day=spd)
    res = {}
    for slots in (1, 2):
        cfg = EnbPIConfig(
            n_models=8, block_length=spd, alpha=0.1, window=300, n_slots=slots, steps_per_day=spd
        )
        r = enbpi_series(
            y,
            np.arange(n) % (7 * spd),
            n // 2,
            jax.random.key(0),
            SeriesModel(features=spec, enbpi=cfg),
        )
        test = r.phase == 2
        res[slots] = [
            coverage(y, r.lower[:, 0], r.upper[:, 0], test & m) for m in (phase < 12, phase >= 12)
        ]
    assert res[1][0] > 0.98 and res[1][1] < 0.86
    assert all(abs(c - 0.9) < 0.03 for c in res[2])


def test_vmap_over_series_equals_one_by_one():
    rng = np.random.default_rng(8)
    ys = np.stack([_ar_series(700, rng) + k for k in range(3)])
    model = SeriesModel(
        features=FeatureSpec(lags=4, steps_per_day=24),
        enbpi=EnbPIConfig(n_models=5, block_length=24, window=100, n_slots=2, steps_per_day=24),
    )
    keys = jax.random.split(jax.random.key(0), 3)
    sow = np.arange(700) % 168
    batch = enbpi_series(ys, sow, 450, keys, model, chunk=2)
    for k in range(3):
        one = enbpi_series(ys[k], sow, 450, keys[k][None], model)
        np.testing.assert_allclose(
            batch.center[k], one.center, atol=ENBPI_BATCH_ATOL, equal_nan=True
        )
        np.testing.assert_allclose(batch.lower[k], one.lower, atol=ENBPI_BATCH_ATOL, equal_nan=True)


def test_too_short_windows_are_refused():
    y = np.random.default_rng(0).normal(size=300)
    model = SeriesModel(
        features=FeatureSpec(lags=2, steps_per_day=24),
        enbpi=EnbPIConfig(window=10, alpha=0.05, block_length=5, steps_per_day=24),
    )
    with pytest.raises(ValueError, match="needs at least 19 scores"):
        enbpi_series(y, np.arange(300) % 168, 200, jax.random.key(0), model)
    with pytest.raises(ValueError, match="beta"):
        EnbPIConfig(score="absolute", optimize_beta=True)


def test_optimised_beta_stays_finite_on_short_windows():
    """beta-optimised signed intervals on a 25-score window: every beta MAPIE's grid offers
    whose corrected level the window cannot reach is left out, so bounds stay finite."""
    rng = np.random.default_rng(9)
    y = _ar_series(1500, rng)
    cfg = EnbPIConfig(
        n_models=6,
        block_length=10,
        alpha=0.1,
        window=25,
        score="signed",
        optimize_beta=True,
        steps_per_day=24,
    )
    model = SeriesModel(features=FeatureSpec(lags=3, daily=False, steps_per_day=24), enbpi=cfg)
    res = enbpi_series(y, np.arange(1500) % 168, 900, jax.random.key(0), model)
    test = res.phase == 2
    assert np.all(np.isfinite(res.lower[test])) and np.all(np.isfinite(res.upper[test]))
    assert abs(coverage(y, res.lower[:, 0], res.upper[:, 0], test) - 0.9) < 0.05


def test_the_factory_checks_shapes_and_types_at_its_boundary():
    """make_enbpi's functions assert shapes and dtypes (chex) before any computation: a
    resample count of the wrong size, float counts, a batch of rows given to ``step`` and a
    stream whose lengths differ are refused; a bad config or regressor is a TypeError."""
    cfg = EnbPIConfig(n_models=4, block_length=5, window=20)
    enbpi = make_enbpi(cfg, ridge(1.0))
    rng = np.random.default_rng(0)
    X, Y = jnp.asarray(rng.normal(size=(60, 3))), jnp.asarray(rng.normal(size=(60, 1)))
    counts = block_bootstrap(jax.random.key(0), 60, n_models=4, block_length=5)
    fitted = enbpi.fit(jax.random.key(1), X, Y, counts)
    assert fitted.loo.shape == (60, 1) and fitted.weights.shape == (4,)
    with pytest.raises(AssertionError):
        enbpi.fit(jax.random.key(1), X, Y, counts[:3])  # B = 3, config says 4
    with pytest.raises(AssertionError):
        enbpi.fit(jax.random.key(1), X, Y, counts.astype(float))
    with pytest.raises(AssertionError):
        enbpi.fit_blocks(jax.random.key(1), X, Y[:50], counts[:, :12])  # X and Y rows differ
    state = jax.tree.map(jnp.asarray, enbpi.init(fitted, np.zeros(60, int)))
    with pytest.raises(AssertionError):
        enbpi.step(fitted, state, X[:2], 0.0, 0)  # two rows: step takes one
    with pytest.raises(AssertionError):
        enbpi.run(state, enbpi.predict(fitted, X[:5]), Y[:4, 0], jnp.zeros(5, int))
    with pytest.raises(AssertionError):
        enbpi.init(fitted, np.zeros(59, int))
    with pytest.raises(TypeError, match="EnbPIConfig"):
        make_enbpi({"n_models": 4}, ridge(1.0))
    with pytest.raises(TypeError, match="Regressor"):
        make_enbpi(cfg, None)
