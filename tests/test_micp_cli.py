"""``jaxvvo micp`` and its half-hour source, on the built-in IEEE 13-node case."""

import json

import numpy as np
import pytest
from tolerances import IEEE13_VERDICT_LOSS_PCT, KW_ROUNDING

from jaxvvo.cli import main
from jaxvvo.data import synthetic_series
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.micp.series import half_hour_series


def test_synthetic_series_is_the_data_package_one():
    engine = OpenDSSCase("builtin:ieee13")
    s = half_hour_series(engine, source="synthetic", days=10)
    ref = synthetic_series(engine, days=10)
    np.testing.assert_array_equal(s.load_kw, ref.load_kw)
    np.testing.assert_array_equal(s.pv_kw_hat, ref.pv_kw_hat)
    assert s.load_kw.shape == (480, len(engine.loads)) and s.pv_kw.shape == (480, 3)
    assert s.split.train == (96, 364) and s.split.test == (364, 480)
    np.testing.assert_allclose(np.diff(s.hours), 0.5)
    assert np.all(s.pv_kw[(s.hours % 24 <= 6) | (s.hours % 24 >= 18)] < KW_ROUNDING)  # night
    with pytest.raises(ValueError, match="unknown"):
        half_hour_series(engine, source="london")


def test_profile_series_is_the_case_series(ieee13_series):
    engine = OpenDSSCase("builtin:ieee13")
    s = half_hour_series(engine)
    np.testing.assert_array_equal(s.load_kw, np.asarray(ieee13_series.load_kw))
    np.testing.assert_array_equal(s.pv_kw_hat, np.asarray(ieee13_series.pv_kw_hat))
    assert s.split == ieee13_series.split
    assert s.hours[1] - s.hours[0] == pytest.approx(0.5) and "EnbPI" in s.source


def test_cli_json_on_the_test_split(capsys, tmp_path):
    rc = main(
        [
            "micp",
            "builtin:ieee13",
            "--steps",
            "3",
            "--method",
            "rrf",
            "--series",
            "synthetic",
            "--json",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["split"] == "test" and "synthetic" in out["source"]
    assert [p["step"] for p in out["steps"]] == [364, 365, 366]
    m = out["metrics"]
    assert m["steps"] == 3 and m["vvr_pct"] == 0.0 and m["fallback_steps"] == 0
    assert 0.95 <= m["v_min_pu"] <= m["v_mean_pu"] <= m["v_max_pu"] <= 1.05
    for p in out["steps"]:
        assert p["mode"] == "hard" and 0 <= min(p["taps"]) and max(p["taps"]) <= 32
        assert p["exact_loss_kw"] > 0 and abs(p["loss_error_pct"]) < IEEE13_VERDICT_LOSS_PCT
        # planned on the forecasts: the verdict's injections are not the planned ones
        assert p["planned_exact_loss_kw"] != p["exact_loss_kw"]
    assert out["plan"] == "forecast" and out["judge"] == "opendss"
    assert {f.name for f in tmp_path.iterdir()} == {"metrics.csv", "steps.csv", "micp_ieee13.png"}


def test_cli_oracle_plan_with_the_surrogate_judge(capsys):
    pytest.importorskip("powerflow")
    args = ["micp", "builtin:ieee13", "--steps", "2", "--method", "rrf", "--series", "synthetic"]
    rc = main([*args, "--plan", "actual", "--judge", "surrogate", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["plan"] == "actual" and out["judge"] == "surrogate"
    for p in out["steps"]:  # one judgement: the planned injections are the actual ones
        assert p["planned_exact_loss_kw"] == p["exact_loss_kw"]
        assert p["planned_violations"] == p["violations"]
    assert out["metrics"]["vvr_planned_pct"] == out["metrics"]["vvr_pct"]


def test_cli_rejects_bad_input(capsys):
    assert main(["micp", "builtin:ieee13", "--steps", "0"]) == 2
    assert "--steps" in capsys.readouterr().err
    assert main(["micp", "no_such_feeder_xyz"]) == 2
