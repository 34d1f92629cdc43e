"""The paper's cases: Table I counts, tap range, PV placement, modifications."""

import numpy as np
import pytest
from tolerances import FLOAT64_ULP, NOMINAL_KV_RTOL

from jaxvvo.grid.cases import CASES, IEEE8500_PV_BUSES, TapRange, get_case, spread_pv_buses
from jaxvvo.grid.feeders import resolve_feeder
from jaxvvo.grid.opendss import OpenDSSCase, new_engine


def test_tap_range_is_the_papers():
    taps = TapRange()
    ratios = np.array([taps.ratio(k) for k in range(taps.positions)])
    np.testing.assert_allclose(ratios, 1 + (np.arange(33) - 16) * 0.00625, rtol=0, atol=FLOAT64_ULP)
    assert taps.position(1.0) == 16 and taps.position(0.9) == 0 and taps.position(1.1) == 32
    assert taps.position(1.3) == 32 and taps.position(1.0 + 0.00625 * 0.4) == 16


def test_pv_units_are_the_papers():
    for case in CASES.values():
        assert all(pv.kw_rated == 500.0 and pv.kva_rated == 550.0 for pv in case.pvs)
        assert (case.v_min, case.v_max) == (0.95, 1.05)
    assert [pv.bus for pv in CASES["ieee13"].pvs] == ["634", "680", "684"]
    assert [pv.bus for pv in CASES["ieee123"].pvs] == [
        "32",
        "41",
        "50",
        "57",
        "71",
        "83",
        "88",
        "110",
    ]
    pv = CASES["ieee13"].pvs[0]
    assert pv.q_limit(500.0) == pytest.approx(np.sqrt(550**2 - 500**2), rel=FLOAT64_ULP)


def _check_counts(engine):
    case = engine.case
    assert len(set(engine.load_buses)) == case.counts.loads
    assert len(case.regulators) == case.counts.regulators
    assert len(case.capacitors) == case.counts.capacitors
    assert len(case.pvs) == case.counts.inverters


def test_ieee13_counts_on_builtin():
    _check_counts(OpenDSSCase(get_case("builtin:ieee13")))


@pytest.mark.parametrize("name", ["ieee13", "ieee123", "ieee8500"])
def test_table_one_counts(feeders, name):
    _check_counts(OpenDSSCase(name))


def test_ieee123_regulator4_is_ganged(feeders):
    engine = OpenDSSCase("ieee123")
    dss = engine.dss
    dss.Transformers.Name("reg4")
    assert dss.Transformers.NumWindings() == 2 and dss.CktElement.NumPhases() == 3
    dss.RegControls.Name("creg4")
    assert (dss.RegControls.ForwardR(), dss.RegControls.ForwardX()) == (0.6, 1.3)
    enabled = []
    i = dss.RegControls.First()
    while i:
        enabled.append(dss.RegControls.Name().lower())
        i = dss.RegControls.Next()
    assert enabled == ["creg1a", "creg2a", "creg3a", "creg3c", "creg4"]


def test_ieee8500_pv_buses_follow_the_documented_rule(feeders):
    dss = new_engine()
    for command in resolve_feeder("ieee8500").commands():
        dss.Text.Command(command)
    assert spread_pv_buses(dss, 20) == IEEE8500_PV_BUSES
    for bus in IEEE8500_PV_BUSES:
        dss.Circuit.SetActiveBus(bus)
        assert sorted(dss.Bus.Nodes()) == [1, 2, 3]
        assert dss.Bus.kVBase() == pytest.approx(12.47 / np.sqrt(3), rel=NOMINAL_KV_RTOL)
