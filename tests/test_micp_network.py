"""Branch-model extraction and the LinDist3Flow coefficients against closed forms and OpenDSS."""

import dataclasses

import numpy as np
import pytest
from tolerances import (
    BALANCED_MODEL_LOSS_RTOL,
    BALANCED_MODEL_PU,
    BALANCED_VERDICT_LOSS_PCT,
    BALANCED_VERDICT_PU,
    CONE_GAP_EXACT,
    FAKE_LOSS_BALANCED_KW,
    FLOAT64_ULP,
    IEEE13_CALIBRATED_PU,
    IEEE13_MODEL_PU,
    POSITIVE_SEQUENCE_RTOL,
    SCIP_GAP_TARGET,
    SOLVER_ROUNDING,
)

from jaxvvo.grid.cases import CapacitorUnit, PVUnit, RegulatorGroup, VVOCase, get_case
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.micp import (
    MICPConfig,
    SolverOptions,
    StepInput,
    build_program,
    from_opendss,
    judge,
    linearize,
    make_judge,
    reference_from_opendss,
    scenario_of,
    solve_conic,
    solve_step,
)
from jaxvvo.micp.step import Decision

#: A balanced three-phase radial feeder written for these tests: symmetric line impedances
#: (sequence data), balanced constant-PQ wye loads, a three-phase regulator, a capacitor, PV.
BALANCED_DSS = """
Clear
New Circuit.bal basekv=12.47 pu=1.02 phases=3 bus1=src MVAsc3=200000 MVAsc1=210000
New Transformer.reg phases=3 windings=2 buses=[src b0] conns=[wye wye] kvs=[12.47 12.47]
~ kvas=[10000 10000] XHL=0.01 %loadloss=0.0001 ppm=0
New RegControl.creg transformer=reg winding=2 vreg=122 band=2 ptratio=60
New Linecode.lc nphases=3 r1=0.3 x1=0.6 r0=0.6 x0=1.8 c1=10 c0=4 units=km
New Line.l1 bus1=b0 bus2=b1 linecode=lc length=2 units=km
New Line.l2 bus1=b1 bus2=b2 linecode=lc length=3 units=km
New Line.l3 bus1=b2 bus2=b3 linecode=lc length=2 units=km
New Line.l4 bus1=b1 bus2=b4 linecode=lc length=2.5 units=km
New Load.d1 bus1=b1 phases=3 conn=wye kV=12.47 kW=900 kvar=400 model=1 vminpu=0.8 vmaxpu=1.2
New Load.d2 bus1=b2 phases=3 conn=wye kV=12.47 kW=1200 kvar=500 model=1 vminpu=0.8 vmaxpu=1.2
New Load.d3 bus1=b3 phases=3 conn=wye kV=12.47 kW=800 kvar=350 model=1 vminpu=0.8 vmaxpu=1.2
New Load.d4 bus1=b4 phases=3 conn=wye kV=12.47 kW=700 kvar=300 model=1 vminpu=0.8 vmaxpu=1.2
New Capacitor.c3 bus1=b3 phases=3 kvar=600 kV=12.47
Set VoltageBases=[12.47]
CalcVoltageBases
"""


@pytest.fixture(scope="module")
def balanced(tmp_path_factory):
    path = tmp_path_factory.mktemp("feeder") / "balanced.dss"
    path.write_text(BALANCED_DSS)
    case = VVOCase(
        name="balanced",
        feeder=str(path),
        pvs=(PVUnit("pv_b4", "b4"),),
        regulators=(RegulatorGroup("reg", ("reg",)),),
        capacitors=(CapacitorUnit("c3", ("c3",)),),
    )
    engine = OpenDSSCase(case)
    return engine, from_opendss(engine)


def _power_flow(net, lin, s):
    """The fixed-integer SOCP of OpenDSS scenario ``s`` with the inverters held and no voltage
    limit: the model's power flow."""
    step = StepInput(s.load_kw, s.load_kvar, np.asarray(s.pv_kw, dtype=float))
    prog = build_program(net, lin, step, MICPConfig(l_reg=0.0), hard=False, fixed=(s.taps, s.caps))
    lb, ub = prog.lb.copy(), prog.ub.copy()
    lb[prog.blocks["q_pv"]] = ub[prog.blocks["q_pv"]] = np.asarray(s.pv_kvar) / 1000
    lb[prog.blocks["y"]] = ub[prog.blocks["y"]] = 1.0
    prog = dataclasses.replace(prog, lb=lb, ub=ub)
    return prog, solve_conic(prog)


def test_positive_sequence_coupling_of_a_symmetric_line(balanced):
    """z_eff of a transposed line is its positive-sequence impedance (balanced ratios)."""
    _engine, net = balanced
    lin = linearize(net)
    e = net.elem_names.index("Line.l2")
    f = np.flatnonzero(net.bp_elem == e)
    zb = (12.47e3 / np.sqrt(3)) ** 2 / 1e6
    np.testing.assert_allclose(lin.bp_r[f], 0.3 * 3 / zb, rtol=POSITIVE_SEQUENCE_RTOL)
    np.testing.assert_allclose(lin.bp_x[f], 0.6 * 3 / zb, rtol=POSITIVE_SEQUENCE_RTOL)


