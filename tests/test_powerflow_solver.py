"""The JAX power flow against OpenDSS (Tolerance=1e-10) and against physics: power balance from
branch flows, KCL at every node; one compile across scenarios and controls; non-convergence
as data; float32; the dense and sweep kernels; vmap over perturbed feeders."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pf_reference import arrays, model_currents, nodal_matrix
from tolerances import (
    KCL_SCALED,
    KERNELS_LOSS_RTOL,
    KERNELS_PU,
    SURROGATE_BALANCE_RTOL,
    SURROGATE_F32_PU,
    SURROGATE_LOSS_RTOL,
    SURROGATE_PU,
    SURROGATE_SOURCE_SCALED,
    SURROGATE_VMAP_PU,
)

import powerflow as pf
from jaxvvo.grid.crosscheck import random_scenarios
from jaxvvo.grid.opendss import OpenDSSCase, Scenario
from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network

N = 20  # scenarios per feeder in CI; the slow tests run 200


def stack(items):
    return Scenario(*(np.stack(c) for c in zip(*items)))


def heavy(engine, rng, n):
    """Every load x1.4 with taps at random extremes: where plain sweeps stall."""
    s0 = engine.default_scenario()
    out = []
    for _ in range(n):
        r = len(engine.case.regulators)
        out.append(
            s0._replace(
                load_kw=s0.load_kw * 1.4,
                load_kvar=s0.load_kvar * 1.4,
                taps=rng.choice([0, 32], r) if r else s0.taps,
                caps=rng.integers(0, 2, len(s0.caps)),
            )
        )
    return out


class Feeder:
    def __init__(self, spec, n, seed=0, n_heavy=0):
        self.engine = OpenDSSCase(spec)
        self.net = powerflow_network(self.engine)
        rng = np.random.default_rng(seed)
        self.scenarios = random_scenarios(self.engine, n - n_heavy, rng) + heavy(
            self.engine, rng, n_heavy
        )
        self.refs = [self.engine.solve(s) for s in self.scenarios]
        inj, ctrl = powerflow_inputs(stack(self.scenarios), self.engine.case)
        self.solve = jax.jit(lambda i, c: pf.solve_batch(self.net, i, c, max_iter=200))
        self.result = self.solve(inj, ctrl)

    def errors(self):
        base = np.asarray(self.net.out_base)
        v = np.asarray(self.result.voltages)
        dv = [np.max(np.abs(v[k] - r.voltages) / base) for k, r in enumerate(self.refs)]
        loss = [
            abs(float(self.result.p_loss_kw[k]) - r.p_loss_kw) / r.p_loss_kw
            for k, r in enumerate(self.refs)
        ]
        return max(dv), max(loss)


@pytest.fixture(scope="module")
def ieee13(feeders):
    return Feeder("ieee13", N, n_heavy=4)


@pytest.fixture(scope="module")
def ieee123(feeders):
    return Feeder("ieee123", N, n_heavy=4)


@pytest.mark.parametrize("name", ["ieee13", "ieee123"])
def test_matches_opendss(request, name):
    f = request.getfixturevalue(name)
    assert all(r.converged for r in f.refs)
    assert np.all(np.asarray(f.result.converged))
    dv, loss = f.errors()
    assert dv <= SURROGATE_PU
    assert loss <= SURROGATE_LOSS_RTOL
    # absolute, on the scale of the load: source power can be near zero under reverse flow
    scale = max(abs(r.source_kw) + r.p_loss_kw for r in f.refs)
    src = np.array([r.source_kw for r in f.refs])
    np.testing.assert_allclose(
        np.asarray(f.result.source_kw), src, rtol=0, atol=SURROGATE_SOURCE_SCALED * scale
    )
    q = np.array([r.q_loss_kvar for r in f.refs])
    np.testing.assert_allclose(
        np.asarray(f.result.q_loss_kvar), q, rtol=0, atol=SURROGATE_SOURCE_SCALED * scale
    )


@pytest.mark.parametrize("name", ["ieee13", "ieee123"])
def test_power_balance_and_kcl(request, name):
    """Losses summed over every series element from its own admittance, and the nodal
    equations, both evaluated on the surrogate's voltages."""
    f = request.getfixturevalue(name)
    fa = arrays(f.engine)
    case = f.engine.case
    n_pad = 3 * len(fa.bus_names) + 1
    real = np.zeros(n_pad, bool)
    real[fa.node_index] = True
    real[-1] = False
    for k, s in enumerate(f.scenarios):
        v = np.zeros(n_pad, complex)
        v[fa.node_index] = np.asarray(f.result.voltages[k])
        v[-1] = 0.0
        ratio = case.taps.ratio(np.asarray(s.taps))
        branch_loss = 0.0
        for a, b, y, terms, _ in fa.branches:
            yy = y + sum(t.y1 / ratio[t.group] + t.y2 / ratio[t.group] ** 2 for t in terms)
            vb = v[[3 * a, 3 * a + 1, 3 * a + 2, 3 * b, 3 * b + 1, 3 * b + 2]]
            branch_loss += np.real(vb @ np.conj(yy @ vb))
        assert float(f.result.p_loss_kw[k]) == pytest.approx(
            branch_loss / 1e3, rel=SURROGATE_LOSS_RTOL
        )
        # KCL: Y V + drawn currents = source Norton current at every node
        lt, gt = fa.loads, fa.gens
        pl = s.load_kw[lt.element] * 1e3 * lt.share
        ql = s.load_kvar[lt.element] * 1e3 * lt.share
        il = model_currents(lt, pl, ql, v[lt.node_a] - v[lt.node_b])
        gen = gt.__class__(**{**gt.__dict__, "model": np.full(gt.model.size, 11)})
        gp = np.r_[s.pv_kw, fa.gen_fixed_kw][gt.element] * 1e3 * gt.share
        gq = np.r_[s.pv_kvar, fa.gen_fixed_kvar][gt.element] * 1e3 * gt.share
        ig = model_currents(gen, gp, gq, v[gt.node_a] - v[gt.node_b])
        mismatch = nodal_matrix(fa, ratio, np.asarray(s.caps, float)) @ v
        np.add.at(mismatch, lt.node_a, il)
        np.subtract.at(mismatch, lt.node_b, il)
        np.subtract.at(mismatch, gt.node_a, ig)
        np.add.at(mismatch, gt.node_b, ig)
        sb = fa.source_bus
        mismatch[3 * sb : 3 * sb + 3] -= fa.source_y @ fa.source_e
        scale = np.max(np.abs(il)) + np.max(np.abs(ig), initial=0.0)
        # 1e-7 of the largest load current at worst: the floating delta-delta secondary of the
        # 123-bus (610, fixed only by ppm_antifloat) is the ill-conditioned node
        assert np.max(np.abs(mismatch[real])) <= KCL_SCALED * scale
        # power balance: source + generation = load + losses (+ shunt capacitors' reactive)
        p_load = np.real(np.sum((v[lt.node_a] - v[lt.node_b]) * np.conj(il)))
        p_gen = np.real(np.sum((v[gt.node_a] - v[gt.node_b]) * np.conj(ig)))
        lhs = float(f.result.source_kw[k]) + p_gen / 1e3
        assert lhs == pytest.approx(
            p_load / 1e3 + float(f.result.p_loss_kw[k]), rel=SURROGATE_BALANCE_RTOL
        )
        assert float(f.result.p_loss_kw[k]) > 0


