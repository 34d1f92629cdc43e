"""Episode start settings: drawn from the history at the same time of day, random, compiled."""

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from jaxvvo.env.starts import EPISODE_STARTS, start_settings


def _engine():
    case = SimpleNamespace(
        name="toy",
        regulators=[SimpleNamespace(name="reg1"), SimpleNamespace(name="reg2")],
        capacitors=[SimpleNamespace(name="c1")],
        taps=SimpleNamespace(positions=33),
    )
    return SimpleNamespace(case=case)


def _data_and_frame(days=6, history_days=3):
    time = pd.date_range("2016-01-01", periods=48 * days, freq="30min")
    rows = np.arange(48 * history_days)
    rng = np.random.default_rng(0)
    frame = pd.DataFrame(
        {
            "row": rows,
            "tap.reg1": rng.integers(0, 33, rows.size),
            "tap.reg2": rng.integers(0, 33, rows.size),
            "cap.c1": rng.integers(0, 2, rows.size),
        }
    )
    return SimpleNamespace(time=time.to_numpy()), frame


def test_history_starts_are_controller_settings_at_the_same_half_hour():
    data, frame = _data_and_frame()
    taps, caps = start_settings("history", _engine(), data, frame, seed=1)
    assert taps.shape == (288, 2) and caps.shape == (288, 1)
    assert taps.dtype == np.int32 and caps.dtype == np.int32
    slot = pd.DatetimeIndex(data.time).hour * 2 + pd.DatetimeIndex(data.time).minute // 30
    hist = frame[["tap.reg1", "tap.reg2", "cap.c1"]].to_numpy()
    got = np.concatenate([taps, caps], axis=1)
    for t in range(288):
        same_slot = hist[np.asarray(slot[frame["row"]]) == slot[t]]
        assert (same_slot == got[t]).all(axis=1).any(), t
    # the days are drawn, not copied in order: rows of one half-hour differ between days
    assert len({tuple(got[t]) for t in range(5, 288, 48)}) > 1
    again = start_settings("history", _engine(), data, frame, seed=1)
    np.testing.assert_array_equal(again[0], taps)


def test_random_and_compiled_starts_and_errors():
    data, frame = _data_and_frame()
    taps, caps = start_settings("random", _engine(), data, seed=0)
    assert taps.min() >= 0 and taps.max() <= 32 and set(np.unique(caps)) == {0, 1}
    assert abs(taps.mean() - 16) < 1.5  # uniform over 0..32
    assert start_settings("compiled", _engine(), data) == (None, None)
    assert set(EPISODE_STARTS) == {"history", "random", "compiled"}
    with pytest.raises(ValueError, match="choose one of"):
        start_settings("midnight", _engine(), data)
    with pytest.raises(ValueError, match="need the historical dataset"):
        start_settings("history", _engine(), data)
    with pytest.raises(ValueError, match=r"no column 'cap\.c1'"):
        start_settings("history", _engine(), data, frame.drop(columns="cap.c1"))
    short = frame[frame["row"] % 48 != 7]
    with pytest.raises(ValueError, match="no half-hour at minute 210"):
        start_settings("history", _engine(), data, short)
