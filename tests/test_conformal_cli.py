"""``jaxvvo conformal`` on CSV files it has never seen: JSON contract, bad data, repair, LCL
layout, PV daylight coverage, plots."""

import json

import numpy as np
import pandas as pd
import pytest

from jaxvvo.cli import main

DAYS = 30


def _series(kind, seed=0):
    rng = np.random.default_rng(seed)
    n = DAYS * 48
    phase = 2 * np.pi * (np.arange(n) % 48) / 48
    if kind == "pv":
        return np.clip(np.sin(phase - np.pi / 2), 0, None) * (300 + 40 * rng.normal(size=n))
    return 50 + 20 * np.sin(phase) + 5 * rng.normal(size=n)


def _csv(path, column="load", kind="load", seed=0):
    t = pd.date_range("2022-05-01", periods=DAYS * 48, freq="30min")
    v = np.clip(_series(kind, seed), 0, None)
    pd.DataFrame({"timestamp": t.strftime("%Y-%m-%d %H:%M"), column: v}).to_csv(path, index=False)
    return path


def _last_json(capsys):
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1]), out


def test_csv_json_contract(tmp_path, capsys):
    path = _csv(tmp_path / "feeder.csv")
    assert main(["conformal", "--csv", str(path), "--column", "load", "--json"]) == 0
    res, lines = _last_json(capsys)
    n = DAYS * 48
    assert res["n_test"] == n - round(0.7 * n)
    assert {"coverage", "mean_width", "n_test"} <= set(res)
    assert 0.85 <= res["coverage"] <= 1.0
    # Gaussian noise sd 5: a 95 % interval is about 2 x 1.96 x 5 wide.
    assert 12 < res["mean_width"] < 40
    assert len(res["coverage_by_hour"]) == 24
    assert any("coverage" in line for line in lines[:-1])


def test_bad_csv_exits_2_naming_the_line_and_repair_fixes_it(tmp_path, capsys):
    path = _csv(tmp_path / "bad.csv")
    lines = path.read_text().splitlines()
    lines[100] = lines[100].split(",")[0] + ",oops"
    path.write_text("\n".join(lines) + "\n")
    assert main(["conformal", "--csv", str(path), "--column", "load"]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "line 101" in err and "'oops'" in err
    assert main(["conformal", "--csv", str(path), "--column", "load", "--repair", "--json"]) == 0
    res, _ = _last_json(capsys)
    assert res["repairs"] and "line 101" in res["repairs"][0]
    assert main(["conformal", "--csv", str(path), "--column", "nope"]) == 2


def test_pv_column_gets_daylight_coverage_and_a_plot(tmp_path, capsys):
    path = _csv(tmp_path / "site.csv", column="pv_kw", kind="pv")
    png = tmp_path / "pv.png"
    assert (
        main(["conformal", "--csv", str(path), "--column", "pv_kw", "--plot", str(png), "--json"])
        == 0
    )
    res, _ = _last_json(capsys)
    assert res["kind"] == "pv" and res["n_test_daylight"] < res["n_test"]
    assert res["coverage_daylight"] >= 0.85
    assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"


def test_lcl_file(tmp_path, capsys):
    t = pd.date_range("2013-01-01", periods=DAYS * 48, freq="30min")
    rows = ["LCLid,stdorToU,DateTime,KWH/hh (per half hour) "]
    for hid, seed in (("MAC000010", 1), ("MAC000011", 2)):
        v = _series("load", seed) / 200
        rows += [f"{hid},Std,{ti:%Y-%m-%d %H:%M:%S}.0000000,{x:.4f}" for ti, x in zip(t, v)]
    path = tmp_path / "block.csv"
    path.write_text("\n".join(rows) + "\n")
    assert main(["conformal", "--csv", str(path)]) == 2  # two households: pick one
    assert "--column" in capsys.readouterr().err
    assert main(["conformal", "--csv", str(path), "--column", "MAC000011", "--json"]) == 0
    res, _ = _last_json(capsys)
    assert res["series"] == "MAC000011" and 0.85 <= res["coverage"] <= 1.0


@pytest.mark.parametrize("args", [["--alpha", "1.5"], ["--train-frac", "1.0"]])
def test_bad_arguments(tmp_path, capsys, args):
    path = _csv(tmp_path / "a.csv")
    assert main(["conformal", "--csv", str(path), "--column", "load", *args]) == 2
    assert "must lie in" in capsys.readouterr().err
