"""Load construction: customers per element, aggregates as means of (shifted) customers, the
three sizings against closed forms, presets, and the errors that name what is wrong."""

import numpy as np
import pytest
from tolerances import FLOAT64_EXACT, SERIES_PEAK_RTOL

from jaxvvo.data import (
    LOAD_PRESETS,
    DataError,
    LoadConstruction,
    Profiles,
    aggregate_profiles,
    build_series,
    coincident_factor,
    customer_counts,
    load_construction,
)

SPD = 48


def _profiles(n_household=6, days=21, seed=0, aggregates=False):
    rng = np.random.default_rng(seed)
    n = days * SPD
    t = np.datetime64("2021-03-01T00:00", "ns") + np.timedelta64(30, "m") * np.arange(n)
    phase = 2 * np.pi * (np.arange(n) % SPD) / SPD
    cols = [1.0 + 0.8 * np.sin(phase + k) ** 2 + 0.3 * rng.random(n) for k in range(n_household)]
    names = [f"hh{k}" for k in range(n_household)]
    kinds = ["household"] * n_household
    if aggregates:
        cols += [2.0 + np.cos(phase), 2.0 + np.sin(phase), 3.0 + np.cos(phase)]
        names += ["lv_a", "mv_b", "hv_c"]
        kinds += ["aggregate"] * 3
    return Profiles(
        time=t, values=np.stack(cols, 1), names=tuple(names), kinds=tuple(kinds), source="synth"
    )


def _unit(p, name):
    y = p.column(name)
    return y / y.mean()


def test_customer_counts_round_kw_over_kw_per_customer_within_bounds():
    counts = customer_counts([0.4, 7.4, 12.6, 1000.0, -20.0], 5.0, 50)
    assert counts.tolist() == [1, 1, 3, 50, 4]


def test_aggregates_without_reuse_are_means_of_distinct_unshifted_customers():
    """Six customers, elements of 1 + 2 + 3 = 6 customers: every series is used once and
    unshifted, so the customer-weighted sum of the aggregates is the sum of the six unit
    series, and each aggregate has mean 1."""
    p = _profiles()
    loads = LoadConstruction(kw_per_customer=5.0)
    table, load_of = aggregate_profiles(
        p, [5.0, 10.0, 15.0], loads, classes=["household"] * 3, load_names=["a", "b", "c"]
    )
    assert load_of == ["a:1", "b:2", "c:3"] and table.names == tuple(load_of)
    weighted = table.values @ np.array([1.0, 2.0, 3.0])
    total = sum(_unit(p, f"hh{k}") for k in range(6))
    np.testing.assert_allclose(weighted, total, rtol=FLOAT64_EXACT)
    np.testing.assert_allclose(table.values.mean(0), 1.0, rtol=FLOAT64_EXACT)
    # the element of one customer is exactly one of the unit series
    assert any(np.array_equal(table.values[:, 0], _unit(p, f"hh{k}")) for k in range(6))


def test_reused_customers_are_shifted_copies_and_unshifted_without_shift_room():
    """One series, an element of four customers: without shifts the aggregate is the series;
    with whole-week shifts it is the mean of four rolls of it by multiples of a week."""
    p = _profiles(n_household=1)
    none = LoadConstruction(shift_weeks=0, shift_hours=0.0)
    table, _ = aggregate_profiles(p, [20.0], none, classes=["household"])
    np.testing.assert_allclose(table.values[:, 0], _unit(p, "hh0"), rtol=FLOAT64_EXACT)

    weeks = LoadConstruction(shift_weeks=1, shift_hours=0.0)
    table, _ = aggregate_profiles(p, [20.0], weeks, classes=["household"], seed=5)
    u, week = _unit(p, "hh0"), 7 * SPD
    rolls = {s: np.roll(u, s * week) for s in (-1, 0, 1)}
    # the mean of four rolls: a combination sum_s n_s roll_s / 4 with n_0 >= 1 (first use)
    means = [
        (rolls[-1] * a + rolls[1] * b + rolls[0] * (4 - a - b)) / 4
        for a in range(4)
        for b in range(4 - a)
    ]
    found = [m for m in means if np.allclose(table.values[:, 0], m, rtol=FLOAT64_EXACT)]
    assert found, "the aggregate is not a mean of week-shifted copies"