@pytest.mark.parametrize("tap,cap,pv,q", [(16, 0, 0.0, 0.0), (21, 1, 400.0, 150.0)])
def test_balanced_model_equals_opendss(balanced, tap, cap, pv, q):
    engine, net = balanced
    s = engine.default_scenario()
    s = s._replace(
        pv_kw=np.array([pv]), pv_kvar=np.array([q]), taps=np.array([tap]), caps=np.array([cap])
    )
    prog, sol = _power_flow(net, linearize(net), s)
    exact = engine.solve(s)
    v = np.sqrt(prog.var("v", sol.x))
    dv = max(abs(v[i] - exact.vpu[k]) for i in range(net.n_nodes) for k in net.node_dss[i])
    assert dv < BALANCED_MODEL_PU  # pu; regulator impedance scaling with tap^2 is the residual
    assert prog.loss @ sol.x * 1000 == pytest.approx(exact.p_loss_kw, rel=BALANCED_MODEL_LOSS_RTOL)


@pytest.mark.parametrize("load,pv", [(1.0, 0.0), (0.6, 450.0)])
def test_balanced_sanity_micp_is_tight_and_exact(balanced, load, pv):
    """The MICP's solution on the balanced feeder: cones tight to solver tolerance and OpenDSS
    at the chosen settings reproduces the model's loss to 1e-3 (relative)."""
    engine, net = balanced
    s = engine.default_scenario()
    step = StepInput(s.load_kw * load, s.load_kvar * load, np.array([pv]))
    res = solve_step(
        net,
        linearize(net),
        step,
        options=SolverOptions(method="scip", time_limit=30, corrections=0),
    )
    assert res.mode == "hard" and res.method in ("scip", "rrf")
    assert res.gap <= SCIP_GAP_TARGET + SOLVER_ROUNDING
    assert res.cone_gap < CONE_GAP_EXACT and abs(res.fake_loss_kw) < FAKE_LOSS_BALANCED_KW
    verdict = judge(make_judge(engine), net, res, step.load_kw, step.load_kvar, step.pv_kw)
    assert abs(verdict.loss_error_pct) < BALANCED_VERDICT_LOSS_PCT
    assert verdict.v_error_max < BALANCED_VERDICT_PU and verdict.violations == 0


def test_builtin_ieee13_extraction():
    engine = OpenDSSCase(get_case("builtin:ieee13"))
    net = from_opendss(engine)
    s = net.summary()
    assert s["nodes"] == len(engine.nodes) + 3  # plus the three EMF nodes
    assert s["branch_phases"] == len(engine.nodes) and s["tapped_phases"] == 3
    assert s["monitored_nodes"] == int(engine.monitored.sum())
    # radial: every non-root node fed exactly once
    assert sorted(net.bp_to.tolist()) == sorted(np.flatnonzero(~net.root).tolist())
    # delta loads: 646 (b-c, 1 phase) on two nodes, 671 (3 phases) on three pairs
    k = net.load_names.index("646")
    assert sorted(net.node_names[i] for i in net.ld_node[net.ld_elem == k]) == ["646.2", "646.3"]
    k = net.load_names.index("671")
    assert (net.ld_elem == k).sum() == 6
    # delta split sums to the element's power under balanced ratios
    lin = linearize(net)
    sel = net.ld_elem == k
    assert lin.ld_pp[sel].sum() == pytest.approx(1 / 1000)
    assert abs(lin.ld_pq[sel].sum()) < FLOAT64_ULP


def test_unbalanced_model_error_is_bounded_and_calibration_reduces_it():
    """IEEE 13 (built in): the LinDist3Flow voltage error, and the smaller error of the model
    with phase ratios taken from OpenDSS at the same point."""
    engine = OpenDSSCase(get_case("builtin:ieee13"))
    net = from_opendss(engine)
    # Settings that keep OpenDSS above 0.95 pu, where its model-1 loads are constant PQ as in the
    # model (below 0.95 OpenDSS switches them towards constant impedance)
    s = engine.default_scenario()
    s = s._replace(
        pv_kw=np.full(len(engine.pvs), 300.0), taps=np.array([22]), caps=np.array([1, 1])
    )
    exact = engine.solve(s)
    assert exact.vpu[engine.monitored].min() > 0.95
    errors = {}
    for label in ("balanced", "calibrated"):
        d = Decision(s.taps, s.caps, s.pv_kvar)
        ref = reference_from_opendss(net, engine, scenario_of(d, s.load_kw, s.load_kvar, s.pv_kw))[
            0
        ]
        lin = linearize(net) if label == "balanced" else linearize(net, ref)
        prog, sol = _power_flow(net, lin, s)
        v = np.sqrt(prog.var("v", sol.x))
        mon = np.flatnonzero(net.monitored)
        errors[label] = max(abs(v[i] - exact.vpu[k]) for i in mon for k in net.node_dss[i])
    # measured: 2.5e-3 (balanced), 6.1e-4 (calibrated); a regression shows up well above these
    assert errors["balanced"] < IEEE13_MODEL_PU
    assert errors["calibrated"] < IEEE13_CALIBRATED_PU
