"""A MICP step: settings in range, SCIP against relax-round-fix, the violation fallback, and the
balanced sanity case judged by OpenDSS."""

import numpy as np
import pytest

from jaxvvo.cases import get_case
from jaxvvo.micp import (
    SolverOptions,
    StepInput,
    from_opendss,
    judge,
    linearize,
    solve_step,
)
from jaxvvo.opendss import OpenDSSCase


@pytest.fixture(scope="module")
def ieee13():
    engine = OpenDSSCase(get_case("builtin:ieee13"))
    net = from_opendss(engine)
    return engine, net, linearize(net)


def _check_ranges(engine, res, pv_kw):
    d = res.decision
    assert d.taps.dtype.kind == "i" and np.all((d.taps >= 0) & (d.taps <= 32))
    assert set(d.caps.tolist()) <= {0, 1}
    q_max = np.array([pv.q_limit(p) for pv, p in zip(engine.case.pvs, pv_kw)])
    assert np.all(np.abs(d.q_kvar) <= q_max * (1 + 1e-7) + 1e-6)


def test_scip_certifies_relax_round_fix(ieee13):
    engine, net, lin = ieee13
    s = engine.default_scenario()
    pv = np.array([300.0, 450.0, 100.0])
    step = StepInput(s.load_kw * 0.8, s.load_kvar * 0.8, pv)
    scip = solve_step(
        net, lin, step, options=SolverOptions(method="scip", time_limit=60, corrections=0)
    )
    rrf = solve_step(net, lin, step, options=SolverOptions(method="rrf", corrections=0))
    for res in (scip, rrf):
        assert res.mode == "hard" and res.message == ""
        _check_ranges(engine, res, pv)
        assert res.cone_gap < 1e-5 and abs(res.fake_loss_kw) < 1e-3
        assert np.all(
            (res.model_v[net.monitored] >= 0.953 - 1e-7)
            & (res.model_v[net.monitored] <= 1.047 + 1e-7)
        )
    assert scip.method == "scip" and scip.scip["warm_start"] is True
    assert scip.gap <= 1e-4 + 1e-9
    # relax-round-fix is feasible for the same MICP: never below SCIP's bound, and its own
    # bound (the relaxation) never above SCIP's incumbent
    assert rrf.objective >= scip.bound - 1e-7
    assert rrf.bound <= scip.objective + 1e-7
    assert rrf.objective <= scip.objective * 1.01  # within 1 %, as measured on the case


def test_infeasible_limits_fall_back_to_violation_binaries(ieee13):
    engine, net, lin = ieee13
    s = engine.default_scenario()
    pv = np.zeros(3)
    step = StepInput(s.load_kw * 2.5, s.load_kvar * 2.5, pv)
    res = solve_step(net, lin, step, options=SolverOptions(method="rrf", corrections=0))
    assert res.mode == "violations"
    assert "hard voltage limits infeasible" in res.message
    _check_ranges(engine, res, pv)
    verdict = judge(engine, net, res, step.load_kw, step.load_kvar, pv)
    assert verdict.converged and verdict.violations > 0


def test_corrections_shift_the_model_onto_the_exact_voltages(ieee13):
    """An "exact" power flow that reads 0.02 pu higher than OpenDSS everywhere: after the
    correction the decision keeps those readings inside the limits (the uncorrected one not)."""
    engine, net, lin = ieee13
    s = engine.default_scenario()
    step = StepInput(s.load_kw * 0.5, s.load_kvar * 0.5, np.array([500.0, 500.0, 500.0]))
    from jaxvvo.micp.judge import exact_squared_voltages, scenario_of

    def biased(d):
        v = engine.solve(scenario_of(d, *step)).vpu + 0.02
        return exact_squared_voltages(net, v)

    opts = SolverOptions(method="rrf", corrections=0)
    plain = solve_step(net, lin, step, options=opts, exact=biased)
    assert np.nanmax(biased(plain.decision)[net.monitored, 1]) > 1.05**2
    res = solve_step(
        net, lin, step, options=SolverOptions(method="rrf", corrections=3), exact=biased
    )
    assert 1 <= res.corrections <= 3 and "correction 1" in res.message
    assert np.nanmax(biased(res.decision)[net.monitored, 1]) <= 1.05**2
