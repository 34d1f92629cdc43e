"""Load models 3, 4, 6, 7 and 8 (and 1 beside them): each row's current against ``Load.pas``
written out, OpenDSS on a circuit that pushes every model in wye and delta, 1-, 2- and
3-phase, below Vminpu and above Vmaxpu, and gradients through each against finite
differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dss_circuits import source_sweep
from load_model_cases import LOAD_MODELS_FEEDER, load_pas_current
from tolerances import (
    FD_ATOL,
    FD_RTOL,
    LOAD_MODEL_RTOL,
    REGIME_LOSS_RTOL,
    REGIME_PU,
    REGIME_SOURCE_RTOL,
)

import powerflow as pf
from jaxvvo.grid.surrogate import powerflow_inputs
from powerflow.load_models import regime_table
from powerflow.loads import row_currents

VB = 240.0
#: (model, CVRwatts, CVRvars, ZIPV) of the rows the closed-form test evaluates.
ROWS = [
    (3, 1.0, 2.0, None),
    (4, 1.0, 2.0, None),
    (4, 0.8, 3.0, None),
    (4, 0.0, 1.0, None),
    (4, 2.0, 2.5, None),
    (6, 1.0, 2.0, None),
    (7, 1.0, 2.0, None),
    (8, 1.0, 2.0, (0.3, 0.3, 0.4, 0.2, 0.5, 0.3, 0.0)),
    (8, 1.0, 2.0, (0.5, 0.2, 0.3, 0.6, 0.1, 0.3, 0.42)),
    (1, 1.0, 2.0, None),
    (2, 1.0, 2.0, None),
    (5, 1.0, 2.0, None),
]


def test_currents_match_load_pas():
    """Every model in every regime (Vlowpu 0.4, Vminpu 0.9, Vmaxpu 1.05), with a LoadMult
    of 0.8 so the fixed-Q models hold the kvar without it."""
    n = len(ROWS)
    vpu = np.array([0.3, 0.41, 0.43, 0.6, 0.8, 0.89, 0.93, 1.0, 1.04, 1.06, 1.2])
    w, var, mult = 3000.0, 1400.0, 0.8
    table, features = regime_table(
        model=np.array([r[0] for r in ROWS]),
        vbase=np.full(n, VB),
        vmin=np.full(n, 0.9),
        vmax=np.full(n, 1.05),
        vlow=np.full(n, 0.4),
        sign=np.ones(n),
        cvr_watts=np.array([r[1] for r in ROWS]),
        cvr_vars=np.array([r[2] for r in ROWS]),
        zipv=np.array([r[3] or (0.0,) * 7 for r in ROWS]),
        qscale=np.array([1 / mult if r[0] in (6, 7) else 1.0 for r in ROWS]),
    )
    assert features.split and features.power and features.cutoff
    v = vpu[None, :] * VB * np.exp(1j * np.linspace(-2.5, 2.5, vpu.size))[None, :]
    v = np.broadcast_to(v, (n, vpu.size))
    ours = np.asarray(row_currents(v, np.full(v.shape, w), np.full(v.shape, var), table, features))
    for i, (model, cw, cv, zipv) in enumerate(ROWS):
        for j in range(vpu.size):
            ref = load_pas_current(
                model,
                v[i, j],
                w,
                var,
                VB,
                vmin=0.9,
                vmax=1.05,
                vlow=0.4,
                cvr=(cw, cv),
                zipv=zipv,
                var_base=var / mult,
            )
            assert ours[i, j] == pytest.approx(ref, rel=LOAD_MODEL_RTOL), (model, vpu[j])


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """The circuit at several source voltages (one network, one compile)."""
    return source_sweep(tmp_path_factory.mktemp("loadmodels"), "loadmodels", LOAD_MODELS_FEEDER)


def _phase_pu(dss):
    """Per load, the per-unit voltage across each of its phases as Load.pas sees it."""
    out = {}
    i = dss.Loads.First()
    while i:
        name, kv = dss.Loads.Name(), dss.Loads.kV()
        nph, ncond = dss.CktElement.NumPhases(), dss.CktElement.NumConductors()
        v = np.asarray(dss.CktElement.Voltages())
        v = (v[0::2] + 1j * v[1::2])[:ncond]
        if dss.Loads.IsDelta():
            vb = kv * 1e3
            across = [v[k] - v[(k + 1) % ncond] for k in range(nph)]
        else:
            vb = kv * 1e3 / np.sqrt(3.0) if nph > 1 else kv * 1e3
            across = [v[k] - v[nph] if ncond > nph else v[k] for k in range(nph)]
        out[name] = np.abs(np.asarray(across)) / vb
        i = dss.Loads.Next()
    return out


PUS = [0.45, 0.7, 0.85, 1.0, 1.2]


@pytest.mark.parametrize("pu", PUS)
def test_every_model_matches_opendss(models, pu):
    make, net, solve = models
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


def test_source_voltages_cover_every_regime(models):
    """The voltages of the test above take every load below its Vminpu and above its
    Vmaxpu (and the 0.45 pu case below Vlowpu), so each regime is cross-checked."""
    make, _net, _solve = models
    seen = {}
    for pu in PUS:
        engine = make(pu)
        assert engine.solve(engine.default_scenario()).converged
        for name, v in _phase_pu(engine.dss).items():
            seen.setdefault(name, []).extend(v.tolist())
    dss = make(1.0).dss
    for name, v in seen.items():
        dss.Loads.Name(name)
        assert min(v) < dss.Loads.Vminpu() and max(v) > dss.Loads.Vmaxpu(), name
    assert min(min(v) for v in seen.values()) < 0.5


@pytest.fixture(scope="module")
def gradients(models):
    make, net, _solve = models
    engine = make(1.0)
    inj, ctrl = powerflow_inputs(engine.default_scenario(), engine.case)

    def objectives(load_kw, load_kvar, factor):
        i = inj._replace(load_kw=load_kw, load_kvar=load_kvar)
        r = pf.solve(net.scale_source(factor), i, ctrl, tol=1e-13, max_iter=300)
        return jnp.stack([r.p_loss_kw, jnp.sum(r.vpu)])

    f = jax.jit(objectives)
    jac = jax.jit(jax.jacrev(objectives, argnums=(0, 1, 2)))
    return f, jac, inj


@pytest.mark.parametrize(
    "pu",
    [pytest.param(0.7, marks=pytest.mark.slow), 1.0, pytest.param(1.2, marks=pytest.mark.slow)],
)
def test_gradients_match_finite_differences(gradients, pu):
    """d(loss, sum vpu) / d(every load's kW and kvar, the source voltage), in the regime
    each source voltage puts the loads in."""
    f, jac, inj = gradients
    kw, kvar = inj.load_kw, inj.load_kvar
    jk, jq, js = (np.asarray(x) for x in jac(kw, kvar, pu))
    # along random directions through every load's kW and kvar at once
    rng = np.random.default_rng(0)
    h = 1e-3
    for which in (0, 1):
        d = jnp.asarray(rng.uniform(-1.0, 1.0, kw.size))
        dp, dq = (d, 0.0 * d) if which == 0 else (0.0 * d, d)
        fd = (
            np.asarray(f(kw + h * dp, kvar + h * dq, pu))
            - np.asarray(f(kw - h * dp, kvar - h * dq, pu))
        ) / (2 * h)
        g = (jk if which == 0 else jq) @ np.asarray(d)
        np.testing.assert_allclose(g, fd, rtol=FD_RTOL, atol=FD_ATOL)
    hs = 1e-6
    fd_s = (np.asarray(f(kw, kvar, pu + hs)) - np.asarray(f(kw, kvar, pu - hs))) / (2 * hs)
    np.testing.assert_allclose(js, fd_s, rtol=FD_RTOL, atol=FD_ATOL)
    assert np.all(np.abs(jk[0]) > 0)
