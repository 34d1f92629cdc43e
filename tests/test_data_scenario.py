"""Scenario builder: seeded assignment, scaling, split, the CaseSeries contract (shapes,
factorised properties, kvar sign, jit), the cache; and the acceptance coverage of the default
models on SimBench's held-out 30 %."""

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import FLOAT64_EXACT, KW_ROUNDING, SERIES_PEAK_RTOL

from conformal import EnbPIConfig, FeatureSpec, SeriesModel, coverage, mean_width
from jaxvvo.data import DEFAULT_LOADS, Profiles, assign_profiles, build_series, load_construction

SPD = 48


def _profiles(days=40, seed=0):
    rng = np.random.default_rng(seed)
    n = days * SPD
    t = np.datetime64("2021-03-01T00:00", "ns") + np.timedelta64(30, "m") * np.arange(n)
    phase = 2 * np.pi * (np.arange(n) % SPD) / SPD
    cols, names, kinds = [], [], []
    for k in range(4):
        cols.append(1.5 + np.sin(phase + k) + 0.2 * rng.normal(size=n))
        names.append(f"hh{k}")
        kinds.append("household")
    for k in range(2):
        cols.append(2.0 + np.cos(phase) + 0.1 * rng.normal(size=n))
        names.append(f"com{k}")
        kinds.append("commercial")
    for k in range(2):
        pv = np.clip(np.sin(phase - np.pi / 2), 0, None) * (0.6 + 0.1 * rng.normal(size=n))
        cols.append(np.clip(pv, 0, 1))
        names.append(f"PV{k}")
        kinds.append("pv")
    return Profiles(
        time=t, values=np.stack(cols, 1), names=tuple(names), kinds=tuple(kinds), source="synthetic"
    )


def _small(clip):
    return SeriesModel(
        features=FeatureSpec(lags=4, steps_per_day=SPD),
        enbpi=EnbPIConfig(n_models=4, block_length=SPD, window=40, steps_per_day=SPD),
        clip=clip,
    )


def _build(prof, kw0, kvar0, cache):
    return build_series(
        prof,
        load_kw0=kw0,
        load_kvar0=kvar0,
        pv_kw_rated=[500.0, 250.0, 100.0],
        seed=3,
        loads="single-mean",
        load_scale=0.5,
        history_hours=100,
        train_frac=0.7,
        load_model=_small((0.0, None)),
        pv_model=_small((0.0, 1.0)),
        cache_dir=cache,
    )


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    prof = _profiles()
    kw0 = np.array([10.0, 20.0, 5.0, 8.0, 1.0, 3.0, 7.0])
    kvar0 = np.array([2.0, -4.0, 1.0, 1.0, 0.5, 0.0, 2.0])
    cache = tmp_path_factory.mktemp("cache")
    cs = _build(prof, kw0, kvar0, cache)
    return prof, kw0, kvar0, cache, cs


def test_assignment_is_seeded_and_spreads_the_pool():
    prof = _profiles(days=2)
    a = assign_profiles(12, prof, seed=1)
    assert a == assign_profiles(12, prof, seed=1) and a != assign_profiles(12, prof, seed=2)
    only_hh = assign_profiles(4, prof, seed=1, mix=(("household", 1.0),))
    assert sorted(only_hh) == ["hh0", "hh1", "hh2", "hh3"]  # no repeat while unused remain
    with pytest.raises(ValueError, match="no load series"):
        assign_profiles(3, prof.select(kinds=["pv"]), seed=0)


def test_case_series_contract(built):
    prof, kw0, _, _, cs = built
    T, L, G = cs.n_steps, 7, 3
    assert T == prof.values.shape[0] - 4  # the time axis starts after the lags
    assert cs.split.history == (0, 200)
    n_rest = T - 200
    assert cs.split.train == (200, 200 + round(0.7 * n_rest)) and cs.split.test[1] == T
    for name in ("load_kw", "load_kvar", "pv_kw"):
        for suffix in ("", "_hat", "_lo", "_hi"):
            arr = np.asarray(getattr(cs, name + suffix))
            assert arr.shape == (T, G if name == "pv_kw" else L), name + suffix
            assert np.all(np.isfinite(arr))
    assert cs.time.shape == (T,) and cs.time[0] == prof.time[4]
    # Loads average load_scale times their snapshot (series are mean 1 over the data).
    full_mean = np.array([prof.column(n).mean() for n in cs.profile_names])
    np.testing.assert_allclose(
        cs.profile.mean(0),
        [(prof.column(n)[4:] / m).mean() for n, m in zip(cs.profile_names, full_mean)],
        rtol=FLOAT64_EXACT,
    )
    np.testing.assert_allclose(
        np.asarray(cs.load_kw)[0], 0.5 * kw0 * cs.profile[0, cs.load_profile]
    )
    # Bounds bracket the forecast; a negative snapshot kvar swaps them.
    assert np.all(cs.load_kw_lo <= cs.load_kw_hat + FLOAT64_EXACT)
    assert np.all(cs.load_kvar_lo <= cs.load_kvar_hi + FLOAT64_EXACT)
    np.testing.assert_allclose(cs.load_kvar_lo[:, 1], -2.0 * cs.profile_hi[:, cs.load_profile[1]])
    # PV within [0, rating].
    assert np.all(cs.pv_kw_lo >= 0) and np.all(cs.pv_kw_hi <= cs.pv_kw_rated + KW_ROUNDING)


