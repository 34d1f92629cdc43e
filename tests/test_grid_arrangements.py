"""Arrangements of real feeders on circuits of our own: an open-delta pair of single-phase
regulators beside a jumper (solved exactly with its taps held, refused with a reason when a
case controls them), a feeder whose scripts make OpenDSS write a file, and elements the power
flow refuses by name."""

import numpy as np
import pytest
from dss_circuits import write_circuit
from tolerances import REGIME_LOSS_RTOL, REGIME_PU

import powerflow as pf
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network

HEAD = """Clear
New Circuit.{name} basekv=12.47 pu=1.02 phases=3 bus1=src MVAsc3=200 MVAsc1=180
New Line.l0 bus1=src bus2=u phases=3 r1=0.3 x1=0.6 r0=0.9 x0=1.8 c1=0 c0=0 length=1
"""
#: Two line-to-line regulators (phases 1-2 and 3-2) and a jumper on phase 2.
OPEN_DELTA = """New Transformer.od1 phases=1 windings=2 buses=[u.1.2 d.1.2] kvs=[12.47 12.47]
~ kvas=[2000 2000] xhl=0.5 %loadloss=0.02 taps=[1.0 1.025]
New Transformer.od2 phases=1 windings=2 buses=[u.3.2 d.3.2] kvs=[12.47 12.47]
~ kvas=[2000 2000] xhl=0.5 %loadloss=0.02 taps=[1.0 0.99375]
New Line.jumper bus1=u.2 bus2=d.2 phases=1 switch=y
New Line.l1 bus1=d bus2=e phases=3 r1=0.2 x1=0.4 r0=0.6 x0=1.2 c1=0 c0=0 length=1
New Load.ld bus1=e phases=3 conn=delta kV=12.47 kW=1500 kvar=600 model=1
New Load.ly bus1=e.1 phases=1 conn=wye kV=7.2 kW=300 kvar=100 model=4
"""


def _write(tmp_path, name, *parts):
    return write_circuit(tmp_path, name, HEAD, *parts)


def test_open_delta_with_held_taps_matches_opendss(tmp_path):
    engine = OpenDSSCase(_write(tmp_path, "opendelta", OPEN_DELTA))
    assert engine.case.regulators == ()  # no RegControl: the taps are the compiled ones
    net = powerflow_network(engine)
    for scale in (0.5, 1.0, 1.4):
        s = engine.default_scenario()
        s = s._replace(load_kw=s.load_kw * scale, load_kvar=s.load_kvar * scale)
        ref = engine.solve(s)
        r = pf.solve(net, *powerflow_inputs(s, engine.case), tol=1e-12)
        assert bool(r.converged)
        dv = np.max(np.abs(np.asarray(r.voltages) - ref.voltages) / np.asarray(net.out_base))
        assert dv < REGIME_PU
        assert float(r.p_loss_kw) == pytest.approx(ref.p_loss_kw, rel=REGIME_LOSS_RTOL)


def test_controlled_open_delta_is_refused_by_name(tmp_path):
    control = (
        "New RegControl.c1 transformer=od1 winding=2 vreg=120 band=2 ptratio=104\n"
        "New RegControl.c2 transformer=od2 winding=2 vreg=120 band=2 ptratio=104\n"
    )
    engine = OpenDSSCase(_write(tmp_path, "opendeltactl", OPEN_DELTA, control))
    assert len(engine.case.regulators) == 2
    with pytest.raises(pf.UnsupportedElementError, match=r"od1.*(in parallel|open-delta)"):
        powerflow_network(engine)


def test_feeder_that_writes_files_compiles_twice(tmp_path):
    """A RegControl with debugtrace=yes opens a trace file while the feeder compiles; each
    engine writes it into its own temporary folder, so two engines (the case's device scan and
    the case itself) compile the same feeder, and nothing lands in the feeder's folder."""
    trace = (
        "New Transformer.reg1 phases=1 windings=2 buses=[d.1 e.1] kvs=[7.2 7.2] kvas=[2000 2000]"
        " xhl=0.1 %loadloss=0.01\n"
        "New RegControl.reg1 transformer=reg1 winding=2 vreg=122 band=2 ptratio=60 "
        "debugtrace=yes\n"
        "New Line.l1 bus1=u bus2=d phases=3 r1=0.1 x1=0.2 r0=0.3 x0=0.6 c1=0 c0=0 length=1\n"
        "New Load.la bus1=e.1 phases=1 kV=7.2 kW=300 kvar=100\n"
    )
    path = _write(tmp_path, "trace", trace)
    first, second = OpenDSSCase(path), OpenDSSCase(path)
    assert first.solve(first.default_scenario()).converged
    assert second.solve(second.default_scenario()).converged
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trace.dss"]


@pytest.mark.parametrize(
    ("element", "why"),
    [
        (
            "New Storage.st1 phases=3 bus1=u kV=12.47 kWrated=200 kWhrated=800\n"
            "New StorageController.sc1 element=Line.l0 elementlist=[st1]",
            "StorageController.sc1.*not run",
        ),
        ("New Isource.i1 bus1=u phases=3 amps=5", "Isource"),
        ("New Generator.g2 phases=3 bus1=u kV=12.47 kW=200 model=3", "generator model 3"),
    ],
)
def test_refused_elements_are_named(tmp_path, element, why):
    path = _write(tmp_path, "refused", element + "\nNew Load.l bus1=u phases=3 kV=12.47 kW=10\n")
    with pytest.raises(pf.UnsupportedElementError, match=why):
        powerflow_network(OpenDSSCase(path))
