"""The OpenDSS reference backend against DSS commands typed by hand."""

import numpy as np
import pytest
from tolerances import (
    GANGED_REGULATOR_PU,
    OFFICIAL_SOLUTION_PU,
    OPENDSS_POWER_BALANCE_RTOL,
    OPENDSS_VS_OPENDSS_LOSS_RTOL,
    OPENDSS_VS_OPENDSS_PU,
)

from jaxvvo.grid.cases import get_case
from jaxvvo.grid.opendss import OpenDSSCase, Scenario, new_engine


def _random_scenario(engine, rng):
    case = engine.case
    g = len(case.pvs)
    pv_kw = rng.uniform(0, 500, g)
    return Scenario(
        load_kw=engine.load_kw0 * rng.uniform(0.3, 1.4, len(engine.loads)),
        load_kvar=engine.load_kvar0 * rng.uniform(0.3, 1.4, len(engine.loads)),
        pv_kw=pv_kw,
        pv_kvar=np.array([rng.uniform(-1, 1) * pv.q_limit(p) for pv, p in zip(case.pvs, pv_kw)]),
        taps=rng.integers(0, 33, len(case.regulators)),
        caps=rng.integers(0, 2, len(case.capacitors)),
    )


def _by_hand(engine, s):
    """The same scenario typed as DSS commands into a fresh engine."""
    dss = new_engine()
    for command in engine.feeder.commands():
        dss.Text.Command(command)
    for command in engine.case.modifications:
        dss.Text.Command(command)
    for pv in engine.case.pvs:
        dss.Circuit.SetActiveBus(pv.bus)
        nodes = [n for n in dss.Bus.Nodes() if n > 0]
        kv = dss.Bus.kVBase() * (1 if len(nodes) == 1 else np.sqrt(3))
        dss.Text.Command(
            f"New Generator.{pv.name} bus1={pv.bus}.{'.'.join(map(str, nodes))} "
            f"phases={len(nodes)} kV={kv} kW=0 kvar=0 model=1 Vminpu=0.5 Vmaxpu=1.5"
        )
    for name, p, q in zip(engine.loads, s.load_kw, s.load_kvar):
        dss.Text.Command(f"Load.{name}.kW={float(p)!r}")
        dss.Text.Command(f"Load.{name}.kvar={float(q)!r}")
    for pv, p, q in zip(engine.case.pvs, s.pv_kw, s.pv_kvar):
        dss.Text.Command(f"Generator.{pv.name}.kW={float(p)!r} kvar={float(q)!r}")
    for group, tap in zip(engine.case.regulators, s.taps):
        for t in group.transformers:
            dss.Text.Command(
                f"Transformer.{t}.wdg={group.winding} tap={1 + (int(tap) - 16) * 0.00625!r}"
            )
    for unit, on in zip(engine.case.capacitors, s.caps):
        for c in unit.capacitors:
            dss.Text.Command(f"Capacitor.{c}.states=[{int(on)}]")
    dss.Text.Command("Set ControlMode=OFF Tolerance=1e-10 MaxIterations=100")
    dss.Solution.Solve()
    names = [n.lower() for n in dss.Circuit.AllNodeNames()]
    return dict(zip(names, dss.Circuit.AllBusMagPu())), dss.Circuit.Losses()[0] / 1e3


def _compare(engine, rng, n):
    for _ in range(n):
        s = _random_scenario(engine, rng)
        result = engine.solve(s)
        assert result.converged and result.message == ""
        ref, loss = _by_hand(engine, s)
        assert set(ref) == set(engine.nodes)
        dv = max(abs(ref[k] - v) for k, v in zip(engine.nodes, result.vpu))
        assert dv <= OPENDSS_VS_OPENDSS_PU
        assert result.p_loss_kw == pytest.approx(loss, rel=OPENDSS_VS_OPENDSS_LOSS_RTOL)


def test_backend_equals_hand_typed_commands_builtin13():
    _compare(OpenDSSCase(get_case("builtin:ieee13")), np.random.default_rng(0), 3)


@pytest.mark.parametrize("name", ["ieee13", "ieee123"])
def test_backend_equals_hand_typed_commands(feeders, name):
    _compare(OpenDSSCase(name), np.random.default_rng(1), 3)


def test_scenario_changes_move_the_solution():
    engine = OpenDSSCase(get_case("builtin:ieee13"))
    base = engine.default_scenario()
    r0 = engine.solve(base)
    r_tap = engine.solve(base._replace(taps=np.array([32])))
    r_cap = engine.solve(base._replace(caps=np.array([0, 0])))
    r_pv = engine.solve(base._replace(pv_kw=np.array([500.0, 500.0, 500.0])))
    for r in (r_tap, r_cap, r_pv):
        assert np.max(np.abs(r.vpu - r0.vpu)) > 1e-3
    assert r_pv.source_kw < r0.source_kw - 1400
    # Back to the base: no memory of the previous scenario beyond the 1e-10 tolerance.
    np.testing.assert_allclose(engine.solve(base).vpu, r0.vpu, rtol=0, atol=OPENDSS_VS_OPENDSS_PU)


