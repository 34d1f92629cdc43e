"""The warm start of the power flow (``solve(..., v0=...)``): from the previous half-hour's
voltages it reaches the cold solve's fixed point in fewer iterations, on both kernels; from
zeros (per scenario) it is the cold solve; from its own solution it stops after one
iteration; its implicit gradient is the cold solve's; a wrong ``v0`` shape is named."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import (
    WARM_START_GRAD_RTOL,
    WARM_START_LOSS_RTOL,
    WARM_START_PU,
)

import powerflow as pf
from jaxvvo.grid.crosscheck import random_scenarios
from jaxvvo.grid.opendss import OpenDSSCase, Scenario
from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network

TOL = 1e-12


@pytest.fixture(scope="module")
def ieee13(feeders):
    engine = OpenDSSCase("ieee13")
    net = powerflow_network(engine)
    base = engine.default_scenario()
    rng = np.random.default_rng(3)
    # consecutive half-hours: loads a few percent apart, the same taps and capacitors
    scale = 1.0 + np.cumsum(rng.normal(0.0, 0.03, 6))
    items = [base._replace(load_kw=base.load_kw * s, load_kvar=base.load_kvar * s) for s in scale]
    # and random taps, capacitors and inverter set-points
    items += random_scenarios(engine, 4, rng)
    inj, ctrl = powerflow_inputs(Scenario(*(np.stack(c) for c in zip(*items))), engine.case)
    return net, inj, ctrl


def _solve(net, method):
    return jax.jit(jax.vmap(lambda i, c, v: pf.solve(net, i, c, tol=TOL, method=method, v0=v)))


@pytest.mark.parametrize("method", ["dense", "sweep"])
def test_warm_start_reaches_the_cold_fixed_point_in_fewer_iterations(ieee13, method):
    net, inj, ctrl = ieee13
    solve = _solve(net, method)
    cold = solve(inj, ctrl, None)
    prev = jnp.roll(cold.voltages, 1, axis=0)  # each from the scenario before it
    warm = solve(inj, ctrl, prev)
    assert bool(jnp.all(warm.converged))
    np.testing.assert_allclose(warm.vpu, cold.vpu, rtol=0, atol=WARM_START_PU)
    np.testing.assert_allclose(warm.p_loss_kw, cold.p_loss_kw, rtol=WARM_START_LOSS_RTOL)
    # the consecutive half-hours (rows 1-5) start next to their solution
    assert np.all(np.asarray(warm.iterations[1:6]) < np.asarray(cold.iterations[1:6]))

    zero = solve(inj, ctrl, jnp.zeros_like(cold.voltages))  # all zero: from no load
    np.testing.assert_array_equal(zero.iterations, cold.iterations)
    np.testing.assert_array_equal(zero.vpu, cold.vpu)

    again = solve(inj, ctrl, cold.voltages)  # from the solution itself
    np.testing.assert_array_equal(again.iterations, 1)
    np.testing.assert_allclose(again.vpu, cold.vpu, rtol=0, atol=WARM_START_PU)

    # a batch where some scenarios start cold (zeros) and the others warm
    mixed = solve(inj, ctrl, prev.at[::2].set(0.0))
    np.testing.assert_array_equal(mixed.iterations[::2], cold.iterations[::2])
    np.testing.assert_array_equal(mixed.iterations[1::2], warm.iterations[1::2])
    np.testing.assert_allclose(mixed.vpu, cold.vpu, rtol=0, atol=WARM_START_PU)


def test_warm_start_value_and_gradient_are_the_cold_ones(ieee13):
    """Unbatched (the kernel's single-scenario path), the default kernel; the gradient comes
    from the same fixed-point map whichever kernel solved the forward problem."""
    net, inj, ctrl = ieee13
    inj, ctrl = jax.tree_util.tree_map(lambda a: a[3], (inj, ctrl))
    v_prev = pf.solve(net, *jax.tree_util.tree_map(lambda a: a * 1.05, (inj, ctrl))).voltages

    def objective(inj, ctrl, v0):
        r = pf.solve(net, inj, ctrl, tol=TOL, v0=v0)
        return r.p_loss_kw + jnp.sum(jax.nn.softplus(50.0 * (r.vpu - 1.0)) / 50.0)

    value_and_grad = jax.jit(jax.value_and_grad(objective, argnums=(0, 1, 2)))
    f_cold, (*g_cold, _) = value_and_grad(inj, ctrl, jnp.zeros_like(v_prev))
    f_warm, (*g_warm, g_v0) = value_and_grad(inj, ctrl, v_prev)
    np.testing.assert_allclose(f_warm, f_cold, rtol=WARM_START_LOSS_RTOL)
    leaves = zip(jax.tree_util.tree_leaves(g_cold), jax.tree_util.tree_leaves(g_warm), strict=True)
    for a, b in leaves:
        np.testing.assert_allclose(b, a, rtol=WARM_START_GRAD_RTOL, atol=0)
    assert not np.any(np.asarray(g_v0))  # the start moves the iterates, not the fixed point


def test_wrong_start_shape_is_named(ieee13):
    net, inj, ctrl = ieee13
    one = jax.tree_util.tree_map(lambda a: a[0], (inj, ctrl))
    with pytest.raises(ValueError, match="v0 has shape"):
        pf.solve(net, *one, v0=jnp.zeros(3, jnp.complex128))