def test_case_series_is_a_pytree_for_jit(built):
    cs = built[-1]
    f = jax.jit(lambda c, t: (c.load_kw_hat[t].sum(), c.pv_kw_hi[t]))
    total, pv_hi = f(cs, 100)
    assert float(total) == pytest.approx(float(np.asarray(cs.load_kw_hat)[100].sum()))
    np.testing.assert_allclose(np.asarray(pv_hi), np.asarray(cs.pv_kw_hi)[100])
    leaves = jax.tree.leaves(cs)
    assert all(isinstance(x, (np.ndarray, jnp.ndarray)) for x in leaves)


def test_results_come_from_the_cache(built, monkeypatch):
    prof, kw0, kvar0, cache, cs = built
    # two fits per series: on history + training, and on the history alone (rolling origin)
    assert cs.train_forecasts == "rolling"
    n_series = len(cs.profile_names) + len(cs.pv_profile_names)
    assert len(list(cache.glob("enbpi-*.npz"))) == 2 * n_series
    import jaxvvo.data.build as sc

    def boom(*a, **k):
        raise AssertionError("EnbPI recomputed despite the cache")

    monkeypatch.setattr(sc, "enbpi_series", boom)
    again = _build(prof, kw0, kvar0, cache)
    np.testing.assert_array_equal(again.profile_hi, cs.profile_hi)


@pytest.mark.skipif(importlib.util.find_spec("simbench") is None, reason="simbench missing")
def test_default_models_cover_the_held_out_30_percent():
    """The acceptance numbers: alpha 0.05 on SimBench with the builder's split (lags, 2000
    half-hours of history, 70 % fitting, 30 % online test): household, aggregated load >= 0.93,
    PV >= 0.93 in daylight (PV is 0 at night, where the clipped interval collapses)."""
    from conformal.defaults import load_model, pv_model
    from jaxvvo.data import read_simbench, series_intervals

    prof = read_simbench(names=["H0-A", "mv_urban", "PV3"])
    start = load_model().features.max_lag
    n = prof.values.shape[0] - start
    n_fit = start + 2000 + round(0.7 * (n - 2000))
    loads = series_intervals(
        prof, ["H0-A", "mv_urban"], load_model(), n_fit, normalize_mean=True, cache_dir=False
    )
    pv = series_intervals(prof, ["PV3"], pv_model(), n_fit, cache_dir=False)
    test = np.arange(prof.values.shape[0]) >= n_fit
    for name, (y, c, lo, hi) in {**loads, **pv}.items():
        mask = test & (y > 0) if name == "PV3" else test
        cov = coverage(y, lo, hi, mask)
        assert cov >= 0.93, (name, cov)
        assert mean_width(lo, hi, mask) < (0.2 if name == "PV3" else 2.0)
        assert np.all(lo[test] <= c[test]) and np.all(c[test] <= hi[test])


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("simbench") is None, reason="simbench missing")
def test_case_total_load_and_elements_cover(tmp_path):
    """A whole case (the built-in 13-node feeder): load elements, PV in daylight and the
    total load's own interval cover >= 0.93 of the test part."""
    from jaxvvo.data import build_case_series, total_load_intervals

    with jax.enable_x64(True):
        cs = build_case_series("builtin:ieee13", cache_dir=tmp_path)
        y, _, lo, hi = total_load_intervals(cs)
    te = cs.split_slice("test")
    assert coverage(cs.load_kw[te], cs.load_kw_lo[te], cs.load_kw_hi[te]) >= 0.93
    day = cs.pv_kw[te] > 0
    assert coverage(cs.pv_kw[te], cs.pv_kw_lo[te], cs.pv_kw_hi[te], day) >= 0.93
    assert coverage(y[te], lo[te], hi[te]) >= 0.93


