"""Readers and bad data: every defect gives an error naming file, column and line, or, with
``repair=True``, a documented and logged repair."""

import logging

import numpy as np
import pandas as pd
import pytest

from jaxvvo.data import DataError, read_csv, read_lcl, resample_mean
from jaxvvo.data.readers import is_lcl, read_table


def _write(path, rows, header="time,load"):
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def _good_rows(n=10, start="2020-01-01 00:00", step="30min", value=lambda i: 1.0 + 0.1 * i):
    t = pd.date_range(start, periods=n, freq=step)
    return [f"{ti:%Y-%m-%d %H:%M},{value(i)}" for i, ti in enumerate(t)]


def test_clean_file_reads(tmp_path):
    p = read_csv(_write(tmp_path / "a.csv", _good_rows()))
    assert p.names == ("load",) and p.kinds == ("load",)
    assert p.step == np.timedelta64(30, "m")
    np.testing.assert_allclose(p.values[:, 0], 1.0 + 0.1 * np.arange(10))
    assert p.time[0] == np.datetime64("2020-01-01T00:00")


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda r: r.__setitem__(3, "2020-13-45 99:00,1.3"), "cannot parse timestamp"),
        (lambda r: r.__setitem__(5, r[5].split(",")[0] + ",abc"), "cannot parse value 'abc'"),
        (lambda r: r.__setitem__(5, r[5].split(",")[0] + ","), "missing value"),
        (lambda r: r.__setitem__(5, r[5].split(",")[0] + ",NaN"), "missing value"),
        (lambda r: r.__setitem__(5, r[5].split(",")[0] + ",-0.4"), "negative load value -0.4"),
        (lambda r: r.__setitem__(5, r[4]), "repeats line 6"),
        (lambda r: r.__setitem__(5, "2019-12-31 00:00,1.5"), "goes back"),
        (lambda r: r.pop(5), "1 missing step(s)"),
        (lambda r: r.__setitem__(5, r[5][:14] + "40,1.5"), "off the regular"),
    ],
)
def test_bad_data_names_file_column_and_line(tmp_path, edit, needle):
    rows = _good_rows()
    edit(rows)
    path = _write(tmp_path / "bad.csv", rows)
    with pytest.raises(DataError) as err:
        read_csv(path)
    msg = str(err.value)
    assert needle in msg
    assert "bad.csv" in msg and "line " in msg
    assert "column 'load'" in msg or "column 'time'" in msg


def test_missing_column_and_empty_file(tmp_path):
    path = _write(tmp_path / "a.csv", _good_rows())
    with pytest.raises(DataError, match="no column 'kw'"):
        read_csv(path, columns=["kw"])
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(DataError, match="empty file"):
        read_csv(tmp_path / "empty.csv")
    with pytest.raises(DataError, match="no such file"):
        read_csv(tmp_path / "nope.csv")


def test_repairs_are_applied_and_logged(tmp_path, caplog):
    rows = _good_rows(12)
    rows[2] = rows[2].split(",")[0] + ",Null"  # missing -> interpolated
    rows[4] = rows[4].split(",")[0] + ",-1"  # negative load -> 0
    del rows[7]  # one missing step -> interpolated
    rows.insert(3, rows[3].split(",")[0] + ",9.0")  # duplicate of row 3 -> averaged
    path = _write(tmp_path / "r.csv", rows)
    with caplog.at_level(logging.WARNING, logger="jaxvvo.data"):
        p = read_csv(path, repair=True)
    v = p.values[:, 0]
    assert v.shape == (12,)
    assert v[2] == pytest.approx(0.5 * (1.1 + (1.3 + 9.0) / 2))
    assert v[3] == pytest.approx((1.3 + 9.0) / 2)
    assert v[4] == 0.0
    assert v[7] == pytest.approx(0.5 * (1.6 + 1.8))
    text = " ".join(p.repairs)
    for needle in ("averaged", "interpolated", "set to 0", "inserted"):
        assert needle in text
    assert len([r for r in caplog.records if r.name == "jaxvvo.data"]) == len(p.repairs)


