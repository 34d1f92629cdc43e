"""The two exact judges (OpenDSS and the JAX power flow) give the same verdict on MICP
decisions of the built-in IEEE 13-node case."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import SURROGATE_LOSS_PCT, SURROGATE_LOSS_RTOL, SURROGATE_PU

from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.grid.surrogate import powerflow_network
from jaxvvo.micp import (
    SolverOptions,
    StepInput,
    from_opendss,
    judge,
    linearize,
    make_judge,
    solve_step,
)

pytest.importorskip("powerflow")


@pytest.fixture(scope="module")
def ieee13():
    engine = OpenDSSCase("builtin:ieee13")
    net = from_opendss(engine)
    return engine, net, linearize(net)


@pytest.mark.parametrize(
    "load, pv",
    [(0.8, (300.0, 450.0, 100.0)), (1.15, (0.0, 0.0, 0.0)), (0.4, (500.0, 500.0, 500.0))],
)
def test_surrogate_and_opendss_judges_agree(ieee13, load, pv):
    engine, net, lin = ieee13
    s = engine.default_scenario()
    step = StepInput(s.load_kw * load, s.load_kvar * load, np.array(pv))
    res = solve_step(net, lin, step, options=SolverOptions(method="rrf", corrections=0))
    # judge at injections other than the planned ones, as the baseline does (actual != forecast)
    actual = (step.load_kw * 1.05, step.load_kvar * 0.97, step.pv_kw * 0.9)
    a = judge(make_judge(engine, "opendss"), net, res, *actual)
    b = judge(make_judge(engine, "surrogate"), net, res, *actual)
    assert a.converged and b.converged and b.backend == "surrogate"
    assert b.vpu.dtype == np.float64 and b.vpu.shape == a.vpu.shape
    np.testing.assert_allclose(b.vpu, a.vpu, rtol=0, atol=SURROGATE_PU)
    assert b.loss_kw == pytest.approx(a.loss_kw, rel=SURROGATE_LOSS_RTOL)
    assert b.violations == a.violations
    assert b.v_error_max == pytest.approx(a.v_error_max, abs=SURROGATE_PU)
    assert b.loss_error_pct == pytest.approx(a.loss_error_pct, abs=SURROGATE_LOSS_PCT)


def test_unknown_judge_is_named(ieee13):
    engine, _, _ = ieee13
    with pytest.raises(ValueError, match="unknown judge 'pandapower'"):
        make_judge(engine, "pandapower")


def test_surrogate_judge_takes_the_callers_network(ieee13):
    engine, net, lin = ieee13
    s = engine.default_scenario()
    step = StepInput(s.load_kw, s.load_kvar, np.zeros(3))
    res = solve_step(net, lin, step, options=SolverOptions(method="rrf", corrections=0))
    with jax.enable_x64(True):
        network = powerflow_network(engine)
    given = judge(make_judge(engine, "surrogate", network=network), net, res, *step)
    built = judge(make_judge(engine, "surrogate"), net, res, *step)
    np.testing.assert_array_equal(given.vpu, built.vpu)
    assert given.loss_kw == built.loss_kw and given.violations == built.violations
    with pytest.raises(ValueError, match="takes no power-flow network"):
        make_judge(engine, "opendss", network=network)
    with pytest.raises(ValueError, match="float64"):
        make_judge(engine, "surrogate", network=powerflow_network(engine, dtype=jnp.float32))
