"""Gradients through the converged power flow (implicit differentiation) against central
finite differences: losses and a smooth over-voltage penalty, with respect to loads, inverter
reactive power, tap ratios and a feeder parameter (the source voltage)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import FD_ATOL, FD_RTOL

import powerflow as pf
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network


@pytest.fixture(scope="module")
def setup(feeders):
    engine = OpenDSSCase("ieee13")
    net = powerflow_network(engine)
    s = engine.default_scenario()
    inj, ctrl = powerflow_inputs(s, engine.case)
    inj = inj._replace(
        pv_kw=inj.pv_kw + 300.0, pv_kvar=inj.pv_kvar + jnp.array([80.0, -40.0, 20.0])
    )

    def objectives(inj, ctrl, factor):
        r = pf.solve(net.scale_source(factor), inj, ctrl, tol=1e-13, max_iter=200)
        penalty = jnp.sum(jax.nn.softplus(50.0 * (r.vpu - 1.0)) / 50.0)
        return jnp.stack([r.p_loss_kw, penalty])

    jac = jax.jit(jax.jacrev(objectives, argnums=(0, 1, 2)))(inj, ctrl, 1.0)
    return jax.jit(objectives), jac, inj, ctrl


def _fd(f, inj, ctrl, factor, which, h):
    kind, field, idx = which

    def shift(d):
        if kind == "inj":
            return f(inj._replace(**{field: getattr(inj, field).at[idx].add(d)}), ctrl, factor)
        if kind == "ctrl":
            return f(inj, ctrl._replace(**{field: getattr(ctrl, field).at[idx].add(d)}), factor)
        return f(inj, ctrl, factor + d)

    return (np.asarray(shift(h)) - np.asarray(shift(-h))) / (2 * h)


@pytest.mark.parametrize(
    ("which", "h"),
    [
        (("inj", "load_kw", 0), 0.5),
        (("inj", "load_kvar", 3), 0.5),
        (("inj", "pv_kvar", 1), 0.5),
        (("inj", "pv_kw", 2), 0.5),
        (("ctrl", "tap_ratio", 0), 1e-5),
        (("net", "source", None), 1e-6),
    ],
)
def test_gradient_matches_finite_differences(setup, which, h):
    f, jac, inj, ctrl = setup
    kind, field, idx = which
    if kind == "inj":
        g = np.asarray(getattr(jac[0], field))[:, idx]
    elif kind == "ctrl":
        g = np.asarray(getattr(jac[1], field))[:, idx]
    else:
        g = np.asarray(jac[2])
    fd = _fd(f, inj, ctrl, 1.0, which, h)
    np.testing.assert_allclose(g, fd, rtol=FD_RTOL, atol=FD_ATOL)
    assert np.all(np.abs(g) > 0)


@pytest.mark.parametrize("method", ["dense", "sweep"])
def test_gradient_under_vmap_matches_finite_differences(setup, method):
    """Under vmap the outputs come from the batch-last kernels (their value) and the tangent
    formulas (their derivative): the batched gradient of the losses still matches central
    differences, on both kernels."""
    _f, _jac, inj, ctrl = setup
    net = powerflow_network(OpenDSSCase("ieee13"))
    scale = jnp.array([0.6, 1.0, 1.3])
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, a, a]), (inj, ctrl))
    kw = batch[0].load_kw * scale[:, None]

    def total_loss(kw):
        i = batch[0]._replace(load_kw=kw)
        r = jax.vmap(lambda a, c: pf.solve(net, a, c, tol=1e-13, max_iter=200, method=method))(
            i, batch[1]
        )
        return jnp.sum(r.p_loss_kw * jnp.array([1.0, 2.0, 3.0]))

    g = np.asarray(jax.jit(jax.grad(total_loss))(kw))
    f = jax.jit(total_loss)
    h = 0.5
    for b, k in ((0, 0), (1, 4), (2, 7)):
        fd = (float(f(kw.at[b, k].add(h))) - float(f(kw.at[b, k].add(-h)))) / (2 * h)
        np.testing.assert_allclose(g[b, k], fd, rtol=FD_RTOL, atol=FD_ATOL)
        assert abs(g[b, k]) > 0