def test_repair_refuses_long_gaps(tmp_path):
    rows = _good_rows(20)
    del rows[5:11]
    with pytest.raises(DataError, match="longer than max_gap=4"):
        read_csv(_write(tmp_path / "g.csv", rows), repair=True)
    p = read_csv(_write(tmp_path / "g.csv", rows), repair=True, max_gap=6)
    assert p.values.shape == (20, 1)


def test_signed_series_and_separators(tmp_path):
    rows = [r.replace(",", ";") for r in _good_rows(value=lambda i: i - 5.0)]
    path = _write(tmp_path / "s.csv", rows, header="Timestamp;net")
    with pytest.raises(DataError, match="negative load"):
        read_csv(path)
    p = read_csv(path, kinds="other")
    assert p.values[0, 0] == -5.0


def test_local_time_with_daylight_saving(tmp_path):
    """Naive local times across the autumn repeat go back in time as they stand, and with
    their zone become regular UTC."""
    t = pd.date_range("2016-10-30 00:00", periods=12, freq="30min", tz="UTC")
    local = t.tz_convert("Europe/Berlin").tz_localize(None)
    rows = [f"{ti:%Y-%m-%d %H:%M},1" for ti in local]
    path = _write(tmp_path / "dst.csv", rows)
    with pytest.raises(DataError, match="goes back"):
        read_csv(path)
    p = read_csv(path, tz="Europe/Berlin")
    np.testing.assert_array_equal(p.time, t.tz_localize(None).to_numpy())


def test_resample_mean_pairs_aligned_bins(tmp_path):
    rows = _good_rows(9, start="2020-01-01 00:15", step="15min", value=lambda i: float(i))
    p = read_csv(_write(tmp_path / "q.csv", rows))
    r = resample_mean(p, "30min")
    # 00:15 starts mid-bin: dropped; bins 00:30 (1, 2), 01:00 (3, 4), ...; tail 8 dropped
    np.testing.assert_allclose(r.values[:, 0], [1.5, 3.5, 5.5, 7.5])
    assert r.time[0] == np.datetime64("2020-01-01T00:30")
    with pytest.raises(DataError, match="cannot average"):
        resample_mean(r, "15min")


def _lcl(path, rows):
    header = "LCLid,stdorToU,DateTime,KWH/hh (per half hour) "
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def test_lcl_reader(tmp_path):
    rows = []
    t = pd.date_range("2013-01-01", periods=8, freq="30min")
    for hid, off in (("MAC000002", 0), ("MAC000003", 2)):
        for i, ti in enumerate(t[off:]):
            rows.append(f"{hid},Std,{ti:%Y-%m-%d %H:%M:%S}.0000000,{0.1 * (i + 1):.3f}")
    path = _lcl(tmp_path / "block_0.csv", rows)
    assert is_lcl(path)
    p = read_table(path)
    assert p.names == ("MAC000002", "MAC000003") and p.kinds == ("household",) * 2
    assert p.time[0] == np.datetime64("2013-01-01T01:00")  # common period
    np.testing.assert_allclose(p.values[:, 0], 2 * 0.1 * np.arange(3, 9))  # kWh/hh -> kW
    np.testing.assert_allclose(p.values[:, 1], 2 * 0.1 * np.arange(1, 7))
    one = read_lcl(path, households=["MAC000003"])
    assert one.names == ("MAC000003",)
    with pytest.raises(DataError, match="no rows for household"):
        read_lcl(path, households=["MAC999999"])


def test_lcl_null_reading_names_household_and_line(tmp_path):
    t = pd.date_range("2013-01-01", periods=6, freq="30min")
    rows = [f"MAC000002,Std,{ti:%Y-%m-%d %H:%M:%S}.0000000,0.2" for ti in t]
    rows[3] = rows[3].rsplit(",", 1)[0] + ",Null"
    path = _lcl(tmp_path / "block_1.csv", rows)
    with pytest.raises(DataError, match=r"LCLid MAC000002.*line 5: missing value"):
        read_lcl(path)
    p = read_lcl(path, repair=True)
    assert p.values[3, 0] == pytest.approx(0.4)