def test_simbench_diversity_takes_the_lv_and_mv_aggregates_and_errors_without_them():
    p = _profiles(aggregates=True)
    loads = LoadConstruction(diversity="simbench", shift_weeks=0, shift_hours=0.0)
    table, _ = aggregate_profiles(p, [100.0, 200.0], loads, classes=["household"] * 2, seed=1)
    units = {n: _unit(p, n) for n in ("lv_a", "mv_b")}
    used = {n for j in range(2) for n, u in units.items() if np.allclose(table.values[:, j], u)}
    assert used == {"lv_a", "mv_b"}  # hv_* is not a pool member; both used, none repeated
    with pytest.raises(DataError, match=r"synth: no SimBench grid aggregates \(lv_\*, mv_\*\)"):
        aggregate_profiles(_profiles(), [1.0], loads, classes=["household"])


def test_missing_class_and_bad_fields_are_named():
    with pytest.raises(DataError, match=r"synth: no customer series of class\(es\) \['commercial'"):
        aggregate_profiles(_profiles(), [1.0], LoadConstruction(), classes=["commercial"])
    with pytest.raises(ValueError, match=r"load diversity must be one of \['customers', 'simb"):
        LoadConstruction(diversity="random")
    with pytest.raises(ValueError, match="kw_per_customer must be > 0"):
        LoadConstruction(kw_per_customer=0.0)
    with pytest.raises(ValueError, match=r"unknown load construction field\(s\) \['kw'\]"):
        load_construction({"kw": 1.0})
    with pytest.raises(ValueError, match="unknown load construction 'agg'; named"):
        load_construction("agg")


def test_presets_round_trip_through_their_fields():
    for name, loads in LOAD_PRESETS.items():
        assert load_construction(loads.as_dict()) == loads, name
    assert load_construction("aggregate", kw_per_customer=2.0).kw_per_customer == 2.0
    assert load_construction("aggregate", kw_per_customer=None) == LOAD_PRESETS["aggregate"]


def _series(p, kw0, **kw):
    from test_data_scenario import _small

    return build_series(
        p,
        load_kw0=kw0,
        load_kvar0=0.5 * kw0,
        history_hours=100,
        load_model=_small((0.0, None)),
        pv_model=_small((0.0, 1.0)),
        cache_dir=False,
        **kw,
    )


@pytest.mark.parametrize("normalization", ["coincident", "peak", "mean"])
def test_sizing_against_closed_forms(normalization):
    """coincident: the total load peaks at scale x the snapshot total; peak: every element
    peaks at scale x its snapshot; mean: every element averages scale x its snapshot (over the
    whole data, of which the case series drops the first lag rows)."""
    p = _profiles(days=14)
    kw0 = np.array([5.0, 12.0, 30.0, 3.0])
    loads = LoadConstruction(normalization=normalization, scale=0.9)
    cs = _series(p, kw0, loads=loads)
    kw = np.asarray(cs.load_kw)
    np.testing.assert_allclose(np.asarray(cs.load_kvar), 0.5 * kw, rtol=FLOAT64_EXACT)
    if normalization == "coincident":
        np.testing.assert_allclose(kw.sum(1).max(), 0.9 * kw0.sum(), rtol=SERIES_PEAK_RTOL)
        c = coincident_factor(cs.profile[:, cs.load_profile], kw0)
        np.testing.assert_allclose(cs.load_kw_base, 0.9 * c * kw0, rtol=FLOAT64_EXACT)
    elif normalization == "peak":
        np.testing.assert_allclose(kw.max(0), 0.9 * kw0, rtol=SERIES_PEAK_RTOL)
    else:
        np.testing.assert_allclose(cs.load_kw_base, 0.9 * kw0, rtol=FLOAT64_EXACT)
    assert cs.profile.shape[1] == 4  # one series per element
