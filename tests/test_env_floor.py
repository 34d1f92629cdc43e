"""The searched VVR floor (:mod:`jaxvvo.env.floor`) against OpenDSS, setting by setting.

The built-in 13-bus case with its limits tightened to 0.98/1.02 pu (so that some rows need
violations and few settings reach the least count) on a synthetic series: the grid search's
count at each row is the count OpenDSS gives at the setting it returns and no more than OpenDSS
gives at other settings; the coordinate search lands between the grid and its start.
"""

import dataclasses

import numpy as np
import pytest
from tolerances import SURROGATE_F32_PU

from jaxvvo.data import synthetic_series
from jaxvvo.env import FloorResult, action_grid, floor_counts, grid_size
from jaxvvo.env.spaces import inverter_kvar
from jaxvvo.grid.cases import get_case
from jaxvvo.grid.opendss import OpenDSSCase, Scenario
from jaxvvo.metrics import violation_counts

#: Rows of the synthetic series' third day; at 132 and 136 the grid's least count (6 and 5) is
#: reached by 2 and 3 of its 1188 settings (measured).
ROWS = (96, 104, 112, 120, 128, 132, 136, 140)
#: Counts are compared only where OpenDSS puts no monitored voltage this close to a limit: there
#: the float32 power flow (within SURROGATE_F32_PU of OpenDSS) is on the same side.
EDGE_PU = 10 * SURROGATE_F32_PU


@pytest.fixture(scope="module")
def tight():
    case = dataclasses.replace(get_case("builtin:ieee13"), v_min=0.98, v_max=1.02)
    engine = OpenDSSCase(case)
    return engine, synthetic_series(engine, days=3)


@pytest.fixture(scope="module")
def grid(tight):
    engine, data = tight
    return floor_counts(engine, data, ROWS, search="auto")


def _opendss_count(engine, data, row, x):
    """(violations, distance of the nearest monitored voltage to a limit) at setting ``x``."""
    case = engine.case
    R, C = len(case.regulators), len(case.capacitors)
    x = np.asarray(x, float)
    pv_kw = np.asarray(data.pv_kw, float)[row]
    kva = np.array([pv.kva_rated for pv in case.pvs])
    s = Scenario(
        np.asarray(data.load_kw, float)[row], np.asarray(data.load_kvar, float)[row], pv_kw,
        np.asarray(inverter_kvar(x[R + C :], pv_kw, kva)),
        x[:R].astype(np.int32), x[R : R + C].astype(np.int32),
    )  # fmt: skip
    r = engine.solve(s)
    assert r.converged
    mon = np.asarray(engine.monitored, bool)
    v = r.vpu[mon]
    edge = np.min(np.minimum(np.abs(v - case.v_min), np.abs(v - case.v_max)))
    return int(violation_counts(r.vpu, mon, v_min=case.v_min, v_max=case.v_max)), edge


def test_grid_floor_is_the_least_count_of_opendss_solves(tight, grid):
    engine, data = tight
    assert isinstance(grid, FloorResult) and grid.search == "grid"
    assert grid.actions == grid_size(engine.case) == 1188
    assert grid.counts.shape == (len(ROWS),) and grid.settings.shape == (len(ROWS), 6)
    assert grid.counts.max() > 0  # the tightened limits leave rows that need violations
    every = np.asarray(action_grid(engine.case))
    others = every[[0, 400, 777, 1187]]  # a few settings the search also tried
    compared = 0
    for i, row in enumerate(ROWS):
        assert (every == grid.settings[i]).all(axis=1).any()  # the argmin is a grid setting
        n, edge = _opendss_count(engine, data, row, grid.settings[i])
        if edge > EDGE_PU:
            assert n == grid.counts[i], row
            compared += 1
        for x in others:
            n, edge = _opendss_count(engine, data, row, x)
            if edge > EDGE_PU:
                assert n >= grid.counts[i], (row, x)
    assert compared >= len(ROWS) - 1


def test_coordinate_search_lies_between_the_grid_and_its_start(tight, grid):
    engine, data = tight
    case = engine.case
    neutral = np.array([case.taps.position(1.0), 1, 1, 0, 0, 0], np.float32)
    x0 = np.tile(neutral, (len(ROWS), 1))
    x0[[1, 4]] = grid.settings[[1, 4]]  # two rows start at the grid's best
    start = (x0[:, :1], x0[:, 1:3], x0[:, 3:])
    found = floor_counts(engine, data, ROWS, search="auto", max_grid=1000, start=start)
    assert found.search == "coordinate"
    assert grid_size(case) > 1000
    every = np.asarray(action_grid(case))
    for i, row in enumerate(ROWS):
        n_start, edge_start = _opendss_count(engine, data, row, x0[i])
        n_found, edge_found = _opendss_count(engine, data, row, found.settings[i])
        if edge_found > EDGE_PU:  # the setting it returns gives its count
            assert n_found == found.counts[i], row
        if edge_start > EDGE_PU:
            assert found.counts[i] <= n_start, row
        if found.counts[i] < grid.counts[i]:  # possible only off the grid (inverters apart)
            assert not (every == found.settings[i]).all(axis=1).any(), row
    assert (found.counts[[1, 4]] <= grid.counts[[1, 4]]).all()
    # From the neutral start it reaches the grid's count where few settings do.
    assert (found.counts[[5, 6]] == grid.counts[[5, 6]]).all()
    assert (found.counts >= grid.counts).all()  # as measured here (not a theorem: see above)
    assert 1 < found.actions <= 3 * (1 + 99 + 4 + 9)


def test_bad_options_raise_clear_errors(tight):
    engine, data = tight
    with pytest.raises(ValueError, match="floor search 'exhaustive'"):
        floor_counts(engine, data, ROWS, search="exhaustive")
    with pytest.raises(ValueError, match="1188 settings"):
        floor_counts(engine, data, ROWS, search="grid", max_grid=1000)
    with pytest.raises(ValueError, match=r"start taps .* shape \(2, 2\)"):
        floor_counts(engine, data, ROWS, search="coordinate", start=(np.zeros((2, 2)), [1, 1]))
    with pytest.raises(ValueError, match="start taps"):
        floor_counts(engine, data, ROWS, search="coordinate", start=([40], [1, 1]))
    with pytest.raises(ValueError, match="passes"):
        floor_counts(engine, data, ROWS, search="coordinate", passes=0)
