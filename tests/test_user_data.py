"""The user's own load and PV files: :func:`jaxvvo.data.user_profiles`, the case series built
from them, and the ``--profiles`` / ``--pv-profiles`` flags of ``train`` / ``evaluate`` (training
stubbed: tests/train_stub.py)."""

import json

import numpy as np
import pandas as pd
import pytest
from train_stub import Stop, stub_training

import jaxvvo.cli.train as tc
from jaxvvo.cli import main
from jaxvvo.data import DataError, Profiles, build_case_series, to_half_hours, user_profiles

DAYS = 60  # 1440 h: the lags, 1000 h of history, then training and test
KW = (2.0, 5.0, 11.0)


def _write(folder):
    t = pd.date_range("2021-03-01", periods=DAYS * 24, freq="h")
    h = t.hour.to_numpy()
    rng = np.random.default_rng(0)
    daily = 1.0 + 0.5 * np.sin(2 * np.pi * (h - 6) / 24)
    loads = pd.DataFrame({"timestamp": t.strftime("%Y-%m-%d %H:%M")})
    for i, kw in enumerate(KW):
        loads[f"cust{i}"] = kw * daily * (1 + 0.1 * rng.random(len(t)))
    pv = pd.DataFrame({"time": t.strftime("%Y-%m-%dT%H:%M")})
    pv["pv_a"] = 800 * np.clip(np.sin(np.pi * (h - 6) / 12), 0, None)
    pv["pv_b"] = 600 * np.clip(np.sin(np.pi * (h - 7) / 12), 0, None)
    loads.to_csv(folder / "loads.csv", index=False)
    pv.to_csv(folder / "pv.csv", index=False)
    return loads, pv


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("user")
    loads, pv = _write(folder)
    return folder, loads, pv


def test_user_profiles_half_hours_and_pv_per_unit(files):
    folder, loads, pv = files
    p = user_profiles(folder / "loads.csv", folder / "pv.csv")
    assert p.names == ("cust0", "cust1", "cust2", "pv_a", "pv_b")
    assert p.kinds == ("load",) * 3 + ("pv",) * 2
    assert p.step == np.timedelta64(30, "m")
    assert p.values.shape == (DAYS * 48, 5)
    # an hourly value holds over both its half-hours
    np.testing.assert_allclose(p.column("cust1"), np.repeat(loads["cust1"], 2), rtol=1e-14)
    np.testing.assert_allclose(p.values[:, 3:].max(axis=0), 1.0)
    np.testing.assert_allclose(p.column("pv_b"), np.repeat(pv["pv_b"] / 600.0, 2))
    # without a PV file: SimBench's PV1..PV8 on the loads' time axis
    q = user_profiles(folder / "loads.csv")
    assert q.names[3:] == tuple(f"PV{k}" for k in range(1, 9)) and set(q.kinds[3:]) == {"pv"}
    np.testing.assert_array_equal(q.time, p.time)
    assert 0.0 <= q.values[:, 3:].min() and q.values[:, 3:].max() <= 1.0


def test_to_half_hours_averages_finer_steps():
    t = np.datetime64("2021-01-01T00:00", "ns") + np.arange(8) * np.timedelta64(15, "m")
    p = Profiles(t, np.arange(8.0)[:, None], ("a",), ("load",))
    np.testing.assert_array_equal(to_half_hours(p).values[:, 0], [0.5, 2.5, 4.5, 6.5])
    odd = Profiles(t[::3][:3], np.ones((3, 1)), ("a",), ("load",), source="f.csv")
    with pytest.raises(DataError, match=r"f\.csv"):
        to_half_hours(odd)  # 45 min


