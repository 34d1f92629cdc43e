"""The synthetic case series: a CaseSeries like the built one (contract arrays, split, time,
pytree), seeded, with the documented shapes of load, PV and forecasts; and the rows of a split
(``jaxvvo.env.split_rows``) read from its one split type."""

import jax
import numpy as np
import pytest
from tolerances import KW_ROUNDING

from jaxvvo.data import CaseSeries, Split, synthetic_series
from jaxvvo.env import split_rows
from jaxvvo.grid.opendss import OpenDSSCase


@pytest.fixture(scope="module")
def engine():
    return OpenDSSCase("builtin:ieee13")


def test_synthetic_series_is_a_case_series(engine):
    s = synthetic_series(engine, days=4, seed=1)
    assert isinstance(s, CaseSeries) and isinstance(s.split, Split)
    T, L, G = 4 * 48, len(engine.loads), len(engine.case.pvs)
    assert s.split == Split(history=(0, 96), train=(96, 96 + 67), test=(96 + 67, T))
    for name in ("load_kw", "load_kvar", "pv_kw"):
        for suffix in ("", "_hat", "_lo", "_hi"):
            assert np.asarray(getattr(s, name + suffix)).shape == (T, G if name == "pv_kw" else L)
    assert s.time[0] == np.datetime64("2016-01-04T00:00") and s.step_minutes == 30
    np.testing.assert_array_equal(s.hours, 0.5 * np.arange(T))
    assert s.load_names == tuple(engine.loads) and s.pv_names == tuple(engine.pvs)
    # constant power factor: kW and kvar of a load share one series, forecasts included
    np.testing.assert_allclose(s.load_kvar_hat * engine.load_kw0, s.load_kw_hat * engine.load_kvar0)
    np.testing.assert_allclose(s.load_kw_lo, 0.9 * s.load_kw_hat)
    np.testing.assert_allclose(s.pv_kw_hi, 1.1 * s.pv_kw_hat)
    night = (s.hours % 24 <= 6) | (s.hours % 24 >= 18)
    assert np.all(s.pv_kw[night] < KW_ROUNDING) and np.all(s.pv_kw[~night].max(0) > 0)
    assert "synthetic" in s.source
    again = synthetic_series(engine, days=4, seed=1)
    np.testing.assert_array_equal(again.profile_hat, s.profile_hat)
    assert not np.array_equal(synthetic_series(engine, days=4, seed=2).profile, s.profile)
    assert jax.tree.leaves(s) and jax.jit(lambda c: c.load_kw.sum())(s) > 0
    with pytest.raises(ValueError, match="days must be >= 3"):
        synthetic_series(engine, days=2)


def test_split_rows_reads_the_split(engine):
    s = synthetic_series(engine, days=4)
    assert split_rows(s, "history") == (0, 96)
    assert split_rows(s, "test") == s.split.test
    assert split_rows(s, "all") == (0, 4 * 48)
    assert split_rows(s, (10, 20)) == split_rows(s, range(10, 20)) == (10, 20)
    assert split_rows(s, slice(-48, None)) == (4 * 48 - 48, 4 * 48)
    with pytest.raises(
        ValueError, match=r"no split 'valid' \(it has \['history', 'train', 'test'\]\)"
    ):
        split_rows(s, "valid")
