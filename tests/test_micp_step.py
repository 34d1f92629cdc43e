"""A MICP step: settings in range, SCIP against relax-round-fix, the violation fallback, and the
balanced sanity case judged by OpenDSS."""

import numpy as np
import pytest
from tolerances import (
    CLARABEL_KVAR_ATOL,
    CLARABEL_TOL,
    CONE_GAP_IEEE13,
    CONE_TOL,
    FAKE_LOSS_IEEE13_KW,
    SCIP_GAP_TARGET,
    SOLVER_ROUNDING,
)

from jaxvvo.grid.cases import get_case
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.micp import (
    SolverOptions,
    StepInput,
    from_opendss,
    judge,
    linearize,
    make_judge,
    solve_step,
)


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
    assert np.all(np.abs(d.q_kvar) <= q_max * (1 + CLARABEL_TOL) + CLARABEL_KVAR_ATOL)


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
        assert res.cone_gap < CONE_GAP_IEEE13 and abs(res.fake_loss_kw) < FAKE_LOSS_IEEE13_KW
        assert np.all(
            (res.model_v[net.monitored] >= 0.953 - CLARABEL_TOL)
            & (res.model_v[net.monitored] <= 1.047 + CLARABEL_TOL)
        )
    assert scip.method == "scip" and scip.scip["warm_start"] is True
    assert scip.gap <= SCIP_GAP_TARGET + SOLVER_ROUNDING
    # relax-round-fix is feasible for the same MICP: never below SCIP's bound, and its own
    # bound (the relaxation) never above SCIP's incumbent
    assert rrf.objective >= scip.bound - CLARABEL_TOL
    assert rrf.bound <= scip.objective + CLARABEL_TOL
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
    verdict = judge(make_judge(engine), net, res, step.load_kw, step.load_kvar, pv)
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


def test_inexact_hard_relaxation_tries_the_violation_model(ieee13):
    """Half-hour 12700 of the 13-node ``single-mean`` loads (1.04x the snapshot load, 224 kW of
    PV): the hard-limit relaxation meets v_min only with "fake" current (cone gap 0.90, 171 kW,
    measured); the violation model, which relaxes it, is exact there and cheaper, so it is
    kept."""
    from jaxvvo.data import build_case_series

    engine, net, lin = ieee13
    t = 12700
    # the actual loads do not depend on the training forecasts; "loo" needs one fit per series
    cs = build_case_series("builtin:ieee13", loads="single-mean", train_forecasts="loo")
    step = StepInput(*(np.asarray(a[t]) for a in (cs.load_kw, cs.load_kvar, cs.pv_kw)))
    opts = dict(method="rrf", corrections=0)
    inexact = solve_step(net, lin, step, options=SolverOptions(**opts, cone_tol=np.inf))
    res = solve_step(net, lin, step, options=SolverOptions(**opts))
    assert inexact.mode == "hard" and inexact.cone_gap > 0.5 and inexact.fake_loss_kw > 10
    assert res.mode == "violations" and "relaxation not exact" in res.message
    assert res.cone_gap < CONE_TOL and res.objective < inexact.objective
    _check_ranges(engine, res, step.pv_kw)
    bad, good = (judge(make_judge(engine), net, r, *step) for r in (inexact, res))
    # fake current is no physics: OpenDSS's loss is far from the inexact model's, not this one's
    assert abs(bad.loss_error_pct) > 30 and abs(good.loss_error_pct) < 10
    assert good.violations < bad.violations


def test_inexact_relaxation_is_flagged_when_nothing_cheaper_exists(ieee13):
    """1.4x the snapshot loads, no PV: both models are inexact (measured cone gaps 0.95 and
    0.96); the hard answer is kept and the message says the relaxation was not exact."""
    engine, net, lin = ieee13
    s = engine.default_scenario()
    step = StepInput(s.load_kw * 1.4, s.load_kvar * 1.4, np.zeros(3))
    res = solve_step(net, lin, step, options=SolverOptions(method="rrf", corrections=0))
    assert res.mode == "hard" and res.cone_gap > 0.5
    assert "relaxation not exact" in res.message and "did not cost less" in res.message