def test_case_series_from_user_files(files, tmp_path):
    folder, loads, _ = files
    p = user_profiles(folder / "loads.csv", folder / "pv.csv")
    s = build_case_series("ieee13", p, loads="single-mean", cache_dir=tmp_path)
    start = DAYS * 48 - s.profile.shape[0]
    assert s.profile_names == ("cust0", "cust1", "cust2")  # 15 loads cycle over 3 columns
    assert sorted(np.bincount(s.load_profile)) == [5, 5, 5]
    assert s.pv_profile_names and set(s.pv_profile_names) <= {"pv_a", "pv_b"}
    # single-mean: over the whole data each load averages its snapshot kW times the
    # case's load scale (0.5 on ieee13)
    kw = np.asarray(s.load_kw)
    for j, name in enumerate(s.profile_names):
        col = np.repeat(loads[name].to_numpy(), 2)
        for load in np.flatnonzero(s.load_profile == j):
            np.testing.assert_allclose(
                kw[:, load], s.load_kw_base[load] * col[start:] / col.mean(), rtol=1e-12
            )
    from jaxvvo.grid.opendss import OpenDSSCase

    np.testing.assert_allclose(s.load_kw_base, 0.5 * OpenDSSCase("ieee13").load_kw0)
    np.testing.assert_allclose(s.pv, np.asarray(s.pv).clip(0, 1))


@pytest.fixture
def stubbed(monkeypatch):
    """The CLI's train_run / evaluate_run with training stubbed (tests/train_stub.py), its setup
    the default of both; returns what the setup was given."""
    setup, calls = stub_training(monkeypatch)
    monkeypatch.setitem(tc.train_run.__kwdefaults__, "setup_fn", setup)
    monkeypatch.setitem(tc.evaluate_run.__kwdefaults__, "setup_fn", setup)
    return calls


def test_train_stores_the_data_options_and_evaluate_reads_them(files, stubbed, tmp_path,
                                                               monkeypatch):  # fmt: skip
    folder, _, _ = files
    monkeypatch.chdir(folder)  # relative paths are stored absolute
    out = tmp_path / "run"
    argv = ["train", "ieee13", "--profiles", "loads.csv", "--pv-profiles", "pv.csv"]
    assert main([*argv, "--steps", "50", "--seeds", "1", "--out", str(out), "--quiet"]) == 0
    data = json.loads((out / "run.json").read_text())["data"]
    assert data == {
        "profiles": str(folder / "loads.csv"),
        "pv_profiles": str(folder / "pv.csv"),
        "time_column": None,
    }
    given = stubbed[0]["profiles"]
    assert isinstance(given, Profiles) and given.names == (
        "cust0",
        "cust1",
        "cust2",
        "pv_a",
        "pv_b",
    )
    with pytest.raises(Stop):
        main(["evaluate", str(out), "--quiet"])
    np.testing.assert_array_equal(stubbed[1]["profiles"].values, given.values)
    # evaluate --profiles overrides the run's options (here: SimBench's PV)
    stubbed.pop()
    with pytest.raises(Stop):
        main(["evaluate", str(out), "--profiles", "loads.csv", "--quiet"])
    assert stubbed[1]["profiles"].names[3:] == tuple(f"PV{k}" for k in range(1, 9))


def test_runs_without_data_options_keep_simbench(stubbed, tmp_path):
    out = tmp_path / "run"
    assert main(["train", "ieee13", "--steps", "5", "--seeds", "1", "--out", str(out)]) == 0
    assert "data" not in json.loads((out / "run.json").read_text())
    assert stubbed == [{}]
    with pytest.raises(Stop):
        main(["evaluate", str(out), "--quiet"])
    assert stubbed[1] == {}


def test_bad_file_exits_2_naming_file_column_and_line(files, stubbed, tmp_path, capsys):
    folder, _, _ = files
    lines = (folder / "loads.csv").read_text().splitlines()
    lines[5] = lines[5].rsplit(",", 1)[0] + ",abc"
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    out = str(tmp_path / "run")
    assert main(["train", "ieee13", "--profiles", str(bad), "--out", out, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "'cust2'" in err and "line 6" in err
    assert main(["train", "ieee13", "--profiles", str(tmp_path / "none.csv"), "--out", out]) == 2
    assert "none.csv: no such file" in capsys.readouterr().err
    assert main(["train", "ieee13", "--pv-profiles", str(bad), "--out", out]) == 2
    assert "need --profiles" in capsys.readouterr().err
    assert stubbed == []
