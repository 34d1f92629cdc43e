"""Network extraction: the arrays read from OpenDSS reproduce OpenDSS's own solution.

The reference here is independent of the sweep: the extracted admittances are assembled into
one sparse nodal matrix and the load models iterated with a sparse LU (no tree, no two-ports).
"""

import numpy as np
import pytest
from pf_reference import arrays, reference_solve
from tolerances import EXTRACT_RTOL, REFERENCE_LU_PU

from jaxvvo.grid.crosscheck import random_scenarios
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.grid.surrogate import powerflow_network
from powerflow import UnsupportedElementError


@pytest.mark.parametrize(
    "spec", ["ieee13", "ieee123", "4Bus-YD-Bal/4Bus-YD-Bal.DSS", "4Bus-DY-Bal/4Bus-DY-Bal.DSS"]
)
def test_extracted_network_reproduces_opendss(feeders, spec):
    engine = OpenDSSCase(spec if spec.startswith("ieee") else str(feeders / spec))
    fa = arrays(engine)
    rng = np.random.default_rng(3)
    for s in random_scenarios(engine, 3, rng):
        ref = engine.solve(s)
        v = reference_solve(fa, s, engine.case.taps.ratio(np.asarray(s.taps)))
        assert np.max(np.abs(v - ref.voltages) / (fa.node_kv * 1e3)) < REFERENCE_LU_PU


def test_regulator_admittance_is_rational_in_the_tap(feeders):
    engine = OpenDSSCase("ieee13")
    fa = arrays(engine)
    (branch,) = [b for b in fa.branches if b[3]]
    dss = engine.dss
    t = 1.03125
    for name in ("reg1", "reg2", "reg3"):
        dss.Transformers.Name(name)
        dss.Transformers.Wdg(2)
        dss.Transformers.Tap(t)
    dss.Solution.BuildYMatrix(0, 0)
    model = branch[2] + sum(term.y1 / t + term.y2 / t**2 for term in branch[3])
    # the three single-phase units on phases 1-3 between 650 and rg60, as OpenDSS builds them
    direct = np.zeros((6, 6), complex)
    bus = {b: i for i, b in enumerate(fa.bus_names)}
    a = branch[0]
    for k, name in enumerate(("reg1", "reg2", "reg3")):
        dss.Circuit.SetActiveElement(f"Transformer.{name}")
        y = np.asarray(dss.CktElement.YPrim())
        y = (y[0::2] + 1j * y[1::2]).reshape(4, 4)
        nodes = [bus[x.split(".")[0].lower()] for x in dss.CktElement.BusNames()]
        # conductors: (bus1 phase, bus1 neutral=ground, bus2 phase, bus2 neutral=ground)
        idx = [k if nodes[0] == a else 3 + k, k if nodes[1] == a else 3 + k]
        direct[np.ix_(idx, idx)] += y[np.ix_([0, 2], [0, 2])]
    assert np.max(np.abs(model - direct)) <= EXTRACT_RTOL * np.max(np.abs(direct))


def test_capacitor_unit_admittance_matches_its_rating(feeders):
    engine = OpenDSSCase("ieee13")
    fa = arrays(engine)
    unit = [c.name for c in engine.case.capacitors].index("cap1")
    bus = list(fa.bus_names).index("675")
    b = np.diag(fa.cap_delta[unit, bus]).imag
    kv = 4.16 / np.sqrt(3.0)
    np.testing.assert_allclose(b, 200.0 / (kv * kv) * 1e-3, rtol=EXTRACT_RTOL)  # 600 kvar, 3 phases


def _tiny(tmp_path, body):
    path = tmp_path / "tiny.dss"
    path.write_text(
        "Clear\nNew Circuit.tiny basekv=12.47 pu=1.0 phases=3 bus1=src MVAsc3=2000\n"
        "New Line.l1 bus1=src bus2=b1 phases=3 r1=0.1 x1=0.3 r0=0.3 x0=0.9 length=1 units=km\n"
        + body
        + "\nSet VoltageBases=[12.47]\nCalcVoltageBases\n"
    )
    return str(path)


@pytest.mark.parametrize(
    ("body", "names"),
    [
        (
            "New PVSystem.pv1 bus1=b1 phases=3 kV=12.47 kVA=100 Pmpp=100\n"
            "New InvControl.ic1 mode=voltvar",
            "InvControl.ic1",
        ),
        ("New Load.zip bus1=b1 phases=3 kV=12.47 kW=100 kvar=30 model=8", "Load.zip: load model 8"),
        (
            "New Line.l2 bus1=b1 bus2=b2 phases=3 r1=0.1 x1=0.3 length=1 units=km\n"
            "New Line.l3 bus1=b2 bus2=src phases=3 r1=0.1 x1=0.3 length=1 units=km",
            "closes a loop",
        ),
        (
            "New Line.n1 bus1=b1.1.2.3.4 bus2=b2.1.2.3.4 phases=4 r1=0.1 x1=0.3 length=1\n"
            "New Load.l1 bus1=b2.1.2.3.4 phases=3 kV=12.47 kW=100 kvar=30",
            "node 4",
        ),
    ],
)
def test_unsupported_elements_are_named(tmp_path, body, names):

    engine = OpenDSSCase(_tiny(tmp_path, body))
    with pytest.raises(UnsupportedElementError, match=names.replace(".", r"\.")):
        powerflow_network(engine)
