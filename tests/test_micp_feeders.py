"""The MICP baseline on the official feeders (skipped without JAXVVO_FEEDERS)."""

import sys
from pathlib import Path

import numpy as np
import pytest
from tolerances import (
    CONE_GAP_IEEE123,
    IEEE123_610_PU,
    IEEE123_MODEL_PU,
    IEEE8500_LOSS_RTOL,
    IEEE8500_MODEL_PU,
)

from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.micp import SolverOptions, StepInput, from_opendss, linearize, solve_step

sys.path.insert(0, str(Path(__file__).parent))
from test_micp_network import _power_flow


def _model_vs_exact(name, load=1.0, pv=250.0, secondaries="equivalent"):
    """The model at OpenDSS's own controller settings against OpenDSS there."""
    engine = OpenDSSCase(name)
    net = from_opendss(engine, secondaries=secondaries)
    s = engine.default_scenario()
    g = len(engine.pvs)
    s = s._replace(load_kw=s.load_kw * load, load_kvar=s.load_kvar * load, pv_kw=np.full(g, pv))
    ctl = engine.solve_controlled(s)
    s = s._replace(taps=ctl.taps, caps=ctl.caps)
    exact = engine.solve(s)
    prog, sol = _power_flow(net, linearize(net), s)
    v = np.sqrt(prog.var("v", sol.x))
    err = {
        net.node_names[i]: max(abs(v[i] - exact.vpu[k]) for k in net.node_dss[i])
        for i in np.flatnonzero(net.monitored)
    }
    return err, prog.loss @ sol.x * 1000, exact.p_loss_kw


def test_ieee123_model_error(feeders):
    err, model, exact = _model_vs_exact("ieee123")
    # measured: 1.2e-3 pu away from bus 610, 3.0e-2 at 610 (floating delta-delta secondary);
    # loss -21 % (LinDist3Flow's positive-sequence loss misses zero-sequence currents)
    assert max(e for n, e in err.items() if not n.startswith("610.")) < IEEE123_MODEL_PU
    assert max(err.values()) < IEEE123_610_PU
    assert -0.30 < (model - exact) / exact < -0.10


def test_ieee8500_split_phase_equivalents(feeders):
    err, model, exact = _model_vs_exact("ieee8500", load=0.6)
    # measured: 5.5e-4 pu (at split-phase equivalents), loss -1.6 %
    assert max(err.values()) < IEEE8500_MODEL_PU
    assert abs(model - exact) / exact < IEEE8500_LOSS_RTOL


def test_ieee123_step_meets_the_speed_goal(feeders):
    engine = OpenDSSCase("ieee123")
    net = from_opendss(engine)
    s = engine.default_scenario()
    step = StepInput(s.load_kw, s.load_kvar, np.full(len(engine.pvs), 300.0))
    res = solve_step(
        net, linearize(net), step, options=SolverOptions(method="rrf", time_limit=10, corrections=0)
    )
    assert res.mode == "hard" and res.cone_gap < CONE_GAP_IEEE123
    assert res.rrf["relaxation_status"] == "optimal"
    assert res.gap < 0.02  # against the relaxation bound


@pytest.mark.slow
def test_ieee123_relax_round_fix_within_one_percent_of_scip(feeders):
    engine = OpenDSSCase("ieee123")
    net = from_opendss(engine)
    lin = linearize(net)
    s = engine.default_scenario()
    step = StepInput(s.load_kw, s.load_kvar, np.full(len(engine.pvs), 300.0))
    rrf = solve_step(net, lin, step, options=SolverOptions(method="rrf", corrections=0))
    scip = solve_step(
        net, lin, step, options=SolverOptions(method="scip", time_limit=180, corrections=0)
    )
    assert rrf.objective <= 1.01 * scip.bound
