"""``jaxvvo crosscheck``: exit status and its JSON line."""

import json

from tolerances import SURROGATE_LOSS_RTOL, SURROGATE_PU

from jaxvvo.cli import main
from jaxvvo.grid import crosscheck as cc

KEYS = {"max_dv_pu", "max_loss_rel_err", "scenarios", "converged_frac"}


def _last_json(capsys):
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


def test_crosscheck_ieee13_passes(feeders, capsys):
    assert main(["crosscheck", "ieee13", "--scenarios", "3", "--seed", "4", "--json"]) == 0
    s = _last_json(capsys)
    assert KEYS <= set(s)
    assert s["scenarios"] == 3
    assert s["converged_frac"] == 1.0
    assert s["max_dv_pu"] <= SURROGATE_PU
    assert s["max_loss_rel_err"] <= SURROGATE_LOSS_RTOL


def test_crosscheck_any_dss_file_and_failing_tolerance(feeders, capsys, monkeypatch):
    path = str(feeders / "4Bus-GrdYD-Bal" / "4Bus-GrdYD-Bal.DSS")
    assert main(["crosscheck", path, "--scenarios", "2", "--json"]) == 0
    assert _last_json(capsys)["max_dv_pu"] <= SURROGATE_PU
    monkeypatch.setitem(cc.TOLERANCES, "float64", (1e-16, 1e-16))
    assert main(["crosscheck", path, "--scenarios", "2", "--json"]) == 1
    assert _last_json(capsys)["passed"] is False


def test_crosscheck_bad_input_exits_2(capsys):
    assert main(["crosscheck", "no-such-feeder"]) == 2
    assert "no-such-feeder" in capsys.readouterr().err
