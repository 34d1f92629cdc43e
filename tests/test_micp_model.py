"""The DistFlow programme on a tiny feeder typed by hand, against the branch-flow equations."""

import numpy as np
import pytest
from scipy.optimize import fsolve
from tolerances import (
    CLARABEL_TOL,
    CONE_GAP_EXACT,
    FSOLVE_RESIDUAL,
    MICP_POWER_BALANCE_KW,
    SCIP_OBJECTIVE_RTOL,
    SOLVER_ROUNDING,
)

from jaxvvo.micp import (
    BranchNetwork,
    MICPConfig,
    StepInput,
    build_program,
    cone_gap,
    linearize,
    solve_conic,
)

TAPS = 0.9 + 0.00625 * np.arange(33)
R, X = 0.02, 0.04  # line impedance (pu)
P_KW, Q_KVAR, QC_KVAR = 600.0, 300.0, 200.0  # load and capacitor at the far node
V0 = 1.0


def _tiny() -> BranchNetwork:
    """emf -(regulator, ideal, tap)- n1 -(line R + jX)- n2 (load, capacitor, PV), one phase."""
    i = lambda *a: np.array(a, dtype=np.int64)  # noqa: E731
    f = lambda *a: np.array(a, dtype=float)  # noqa: E731
    return BranchNetwork(
        name="tiny",
        s_base_kva=1000.0,
        node_names=("emf.1", "n1.1", "n2.1"),
        node_phase=i(0, 0, 0),
        root=np.array([True, False, False]),
        root_v=V0,
        monitored=np.array([False, True, True]),
        node_bus=i(0, 1, 2),
        bus_names=("emf", "n1", "n2"),
        node_g=f(0, 0, 0),
        node_b=f(0, 0, 0),
        node_dss=((), (0,), (1,)),
        node_kv=f(1, 1, 1),
        elem_names=("Transformer.reg", "Line.l"),
        elem_loss=np.array([True, True]),
        elem_z=(np.zeros((1, 1), complex), np.array([[R + 1j * X]])),
        elem_cur=((2, (0,)), (2, (0,))),
        elem_vref_to=np.array([True, False]),
        bp_elem=i(0, 1),
        bp_from=i(0, 1),
        bp_to=i(1, 2),
        bp_ratio2=f(1, 1),
        bp_group=i(0, -1),
        shunt_nodes=(),
        shunt_y=(),
        load_names=("load",),
        ld_elem=i(0),
        ld_node=i(2),
        ld_vnodes=i(2, 2).reshape(1, 2),
        ld_role=i(0),
        ld_share=f(1),
        ld_zip=f(0, 0, 1).reshape(1, 3),
        pv_names=("pv",),
        pv_kva=f(550),
        pv_elem=i(0),
        pv_node=i(2),
        pv_share=f(1 / 1000),
        group_names=("reg",),
        tap_ratios=TAPS,
        cap_names=("cap",),
        cap_unit=i(0),
        cap_node=i(2),
        cap_q=f(QC_KVAR / 1000),
        cap_on=f(0),
    )


def _by_hand(t, u, p_pv, q_pv):
    """The branch-flow equations of the tiny feeder solved directly (pu)."""
    v1 = t**2 * V0
    p, q = (P_KW - p_pv) / 1000, Q_KVAR / 1000

    def eqs(z):
        P, Q, l, v2 = z
        return [
            P - R * l - p,
            Q - X * l - (q - q_pv / 1000 - u * QC_KVAR / 1000 * v2),
            l * v1 - P * P - Q * Q,
            v2 - (v1 - 2 * (R * P + X * Q) + (R * R + X * X) * l),
        ]

    sol, info, ok, msg = fsolve(eqs, [p, q, p * p + q * q, 1.0], xtol=1e-12, full_output=True)
    assert ok == 1, msg
    assert np.abs(info["fvec"]).max() < FSOLVE_RESIDUAL
    return sol


@pytest.mark.parametrize("tap,cap", [(16, 0), (22, 1), (9, 1)])
def test_fixed_integer_socp_equals_the_branch_flow_equations(tap, cap):
    net = _tiny()
    step = StepInput(np.array([P_KW]), np.array([Q_KVAR]), np.array([200.0]))
    prog = build_program(
        net,
        linearize(net),
        step,
        MICPConfig(l_reg=0.0),
        hard=False,
        fixed=(np.array([tap]), np.array([cap])),
    )
    # hold the inverter at 50 kvar and allow any voltage: a pure power flow
    lb, ub = prog.lb.copy(), prog.ub.copy()
    lb[prog.blocks["q_pv"]] = ub[prog.blocks["q_pv"]] = 0.05
    lb[prog.blocks["y"]] = ub[prog.blocks["y"]] = 1.0
    import dataclasses

    sol = solve_conic(dataclasses.replace(prog, lb=lb, ub=ub))
    assert sol.status == "optimal"
    P, Q, l, v2 = _by_hand(TAPS[tap], cap, 200.0, 50.0)
    x = sol.x
    assert prog.var("v", x) == pytest.approx([V0, TAPS[tap] ** 2, v2], abs=CLARABEL_TOL)
    assert prog.var("P", x)[1] == pytest.approx(P, abs=CLARABEL_TOL)
    assert prog.var("Q", x)[1] == pytest.approx(Q, abs=CLARABEL_TOL)
    assert prog.var("l", x)[1] == pytest.approx(l, abs=CLARABEL_TOL)
    assert prog.loss @ x == pytest.approx(R * l, abs=CLARABEL_TOL)  # MW
    assert cone_gap(prog, x)[0] < CONE_GAP_EXACT


def test_micp_relaxation_bounds_and_integer_optimum():
    """Hard limits push v2 into [0.953, 1.047]: the best tap and capacitor, by enumeration."""
    net = _tiny()
    step = StepInput(np.array([P_KW]), np.array([Q_KVAR]), np.array([0.0]))
    cfg = MICPConfig()
    lin = linearize(net)
    best = min(
        (
            solve_conic(
                build_program(net, lin, step, cfg, fixed=(np.array([t]), np.array([c])))
            ).objective,
            t,
            c,
        )
        for t in range(33)
        for c in (0, 1)
    )
    relax = solve_conic(build_program(net, lin, step, cfg))
    assert relax.status == "optimal" and relax.objective <= best[0] + SOLVER_ROUNDING
    from jaxvvo.micp import solve_scip

    sc = solve_scip(build_program(net, lin, step, cfg), time_limit=20)
    assert sc.status in ("optimal", "gaplimit")  # gap target 1e-4
    assert sc.objective == pytest.approx(best[0], rel=SCIP_OBJECTIVE_RTOL)
    assert sc.bound <= best[0] + SOLVER_ROUNDING


def test_power_balance_identity():
    """Source power = load - PV + loss in the model (no shunts in the tiny feeder)."""
    net = _tiny()
    step = StepInput(np.array([P_KW]), np.array([Q_KVAR]), np.array([150.0]))
    prog = build_program(net, linearize(net), step, fixed=(np.array([20]), np.array([1])))
    x = solve_conic(prog).x
    source = prog.var("P", x)[0] * 1000
    assert source == pytest.approx(P_KW - 150.0 + prog.loss @ x * 1000, abs=MICP_POWER_BALANCE_KW)