def test_compiles_once_across_scenarios_and_controls(ieee13):
    traces = []

    @jax.jit
    def solve(inj, ctrl):
        traces.append(1)
        return pf.solve_batch(ieee13.net, inj, ctrl).vpu

    rng = np.random.default_rng(7)
    for _ in range(3):
        inj, ctrl = powerflow_inputs(
            stack(random_scenarios(ieee13.engine, 8, rng)), ieee13.engine.case
        )
        jax.block_until_ready(solve(inj, ctrl))
    single = jax.jit(lambda i, c: (traces.append(1), pf.solve(ieee13.net, i, c).vpu)[1])
    for taps in (0, 16, 32):
        s = ieee13.engine.default_scenario()._replace(taps=np.array([taps]))
        jax.block_until_ready(single(*powerflow_inputs(s, ieee13.engine.case)))
    assert len(traces) == 2  # one per function, none per scenario or control setting


def test_non_convergence_is_reported(ieee13):
    inj, ctrl = powerflow_inputs(stack(ieee13.scenarios), ieee13.engine.case)
    r = jax.jit(lambda i, c: pf.solve_batch(ieee13.net, i, c, max_iter=3))(inj, ctrl)
    assert not np.any(np.asarray(r.converged))
    assert np.all(np.asarray(r.iterations) == 3)
    assert np.all(np.asarray(r.residual) > 1e-10)
    assert np.all(np.isfinite(np.asarray(r.vpu)))


def test_dense_and_sweep_kernels_agree(ieee13):
    assert ieee13.net.plan.dense is not None
    inj, ctrl = powerflow_inputs(stack(ieee13.scenarios[:6]), ieee13.engine.case)
    run = lambda m: jax.jit(  # noqa: E731
        lambda i, c: pf.solve_batch(ieee13.net, i, c, method=m, tol=1e-12)
    )(inj, ctrl)
    a, b = run("dense"), run("sweep")
    np.testing.assert_allclose(
        np.asarray(a.voltages), np.asarray(b.voltages), rtol=0, atol=KERNELS_PU
    )
    np.testing.assert_allclose(
        np.asarray(a.p_loss_kw), np.asarray(b.p_loss_kw), rtol=KERNELS_LOSS_RTOL
    )


