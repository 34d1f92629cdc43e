"""Arrangements of real feeders on circuits of our own: an open-delta pair of single-phase
regulators beside a jumper (solved exactly with its taps held, and with taps a case controls:
against OpenDSS, its gradient, the IEEE 13-node commands with such a pair through the
cross-check; refused with a reason without the jumper or with a switch across a unit), a
feeder whose scripts make OpenDSS write a file, and elements the power flow refuses by name."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dss_circuits import ieee13_open_delta, write_circuit
from tolerances import FD_ATOL, FD_RTOL, REGIME_LOSS_RTOL, REGIME_PU

import powerflow as pf
from jaxvvo.grid.cases import RegulatorGroup, get_case
from jaxvvo.grid.crosscheck import TOLERANCES, crosscheck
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


def _control(winding=2):
    return "".join(
        f"New RegControl.c{k} transformer=od{k} winding={winding} vreg=120 band=2 ptratio=104\n"
        for k in (1, 2)
    )


def _ganged(case):
    """The case with the pair as one regulator group (one tap drives both units)."""
    return dataclasses.replace(case, regulators=(RegulatorGroup("bank", ("od1", "od2")),))


def _against_opendss(engine, net, seed, n, **options):
    """Worst (|dV| pu, loss relative error) over ``n`` random load levels and taps."""
    rng = np.random.default_rng(seed)
    worst_v = worst_loss = 0.0
    for _ in range(n):
        s = engine.default_scenario()
        scale = rng.uniform(0.3, 1.5)
        taps = rng.integers(0, engine.case.taps.positions, len(engine.case.regulators))
        s = s._replace(load_kw=s.load_kw * scale, load_kvar=s.load_kvar * scale, taps=taps)
        ref = engine.solve(s)
        r = pf.solve(net, *powerflow_inputs(s, engine.case), tol=1e-12, **options)
        assert bool(r.converged)
        dv = np.abs(np.asarray(r.voltages) - ref.voltages) / np.asarray(net.out_base)
        worst_v = max(worst_v, float(dv.max()))
        worst_loss = max(worst_loss, abs(float(r.p_loss_kw) / ref.p_loss_kw - 1.0))
    return worst_v, worst_loss


@pytest.mark.parametrize(
    ("winding", "ganged", "method"),
    [(2, False, "dense"), (1, True, "sweep")],
)
def test_controlled_open_delta_matches_opendss(tmp_path, winding, ganged, method):
    """A case controlling the pair's taps (each unit its own group, or both one group; the tap
    on the downstream or the upstream winding) at random taps and loads, on both kernels."""
    path = _write(tmp_path, "opendeltactl", OPEN_DELTA, _control(winding))
    case = get_case(path)
    engine = OpenDSSCase(_ganged(case) if ganged else case)
    assert len(engine.case.regulators) == (1 if ganged else 2)
    net = powerflow_network(engine)
    dv, loss = _against_opendss(engine, net, seed=winding, n=4, method=method)
    assert dv < REGIME_PU
    assert loss < REGIME_LOSS_RTOL


def test_open_delta_taps_gradient_matches_finite_differences(tmp_path):
    """d loss / d tap ratio of each unit of a controlled pair through the implicitly
    differentiated fixed point."""
    engine = OpenDSSCase(_write(tmp_path, "opendeltagrad", OPEN_DELTA, _control()))
    net = powerflow_network(engine)
    inj, ctrl = powerflow_inputs(engine.default_scenario(), engine.case)

    def loss(tap_ratio):
        r = pf.solve(net, inj, ctrl._replace(tap_ratio=tap_ratio), tol=1e-13, max_iter=200)
        return r.p_loss_kw

    t0, h = jnp.array([1.025, 0.99375]), 1e-5
    g = jax.jit(jax.grad(loss))(t0)
    for k in range(2):
        step = jnp.zeros(2).at[k].set(h)
        fd = (loss(t0 + step) - loss(t0 - step)) / (2 * h)
        np.testing.assert_allclose(g[k], fd, rtol=FD_RTOL, atol=FD_ATOL)
        assert abs(float(g[k])) > 0


@pytest.mark.parametrize(
    ("change", "why"),
    [
        # no jumper: the secondary's common phase is held by ppm_antifloat alone
        (("New Line.jumper bus1=u.2 bus2=d.2 phases=1 switch=y\n", ""), "od1.*common phase"),
        # a switch across a regulated phase shorts the unit
        (
            ("switch=y\n", "switch=y\nNew Line.byp bus1=u.1 bus2=d.1 phases=1 switch=y\n"),
            r"beside Line\.jumper, Line\.byp.*shorts the regulator",
        ),
    ],
)
def test_controlled_open_delta_refusals_name_why(tmp_path, change, why):
    path = _write(tmp_path, "opendeltabad", OPEN_DELTA.replace(*change), _control())
    with pytest.raises(pf.UnsupportedElementError, match=why):
        powerflow_network(OpenDSSCase(path))


def test_ieee13_with_open_delta_regulators_crosschecks_in_float32(tmp_path):
    """The IEEE 13-node commands with their regulator bank as a controlled open-delta pair
    beside a jumper pass the float32 cross-check (float64 and 200 scenarios: ``-m slow``)."""
    s = crosscheck(
        ieee13_open_delta(tmp_path), scenarios=12, seed=3, dtype="float32", progress=False
    )
    tol_v, tol_loss = TOLERANCES["float32"]
    assert s["converged_frac"] == 1.0
    assert s["max_dv_pu"] <= tol_v
    assert s["max_loss_rel_err"] <= tol_loss


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_ieee13_with_open_delta_regulators_two_hundred_scenarios(tmp_path, dtype):
    s = crosscheck(ieee13_open_delta(tmp_path), scenarios=200, seed=11, dtype=dtype, progress=False)
    tol_v, tol_loss = TOLERANCES[dtype]
    assert s["missed"] == 0
    assert s["converged_frac"] == 1.0
    assert s["max_dv_pu"] <= tol_v
    assert s["max_loss_rel_err"] <= tol_loss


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
