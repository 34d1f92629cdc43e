"""SimBench profiles read from the installed package's CSV files: regular UTC half-hours
across the daylight-saving gap and repeat, each half-hour the mean of its two quarter-hours."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from jaxvvo.data import DEFAULT_GRID, read_simbench, simbench_grids
from jaxvvo.data.simbench import AGRICULTURAL, COMMERCIAL, HOUSEHOLD, PV, profile_kind

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("simbench") is None, reason="simbench not installed"
)


@pytest.fixture(scope="module")
def profiles():
    return read_simbench(names=["H0-A", "G4-A", "PV3", "mv_urban"])


def test_grids_and_default():
    grids = simbench_grids()
    assert DEFAULT_GRID in grids
    assert set(grids) >= {f"1-complete_data-mixed-all-{k}-sw" for k in range(3)}


def test_half_hours_are_regular_utc(profiles):
    t = profiles.time
    assert t.shape == (366 * 48,)
    assert t[0] == np.datetime64("2015-12-31T23:00")  # 01.01.2016 00:00 CET
    assert np.all(np.diff(t) == np.timedelta64(30, "m"))
    assert profiles.names == ("H0-A", "G4-A", "PV3", "mv_urban")
    assert profiles.kinds == ("household", "commercial", "pv", "aggregate")


def test_pairs_of_quarter_hours_across_dst(profiles):
    """Rows are consecutive quarter-hours whatever their local labels: the half-hours around
    27 March 01:45 -> 03:00 CEST and the repeated 30 October 02:00-02:45 are row pairs."""
    spec = importlib.util.find_spec("simbench")
    path = Path(next(iter(spec.submodule_search_locations))) / "networks" / DEFAULT_GRID
    raw = pd.read_csv(path / "LoadProfile.csv", sep=";", usecols=["time", "H0-A_pload"])
    labels = raw["time"].tolist()
    for day in ("27.03.2016 01:30", "30.10.2016 02:00"):
        i = labels.index(day)
        assert i % 2 == 0
        expect = raw["H0-A_pload"].iloc[i : i + 6].to_numpy().reshape(3, 2).mean(axis=1)
        np.testing.assert_allclose(profiles.column("H0-A")[i // 2 : i // 2 + 3], expect)
    # The repeated local hour: two half-hours one hour apart in UTC.
    first = labels.index("30.10.2016 02:00")
    second = labels.index("30.10.2016 02:00", first + 1)
    assert profiles.time[second // 2] - profiles.time[first // 2] == np.timedelta64(60, "m")


def test_pools_and_kinds():
    for name in HOUSEHOLD:
        assert profile_kind(name) == "household"
    for name in COMMERCIAL:
        assert profile_kind(name) == "commercial"
    for name in AGRICULTURAL:
        assert profile_kind(name) == "agricultural"
    assert {profile_kind(n) for n in PV} == {"pv"}
    assert profile_kind("H0-H") == "standard" and profile_kind("G3-M") == "standard"


def test_read_without_importing_simbench():
    read_simbench(names=["PV1"])
    assert "simbench" not in sys.modules and "pandapower" not in sys.modules


def test_unknown_grid_and_profile():
    from jaxvvo.data import DataError

    with pytest.raises(DataError, match="no SimBench grid"):
        read_simbench("nope")
    with pytest.raises(DataError, match="XX-9"):
        read_simbench(names=["XX-9"])