def test_vmap_over_perturbed_feeders_and_solve_batch(ieee13):
    """Numeric leaves vmap (source voltage here); solve_batch is vmap(solve)."""
    s = ieee13.scenarios[0]
    inj, ctrl = powerflow_inputs(s, ieee13.engine.case)
    factors = jnp.array([0.97, 1.0, 1.03])
    single = jax.jit(lambda a: pf.solve(ieee13.net.scale_source(a), inj, ctrl).vpu)
    batched = jax.jit(jax.vmap(single))(factors)
    one = np.stack([single(a) for a in factors])
    np.testing.assert_allclose(np.asarray(batched), one, rtol=0, atol=SURROGATE_VMAP_PU)
    i2, c2 = powerflow_inputs(stack([s, s]), ieee13.engine.case)
    rb = ieee13.solve(
        *(jax.tree_util.tree_map(lambda a: jnp.concatenate([a] * 10), x) for x in (i2, c2))
    )
    np.testing.assert_allclose(np.asarray(rb.vpu[1]), one[1], rtol=0, atol=SURROGATE_VMAP_PU)


def test_float32(ieee13):
    net = powerflow_network(ieee13.engine, dtype=jnp.float32)
    inj, ctrl = powerflow_inputs(stack(ieee13.scenarios), ieee13.engine.case, dtype=jnp.float32)
    r = jax.jit(lambda i, c: pf.solve_batch(net, i, c, tol=pf.DEFAULT_TOL["float32"]))(inj, ctrl)
    assert r.vpu.dtype == jnp.float32
    assert np.all(np.asarray(r.converged))
    base = np.asarray(net.out_base, dtype=float)
    v = np.asarray(r.voltages, dtype=complex)
    dv = max(np.max(np.abs(v[k] - ref.voltages) / base) for k, ref in enumerate(ieee13.refs))
    assert dv <= SURROGATE_F32_PU


@pytest.mark.parametrize("name", ["YD", "DY", "GrdYD", "YY"])
def test_four_bus_transformer_cases(feeders, name):
    f = Feeder(str(feeders / f"4Bus-{name}-Bal" / f"4Bus-{name}-Bal.DSS"), 4, seed=2)
    assert np.all(np.asarray(f.result.converged))
    dv, loss = f.errors()
    assert dv <= SURROGATE_PU
    assert loss <= SURROGATE_LOSS_RTOL


def test_ieee8500_including_every_load_x14(feeders):
    f = Feeder("ieee8500", 4, seed=1, n_heavy=2)
    assert all(r.converged for r in f.refs)
    assert np.all(np.asarray(f.result.converged))
    dv, loss = f.errors()
    assert dv <= SURROGATE_PU
    assert loss <= SURROGATE_LOSS_RTOL


def test_default_tolerance_is_the_networks_dtypes(ieee13):
    inj, ctrl = powerflow_inputs(ieee13.scenarios[0], ieee13.engine.case)
    default = pf.solve(ieee13.net, inj, ctrl)
    explicit = pf.solve(ieee13.net, inj, ctrl, tol=pf.DEFAULT_TOL["float64"])
    np.testing.assert_array_equal(np.asarray(default.voltages), np.asarray(explicit.voltages))
    assert int(default.iterations) == int(explicit.iterations)
    assert float(default.residual) <= pf.DEFAULT_TOL["float64"]


def test_wrong_input_shapes_are_named(ieee13):
    inj, ctrl = powerflow_inputs(ieee13.scenarios[0], ieee13.engine.case)
    with pytest.raises(ValueError, match="load_kw has shape"):
        pf.solve(ieee13.net, inj._replace(load_kw=inj.load_kw[:-1]), ctrl)
    with pytest.raises(ValueError, match="tap_ratio has shape"):
        pf.solve(ieee13.net, inj, ctrl._replace(tap_ratio=jnp.ones(2)))


@pytest.mark.parametrize("plain_first", [2, 12, 200])
def test_plain_sweeps_first_then_mixing(ieee13, plain_first):
    """plain_first=2 always falls back to mixing, 12 for the scenarios plain sweeps do not
    finish in 12 (10-17 here at tol 1e-10), 200 never: every result matches OpenDSS and
    reports its iterations."""
    inj, ctrl = powerflow_inputs(stack(ieee13.scenarios), ieee13.engine.case)
    kw = dict(max_iter=200, plain_first=plain_first)
    r = jax.jit(lambda i, c: pf.solve_batch(ieee13.net, i, c, **kw))(inj, ctrl)
    plain = jax.jit(lambda i, c: pf.solve_batch(ieee13.net, i, c, max_iter=200, memory=0))(
        inj, ctrl
    )
    assert np.all(np.asarray(r.converged))
    base = np.asarray(ieee13.net.out_base)
    v = np.asarray(r.voltages)
    for k, ref in enumerate(ieee13.refs):
        assert np.max(np.abs(v[k] - ref.voltages) / base) <= SURROGATE_PU
    it, it_plain = np.asarray(r.iterations), np.asarray(plain.iterations)
    kept = it_plain <= plain_first  # plain sweeps finished: their result is kept
    np.testing.assert_array_equal(it[kept], it_plain[kept])
    assert np.all(it[~kept] > plain_first)
    if plain_first == 12:
        assert kept.any() and not kept.all(), "the case should mix kept and retried scenarios"
    one = pf.solve(
        ieee13.net, *(jax.tree_util.tree_map(lambda a: a[0], x) for x in (inj, ctrl)), **kw
    )
    np.testing.assert_allclose(
        np.asarray(one.vpu), np.asarray(r.vpu[0]), rtol=0, atol=SURROGATE_VMAP_PU
    )
