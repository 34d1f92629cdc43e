"""Feeder resolution: names, paths, the built-in 13-node case and the errors."""

import pytest

from jaxvvo.grid.feeders import FEEDERS_ENV, KNOWN_FEEDERS, FeederNotFoundError, resolve_feeder
from jaxvvo.grid.opendss import FeederCompileError, OpenDSSCase


def test_known_names_resolve_under_the_folder(feeders):
    for name, rel in KNOWN_FEEDERS.items():
        feeder = resolve_feeder(name)
        assert feeder.master == (feeders / rel).resolve()
        assert feeder.name == name


def test_ieee13_falls_back_to_builtin_without_folder(monkeypatch):
    monkeypatch.delenv(FEEDERS_ENV, raising=False)
    feeder = resolve_feeder("ieee13")
    assert feeder.builtin and feeder.master is None
    assert resolve_feeder("builtin:ieee13").builtin


def test_missing_variable_says_where_and_how(monkeypatch):
    monkeypatch.delenv(FEEDERS_ENV, raising=False)
    with pytest.raises(FeederNotFoundError) as err:
        resolve_feeder("ieee123")
    text = str(err.value)
    assert FEEDERS_ENV in text and "123Bus/IEEE123Master.dss" in text and "OpenDSS" in text


def test_missing_folder_names_the_path(monkeypatch, tmp_path):
    missing = tmp_path / "nowhere"
    monkeypatch.setenv(FEEDERS_ENV, str(missing))
    with pytest.raises(FeederNotFoundError) as err:
        resolve_feeder("ieee8500")
    assert str(missing) in str(err.value) and "does not exist" in str(err.value)


def test_folder_without_the_file(monkeypatch, tmp_path):
    monkeypatch.setenv(FEEDERS_ENV, str(tmp_path))
    with pytest.raises(FeederNotFoundError) as err:
        resolve_feeder("ieee8500")
    assert str(tmp_path / "8500-Node" / "Master.dss") in str(err.value)


def test_bad_paths(tmp_path):
    with pytest.raises(FeederNotFoundError, match="neither a known feeder"):
        resolve_feeder("ieee999")
    missing = tmp_path / "absent.dss"
    with pytest.raises(FeederNotFoundError, match=str(missing)):
        resolve_feeder(missing)


def test_malformed_dss_file_names_the_file(tmp_path):
    bad = tmp_path / "broken.dss"
    bad.write_text(
        "Clear\nNew Circuit.broken basekv=12.47\nNew Line.l1 bus1=sourcebus bus2=b2 "
        "linecode=nosuchcode length=1\n"
    )
    with pytest.raises(FeederCompileError) as err:
        OpenDSSCase(str(bad))
    assert str(bad) in str(err.value) and "nosuchcode" in str(err.value).lower()


def test_dss_file_without_circuit(tmp_path):
    empty = tmp_path / "empty.dss"
    empty.write_text("! nothing here\n")
    with pytest.raises(FeederCompileError, match="no circuit"):
        OpenDSSCase(str(empty))


def test_any_dss_path_gives_a_generic_case(feeders):
    engine = OpenDSSCase(str(feeders / "4Bus-DY-Bal" / "4Bus-DY-Bal.DSS"))
    result = engine.solve(engine.default_scenario())
    assert result.converged
    assert engine.case.pvs == () and engine.case.regulators == ()
    assert len(engine.nodes) == len(result.vpu) == 12
