"""Load models: closed forms of each regime, continuity, and OpenDSS on a feeder built to
push every model through every regime."""

import numpy as np
import pytest
from dss_circuits import source_sweep
from tolerances import KAPPA_CONTINUITY_RTOL, REGIME_LOSS_RTOL, REGIME_PU, REGIME_SOURCE_RTOL

from jaxvvo.grid.surrogate import powerflow_inputs
from powerflow.load_models import MODEL_GENERATOR, regime_table
from powerflow.loads import factors

VB, VMIN, VMAX, VLOW = 240.0, 0.95, 1.05, 0.5


def _k(vpu, model, vmin=VMIN):
    """The factor kappa (P and Q alike for these models) of one row at ``vpu``."""
    one = np.ones(1)
    table, features = regime_table(
        model=np.array([model]),
        vbase=VB * one,
        vmin=vmin * one,
        vmax=VMAX * one,
        vlow=VLOW * one,
        sign=one,
        cvr_watts=one,
        cvr_vars=2 * one,
        zipv=np.zeros((1, 7)),
        qscale=one,
    )
    assert not features.split
    kp, _ = factors(np.asarray([vpu * VB]), table, features)
    return float(kp[0])


@pytest.mark.parametrize("model", [1, 2, 5, MODEL_GENERATOR])
def test_regimes_are_continuous(model):
    for edge in (VLOW, VMIN, VMAX):
        below, above = _k(edge * (1 - 1e-12), model), _k(edge * (1 + 1e-12), model)
        assert below == pytest.approx(above, rel=KAPPA_CONTINUITY_RTOL)


def test_regimes_match_opendss_formulas():
    z = 1.0 / VB**2
    # constant PQ between Vmin and Vmax: I = conj(S / V)
    assert _k(1.0, 1) == pytest.approx(1.0 / VB**2)
    assert _k(0.97, 1) == pytest.approx(1.0 / (0.97 * VB) ** 2)
    # above Vmax: constant Z at Yeq / Vmax^2; below Vlow: Yeq
    assert _k(1.1, 1) == pytest.approx(z / VMAX**2)
    assert _k(0.3, 1) == pytest.approx(z)
    # between Vlow and Vmin, |I| linear in |V| from Yeq VLow to Yeq VBase / Vmin
    for vpu in (0.6, 0.8, 0.9):
        i = _k(vpu, 1) * vpu * VB * VB  # |I| / |Yeq VBase|
        lin = VLOW + (vpu - VLOW) * (1 / VMIN - VLOW) / (VMIN - VLOW)
        assert i == pytest.approx(lin)
    # constant |I|: |S| / VBase in the band, Yeq/Vmax above, interpolated to Yeq VBase below
    assert _k(1.0, 5) * VB == pytest.approx(1.0 / VB)
    assert _k(1.1, 5) == pytest.approx(z / VMAX)
    assert _k(0.8, 5) * 0.8 * VB * VB == pytest.approx(VLOW + 0.3 * (1 - VLOW) / (VMIN - VLOW))
    # constant Z everywhere
    for vpu in (0.3, 0.8, 1.0, 1.2):
        assert _k(vpu, 2) == pytest.approx(z)
    # generators: constant Z below Vmin (no Vlow regime) and above Vmax
    assert _k(0.3, MODEL_GENERATOR, vmin=0.9) == pytest.approx(z / 0.9**2)
    assert _k(1.2, MODEL_GENERATOR) == pytest.approx(z / VMAX**2)


FEEDER = """Clear
New Circuit.loadregimes basekv=12.47 pu={pu} phases=3 bus1=src MVAsc3=2000 MVAsc1=1800
New Transformer.t1 phases=3 windings=2 buses=[src lv] conns=[delta wye] kvs=[12.47 0.416]
~ kvas=[500 500] xhl=4 %loadloss=1
New Line.l1 bus1=lv bus2=b1 phases=3 r1=0.02 x1=0.04 r0=0.06 x0=0.12 c1=0 c0=0 length=1
New Load.pq1 bus1=b1.1 phases=1 conn=wye kV=0.240 kW=40 kvar=15 model=1
New Load.z_ll bus1=b1.2.3 phases=1 conn=delta kV=0.416 kW=35 kvar=10 model=2
New Load.i3 bus1=b1 phases=3 conn=wye kV=0.416 kW=60 kvar=25 model=5 vminpu=0.88
New Load.pq_d bus1=b1 phases=3 conn=delta kV=0.416 kW=50 kvar=20 model=1 vlowpu=0.6
New Load.pq2 bus1=b1.1.3 phases=2 conn=wye kV=0.416 kW=20 kvar=5 model=1
New Load.i_ll bus1=b1.3.1 phases=1 conn=delta kV=0.416 kW=15 kvar=8 model=5
New Generator.g1 bus1=b1 phases=3 kV=0.416 kW=30 kvar=5 model=1
Set VoltageBases=[12.47, 0.416]
CalcVoltageBases
"""


@pytest.fixture(scope="module")
def regimes(tmp_path_factory):
    """One network (one compile); the source's per-unit voltage is a numeric leaf."""
    return source_sweep(tmp_path_factory.mktemp("regimes"), "regimes", FEEDER)


@pytest.mark.parametrize("pu", [0.45, 0.7, 0.9, 1.0, 1.09])
def test_every_regime_matches_opendss(regimes, pu):

    make, net, solve = regimes
    engine = make(pu)
    s = engine.default_scenario()
    ref = engine.solve(s)
    assert ref.converged
    inj, ctrl = powerflow_inputs(s, engine.case)
    r = solve(net.scale_source(pu), inj, ctrl)
    assert bool(r.converged)
    dv = np.max(np.abs(np.asarray(r.voltages) - ref.voltages) / np.asarray(net.out_base))
    assert dv < REGIME_PU
    assert float(r.p_loss_kw) == pytest.approx(ref.p_loss_kw, rel=REGIME_LOSS_RTOL)
    assert float(r.source_kw) == pytest.approx(ref.source_kw, rel=REGIME_SOURCE_RTOL)