def test_cache_key_holds_the_compute_precision(monkeypatch, tmp_path):
    """A float32 and a float64 EnbPI fit differ, so they must not share a cache file: the
    second build in the other precision recomputes and writes its own file."""
    import types

    import jaxvvo.data.build as sc

    calls = []

    def fake(ys, sow, n_fit, keys, model, progress):
        dtype = jnp.zeros(()).dtype  # what JAX would compute in
        calls.append(str(dtype))
        c = np.full((ys.shape[0], ys.shape[1], 1), 1.0 if dtype == jnp.float64 else 2.0)
        return types.SimpleNamespace(center=c, lower=c - 1, upper=c + 1)

    monkeypatch.setattr(sc, "_run_keys", fake)
    prof = _profiles(days=2)
    model = _small((0.0, None))
    run = lambda: sc.series_intervals(  # noqa: E731
        prof, ["hh0"], model, 50, normalize="mean", cache_dir=tmp_path
    )
    with jax.enable_x64(True):
        c64 = run()["hh0"][1]
        key64 = sc._series_key(np.ones(3), np.zeros(3), model, 50, 0)
    with jax.enable_x64(False):
        c32 = run()["hh0"][1]
        key32 = sc._series_key(np.ones(3), np.zeros(3), model, 50, 0)
        assert run()["hh0"][1][0] == 2.0  # from its own cache file now
    assert key64 != key32
    assert calls == ["float64", "float32"]
    assert c64[0] == 1.0 and c32[0] == 2.0
    assert len(list(tmp_path.glob("enbpi-*.npz"))) == 2


def test_peak_normalization_makes_the_snapshot_the_peak(built, tmp_path):
    """Under ``load_normalization="peak"`` each series is divided by its maximum over the data,
    so every load peaks at ``load_scale`` times its snapshot kW (the series' peaks lie after
    the lag rows the time axis drops, checked below)."""
    prof, kw0, kvar0, cache, mean_cs = built
    kw = {
        "load_kw0": kw0,
        "load_kvar0": kvar0,
        "pv_kw_rated": [500.0],
        "seed": 3,
        "history_hours": 100,
        "load_model": _small((0.0, None)),
        "pv_model": _small((0.0, 1.0)),
        "cache_dir": cache,
    }
    cs = build_series(prof, loads="single-peak", load_scale=0.8, load_normalization="peak", **kw)
    assert cs.load_profile.tolist() == mean_cs.load_profile.tolist()
    for n in cs.profile_names:
        assert int(np.argmax(prof.column(n))) >= 4  # the peak is on the case series' time axis
    load_kw = np.asarray(cs.load_kw)
    np.testing.assert_allclose(load_kw.max(0), 0.8 * kw0, rtol=SERIES_PEAK_RTOL)
    # the same series as under "mean", rescaled: the mean-1 series times mean / max
    ratio = np.array([prof.column(n).mean() / prof.column(n).max() for n in cs.profile_names])
    np.testing.assert_allclose(cs.profile, mean_cs.profile * ratio, rtol=FLOAT64_EXACT)
    with pytest.raises(ValueError, match=r"normalization must be one of \['mean', 'peak', 'co"):
        build_series(prof, load_normalization="max", **kw)


@pytest.mark.skipif(importlib.util.find_spec("opendssdirect") is None, reason="no OpenDSS")
def test_case_series_load_scale_defaults_follow_the_construction(monkeypatch):
    """``build_case_series``: ``single-mean`` takes the case's scale (0.5 on ieee13), every
    other construction 1, a given scale wins; a bad name is a clear error before any data is
    read."""
    import jaxvvo.data.build as sc

    seen = {}
    monkeypatch.setattr(sc, "build_series", lambda profiles, **kw: seen.update(kw) or kw)
    prof = _profiles(days=2)
    sc.build_case_series("builtin:ieee13", prof, loads="single-mean")
    assert seen["loads"].scale == 0.5 and seen["loads"].normalization == "mean"
    sc.build_case_series("builtin:ieee13", prof, loads="single-peak")
    assert seen["loads"].scale == 1.0 and seen["loads"].normalization == "peak"
    sc.build_case_series("builtin:ieee13", prof)
    assert seen["loads"] == load_construction(DEFAULT_LOADS, scale=1.0)
    sc.build_case_series("builtin:ieee13", prof, loads="single-peak", load_scale=0.7)
    assert seen["loads"].scale == 0.7
    with pytest.raises(ValueError, match="unknown load construction 'Peak'"):
        sc.build_case_series("builtin:ieee13", prof, loads="Peak")
