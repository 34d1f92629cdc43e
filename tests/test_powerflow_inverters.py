"""PVSystem and Storage elements (and constant-admittance generators) on circuits of our own,
solved at the output computed from their inputs, against OpenDSS, with load levels that put
their terminals below Vminpu and above Vmaxpu; the options they refuse are named."""

import numpy as np
import pytest
from dss_circuits import write_circuit
from tolerances import REGIME_LOSS_RTOL, REGIME_PU

import powerflow as pf
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network

HEAD = """Clear
New Circuit.{name} basekv=12.47 pu=1.03 phases=3 bus1=src MVAsc3=200 MVAsc1=180
New Line.l0 bus1=src bus2=u phases=3 r1=0.3 x1=0.6 r0=0.9 x0=1.8 c1=0 c0=0 length=1
New Line.l1 bus1=u bus2=e phases=3 r1=0.6 x1=1.2 r0=1.2 x0=2.4 c1=0 c0=0 length=1
New Load.ld bus1=e phases=3 conn=delta kV=12.47 kW=1800 kvar=700 model=1
New Load.ly bus1=e.1 phases=1 conn=wye kV=7.2 kW=300 kvar=100 model=4
"""
XY = "New XYCurve.eff npts=4 xarray=[0.1 0.2 0.4 1.0] yarray=[0.86 0.9 0.93 0.97]\n"
INVERTERS = """New PVSystem.pv3 bus1=e phases=3 kV=12.47 kVA=500 Pmpp=450 irradiance=0.8 pf=0.95
~ vminpu=0.97 vmaxpu=1.0 EffCurve=eff
New PVSystem.pv1 bus1=e.2 phases=1 kV=7.2 kVA=100 Pmpp=120 irradiance=1 kvar=-40
~ vminpu=0.96 vmaxpu=1.01
New PVSystem.pvd bus1=u phases=3 conn=delta kV=12.47 kVA=200 Pmpp=150 pf=-0.9 vminpu=0.99
~ vmaxpu=1.02
New Storage.sd bus1=e phases=3 kV=12.47 kWrated=300 kWhrated=900 state=discharging
~ %discharge=50 pf=0.9 vminpu=0.97 vmaxpu=1.0
New Storage.sc bus1=e.3 phases=1 kV=7.2 kWrated=100 kWhrated=400 %stored=50 state=charging
~ %charge=40 kvar=30 vminpu=0.96 vmaxpu=1.0
New Storage.si bus1=u phases=3 kV=12.47 kWrated=200 kWhrated=400 state=idling %idlingkW=2
~ vminpu=0.99 vmaxpu=1.02
New Generator.gz bus1=e phases=3 kV=12.47 kW=100 kvar=20 model=2
"""


def _write(tmp_path, name, *parts):
    return write_circuit(tmp_path, name, HEAD, *parts)


def test_inverters_match_opendss_in_every_regime(tmp_path):
    engine = OpenDSSCase(_write(tmp_path, "inverters", XY, INVERTERS))
    net = powerflow_network(engine)
    dss = engine.dss
    below = above = 0
    for scale in (0.05, 0.6, 1.0, 1.6, 2.4):
        s = engine.default_scenario()
        s = s._replace(load_kw=s.load_kw * scale, load_kvar=s.load_kvar * scale)
        ref = engine.solve(s)
        r = pf.solve(net, *powerflow_inputs(s, engine.case), tol=1e-12)
        assert bool(r.converged)
        dv = np.max(np.abs(np.asarray(r.voltages) - ref.voltages) / np.asarray(net.out_base))
        assert dv < REGIME_PU, scale
        assert float(r.p_loss_kw) == pytest.approx(ref.p_loss_kw, rel=REGIME_LOSS_RTOL)
        for name in ("PVSystem.pv3", "PVSystem.pv1", "Storage.sd", "Storage.sc"):
            dss.Circuit.SetActiveElement(name)
            vpu = np.asarray(dss.CktElement.VoltagesMagAng())[0] / (12470 / np.sqrt(3))
            dss.Text.Command(f"? {name}.vminpu")
            below += vpu < float(dss.Text.Result())
            dss.Text.Command(f"? {name}.vmaxpu")
            above += vpu > float(dss.Text.Result())
    assert below and above  # the scenarios reach both impedance regimes


@pytest.mark.parametrize(
    ("element", "why"),
    [
        (
            "New PVSystem.p bus1=u phases=3 kV=12.47 kVA=100 Pmpp=100\n"
            "New InvControl.ic mode=voltvar",
            "InvControl.ic.*not run",
        ),
        ("New PVSystem.p bus1=u phases=3 kV=12.47 kVA=100 Pmpp=100 model=2", "model=2"),
        ("New PVSystem.p bus1=u phases=3 kV=12.47 kVA=100 Pmpp=100 %PminNoVars=5", "PMinNoVars"),
        (
            "New PVSystem.p bus1=u.1.2 phases=1 conn=delta kV=12.47 kVA=100 Pmpp=100",
            "1-phase delta",
        ),
        (
            "New Storage.s bus1=u phases=3 kV=12.47 kWrated=100 kWhrated=400 dispmode=follow",
            "DispMode=follow",
        ),
        ("New Generator.g3 phases=3 bus1=u kV=12.47 kW=200 model=3", "generator model 3"),
    ],
)
def test_refused_inverter_options_are_named(tmp_path, element, why):
    with pytest.raises(pf.UnsupportedElementError, match=why):
        powerflow_network(OpenDSSCase(_write(tmp_path, "refused", element + "\n")))
