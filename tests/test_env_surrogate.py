"""The JAX environment against its OpenDSS twin: the same actions give the same rewards and
voltages (<= 1e-6 pu), on the same pre- and post-physics code."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import FLOAT64_EXACT, SURROGATE_LOSS_RTOL, SURROGATE_PU, SURROGATE_REWARD_ATOL

from jaxvvo.data import synthetic_series
from jaxvvo.env import VVOAction, make_env, make_params
from jaxvvo.env.core import pre_physics
from jaxvvo.env.twin import OpenDSSVVOEnv
from jaxvvo.grid import powerflow_network
from jaxvvo.grid.opendss import OpenDSSCase

powerflow = pytest.importorskip("powerflow")
if not hasattr(powerflow, "solve"):
    pytest.skip("powerflow.solve is not in this checkout", allow_module_level=True)


def _compare(engine, n_steps=10, robust=False):
    data = synthetic_series(engine)
    env = make_env(engine, robust=robust, obs_dtype=jnp.float64)
    net = powerflow_network(engine)
    params = make_params(env, engine, data, split="test", observe="forecast", network=net)
    twin = OpenDSSVVOEnv(engine, params=params, robust=robust, obs_dtype=np.float64)
    step = jax.jit(env.step)
    solve = jax.jit(lambda p, s, a: env.physics(p.network, pre_physics(env, p, s, a)))
    obs, state = jax.jit(env.reset)(jax.random.key(0), params)
    obs_t, _ = twin.reset(options={"start": int(state.t)})
    np.testing.assert_allclose(obs, obs_t, rtol=0, atol=FLOAT64_EXACT)
    rng = np.random.default_rng(0)
    spec = env.spec
    for i in range(n_steps):
        a = VVOAction(
            taps=jnp.asarray(rng.integers(4, 29, spec.n_regulators), jnp.int32),
            caps=jnp.asarray(rng.integers(0, 2, spec.n_capacitors), jnp.int32),
            q=jnp.asarray(rng.uniform(-1, 1, spec.n_inverters)),
        )
        result = solve(params, state, a)
        obs, state, reward, _, truncated, info = step(jax.random.key(i), state, a, params)
        obs_t, reward_t, _, truncated_t, info_t = twin.step(a)
        assert bool(result.converged) and bool(info["converged"]) and info_t["converged"]
        np.testing.assert_allclose(result.vpu, info_t["vpu"], rtol=0, atol=SURROGATE_PU)
        assert int(info["n_violations"]) == int(info_t["n_violations"])
        assert int(info["switchings"]) == int(info_t["switchings"])
        assert float(info["p_loss_kw"]) == pytest.approx(
            float(info_t["p_loss_kw"]), rel=SURROGATE_LOSS_RTOL
        )
        assert float(reward) == pytest.approx(
            reward_t, rel=SURROGATE_LOSS_RTOL, abs=SURROGATE_REWARD_ATOL
        )
        for k in ("v_min", "v_max", "v_mean"):
            assert abs(float(info[k]) - float(info_t[k])) <= SURROGATE_PU
        assert bool(truncated) == truncated_t
        np.testing.assert_allclose(info["final_obs"], obs_t, rtol=0, atol=FLOAT64_EXACT)


def test_surrogate_equals_opendss_twin_builtin13():
    _compare(OpenDSSCase("builtin:ieee13"), robust=True)


@pytest.mark.parametrize("name", ["ieee13", "ieee123"])
def test_surrogate_equals_opendss_twin(feeders, name):
    _compare(OpenDSSCase(name), n_steps=6)
