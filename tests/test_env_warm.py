"""The environment's warm start: the state carries the previous half-hour's node voltages
(zeros at an episode's start, where the solve starts from no load), and the surrogate started
from them gives the rewards and voltages of the cold start in fewer iterations."""

import jax
import jax.numpy as jnp
import numpy as np
from tolerances import WARM_START_ENV_PU, WARM_START_ENV_REWARD_RTOL

from jaxvvo.data import synthetic_series
from jaxvvo.env import VVOAction, make_env, make_params
from jaxvvo.grid import powerflow_network
from jaxvvo.grid.opendss import OpenDSSCase

N_ENVS, N_STEPS = 8, 6


def _rollout(env, params, actions):
    keys = jax.random.split(jax.random.key(0), N_ENVS)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    start = state
    vstep = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def body(state, a):
        _, state, reward, _, _, info = vstep(keys, state, a, params)
        return state, (reward, info["v_min"], info["v_max"], info["pf_iterations"])

    state, out = jax.lax.scan(body, state, actions)
    return start, state, out


def test_state_carries_voltages_and_the_warm_start_matches_the_cold(feeders):
    engine = OpenDSSCase("ieee13")
    data = synthetic_series(engine, days=3)
    net = powerflow_network(engine, dtype=jnp.float32)
    warm = make_env(engine, info_voltages=True, episode_length=48, warm_start=True)
    cold = make_env(engine, info_voltages=True, episode_length=48)
    assert warm.warm_start and not cold.warm_start
    params = make_params(
        warm, engine, data, split="all", observe="actual", network=net, dtype=jnp.float32
    )
    rng = np.random.default_rng(1)
    spec = warm.spec
    # the taps held (as a controller mostly does), capacitors and inverter Q moving
    actions = VVOAction(
        taps=jnp.full((N_STEPS, N_ENVS, spec.n_regulators), 18, jnp.int32),
        caps=jnp.asarray(rng.integers(0, 2, (N_STEPS, N_ENVS, spec.n_capacitors)), jnp.int32),
        q=jnp.asarray(rng.uniform(-1, 1, (N_STEPS, N_ENVS, spec.n_inverters)), jnp.float32),
    )
    start, end, (r_w, lo_w, hi_w, it_w) = jax.jit(lambda a: _rollout(warm, params, a))(actions)
    _, _, (r_c, lo_c, hi_c, it_c) = jax.jit(lambda a: _rollout(cold, params, a))(actions)
    assert start.voltages.shape == (N_ENVS, len(engine.nodes))
    assert start.voltages.dtype == jnp.complex64 and not np.any(np.asarray(start.voltages))
    vpu = np.abs(np.asarray(end.voltages)) / np.asarray(net.out_base)
    assert np.all((vpu > 0.8) & (vpu < 1.2))  # a solution, not zeros
    np.testing.assert_allclose(r_w, r_c, rtol=WARM_START_ENV_REWARD_RTOL)
    np.testing.assert_allclose(lo_w, lo_c, rtol=0, atol=WARM_START_ENV_PU)
    np.testing.assert_allclose(hi_w, hi_c, rtol=0, atol=WARM_START_ENV_PU)
    # the first step starts from no load in both; later ones start from the last solution
    np.testing.assert_array_equal(it_w[0], it_c[0])
    assert float(np.mean(it_w[1:])) < float(np.mean(it_c[1:]))
