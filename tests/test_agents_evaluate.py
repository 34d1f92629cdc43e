"""Deterministic rollouts and the time per decision."""

import jax
import numpy as np
import pytest

from agents.config import get_config
from agents.ddpg import make_ddpg
from agents.evaluate import decision_time_ms, rollout
from agents.probes import TwoStep


def test_rollout_follows_the_environment_and_the_greedy_policy():
    env = TwoStep()
    agent = make_ddpg(env.action_spec, env.obs_dim, get_config("ddpg"))
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    run = jax.jit(lambda s, k: rollout(env, None, agent, s, k, 6))
    record = jax.device_get(run(state, jax.random.PRNGKey(1)))
    # two-step episodes with auto-reset: rewards 0, 1, 0, 1, ...; terminal every second step
    np.testing.assert_array_equal(record["reward"], [0, 1, 0, 1, 0, 1])
    np.testing.assert_array_equal(record["terminated"], [False, True] * 3)
    np.testing.assert_array_equal(record["obs"][:, 1], [0, 1, 0, 1, 0, 1])
    # explore=False: the same decision in the same state, whatever the key
    np.testing.assert_array_equal(record["taps"][0::2], record["taps"][[0, 0, 0]])
    assert set(record) >= {"info/reward", "info/tap_mean", "q", "caps"}
    assert "info/final_obs" not in record  # arrays only when asked for
    asked = rollout(env, None, agent, state, jax.random.PRNGKey(1), 2, info_keys=["final_obs"])
    assert asked["info/final_obs"].shape == (2, env.obs_dim) and "info/tap_mean" in asked
    with pytest.raises(KeyError, match="no \\['vpu'\\]"):
        rollout(env, None, agent, state, jax.random.PRNGKey(1), 2, info_keys=["vpu"])
    assert 0 < decision_time_ms(agent, state, record["obs"][0], repeats=20) < 1000