def test_power_balance():
    engine = OpenDSSCase(get_case("builtin:ieee13"))
    s = _random_scenario(engine, np.random.default_rng(3))
    r = engine.solve(s)
    dss = engine.dss
    load_kw = 0.0
    i = dss.Loads.First()
    while i:
        load_kw += sum(dss.CktElement.Powers()[0::2])
        i = dss.Loads.Next()
    assert r.source_kw + np.sum(s.pv_kw) == pytest.approx(
        load_kw + r.p_loss_kw, rel=OPENDSS_POWER_BALANCE_RTOL
    )


def test_controller_reproduces_official_settled_taps(feeders):
    official = new_engine()
    official.Text.Command(f'Compile "{feeders / "13Bus" / "IEEE13Nodeckt.dss"}"')
    settled = []
    for t in ("reg1", "reg2", "reg3"):
        official.Transformers.Name(t)
        official.Transformers.Wdg(2)
        settled.append(round((official.Transformers.Tap() - 0.9) / 0.00625))
    engine = OpenDSSCase(str(feeders / "13Bus" / "IEEE13Nodeckt.dss"))  # the feeder's own
    assert [g.transformers for g in engine.case.regulators] == [("reg1",), ("reg2",), ("reg3",)]
    out = engine.solve_controlled(engine.default_scenario(), start="neutral")
    assert out.result.converged
    assert out.transformer_taps.tolist() == settled == [25, 22, 25]
    assert out.caps.tolist() == [1, 1]
    np.testing.assert_allclose(
        out.result.vpu,
        [
            dict(
                zip(
                    [n.lower() for n in official.Circuit.AllNodeNames()],
                    official.Circuit.AllBusMagPu(),
                )
            )[k]
            for k in engine.nodes
        ],
        rtol=0,
        atol=OFFICIAL_SOLUTION_PU,
    )  # official solved at the default 1e-4


def test_two_cases_in_one_process_stay_independent(feeders):
    rng = np.random.default_rng(4)
    e13, e123 = OpenDSSCase("ieee13"), OpenDSSCase("ieee123")
    s13, s123 = _random_scenario(e13, rng), _random_scenario(e123, rng)
    a13 = e13.solve(s13)
    a123 = e123.solve(s123)
    e123.solve_controlled(e123.default_scenario())
    b13 = e13.solve(s13)
    fresh = OpenDSSCase("ieee13").solve(s13)
    np.testing.assert_allclose(b13.vpu, a13.vpu, rtol=0, atol=OPENDSS_VS_OPENDSS_PU)
    np.testing.assert_allclose(fresh.vpu, a13.vpu, rtol=0, atol=OPENDSS_VS_OPENDSS_PU)
    assert len(a123.vpu) == 278 + 0 and e123.dss.Circuit.Name() == "ieee123"


def test_non_convergence_is_reported_not_raised():
    engine = OpenDSSCase(get_case("builtin:ieee13"), max_iterations=3)
    s = engine.default_scenario()
    r = engine.solve(s._replace(load_kw=s.load_kw * 6, load_kvar=s.load_kvar * 6))
    assert not r.converged
    assert np.all(np.isfinite(r.vpu))


def test_bad_scenario_shapes_are_named():
    engine = OpenDSSCase(get_case("builtin:ieee13"))
    s = engine.default_scenario()
    with pytest.raises(ValueError, match="load_kw"):
        engine.solve(s._replace(load_kw=s.load_kw[:3]))
    with pytest.raises(ValueError, match="tap positions"):
        engine.solve(s._replace(taps=np.array([40])))


def test_monitored_nodes_exclude_only_the_source():
    engine = OpenDSSCase(get_case("builtin:ieee13"))
    assert int(engine.monitored.sum()) == len(engine.nodes) - 3
    assert not any(n.startswith("sourcebus.") for n, m in zip(engine.nodes, engine.monitored) if m)


def test_ganged_ieee13_regulator_equals_the_three_single_phase_units():
    ganged = OpenDSSCase(get_case("builtin:ieee13"))
    feeder = OpenDSSCase(get_case_from_builtin_feeder())
    assert set(ganged.nodes) == set(feeder.nodes)  # same nodes; OpenDSS orders buses by element
    order = [feeder.nodes.index(n) for n in ganged.nodes]
    rng = np.random.default_rng(5)
    for _ in range(3):
        s = _random_scenario(ganged, rng)
        tap = int(s.taps[0])
        a = ganged.solve(s)
        b = feeder.solve(s._replace(taps=np.array([tap, tap, tap])))
        assert a.converged and b.converged
        np.testing.assert_allclose(a.vpu, b.vpu[order], rtol=0, atol=GANGED_REGULATOR_PU)
        assert a.p_loss_kw == pytest.approx(b.p_loss_kw, rel=OPENDSS_VS_OPENDSS_LOSS_RTOL)
    out = ganged.solve_controlled(ganged.default_scenario(), start="neutral")
    assert out.result.converged and out.transformer_taps.tolist() == out.taps.tolist()


def get_case_from_builtin_feeder():
    """The built-in 13-node feeder as it is (three single-phase regulators), with the case's PV."""
    from dataclasses import replace

    from jaxvvo.grid.cases import case_from_feeder

    generic = case_from_feeder("builtin:ieee13")
    return replace(generic, pvs=get_case("ieee13").pvs, capacitors=get_case("ieee13").capacitors)
