"""The hybrid action's unit form (DESIGN.md) and the Table II configs."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from agents.config import DDPGConfig, DQNConfig, SACConfig, get_config, table_column
from agents.spaces import ActionSpec, VVOAction, action_from_unit, action_to_unit

SPEC = ActionSpec(n_regulators=2, n_capacitors=3, n_inverters=4)


def test_action_from_unit_rounds_taps_and_thresholds_capacitors():
    disc = jnp.array([0.0, 1.0, 0.49, 0.51, 0.5])
    cont = jnp.array([-1.5, -0.25, 0.0, 2.0])
    a = action_from_unit(SPEC, disc, cont)
    np.testing.assert_array_equal(a.taps, [0, 32])
    np.testing.assert_array_equal(a.caps, [0, 1, 0])  # x > 0.5 is on, 0.5 itself is off
    np.testing.assert_allclose(a.q, [-1.0, -0.25, 0.0, 1.0])
    assert a.taps.dtype == jnp.int32 and a.caps.dtype == jnp.int32
    # tap = round(32 x): 16.4 -> 16, 16.6 -> 17
    b = action_from_unit(SPEC, jnp.array([16.4 / 32, 16.6 / 32, 0, 0, 0]), jnp.zeros(4))
    np.testing.assert_array_equal(b.taps, [16, 17])


def test_action_to_unit_inverts_from_unit_on_the_grid():
    taps = jnp.arange(33, dtype=jnp.int32)
    for t in range(33):
        a = VVOAction(
            taps=taps[jnp.array([t, 32 - t])], caps=jnp.array([0, 1, 1]), q=jnp.linspace(-1, 1, 4)
        )
        disc, cont = action_to_unit(SPEC, a)
        back = action_from_unit(SPEC, disc, cont)
        np.testing.assert_array_equal(back.taps, a.taps)
        np.testing.assert_array_equal(back.caps, a.caps)
        np.testing.assert_allclose(back.q, a.q)
    np.testing.assert_allclose(disc[:2], [32 / 32, 0.0])


def test_table_two_values_per_feeder():
    col13, col123, col8500 = (get_config("ddpg", f) for f in ("ieee13", "ieee123", "ieee8500"))
    assert (col13.hidden, col123.hidden, col8500.hidden) == ((30, 40, 80), (40, 60, 80), (120, 120))
    assert (col13.gamma, col123.gamma, col8500.gamma) == (0.95, 0.95, 0.99)
    assert (col13.noise, col123.noise, col8500.noise) == (0.07, 0.05, 0.1)
    assert col8500.hidden_activations == ("relu", "relu")
    for c in (col13, col8500):
        assert (c.actor_lr, c.critic_lr, c.tau, c.batch_size) == (1e-3, 1e-3, 0.005, 64)
        assert (c.buffer_size, c.pretrain_steps, c.reward_scale) == (3000, 500, 5.0)
    robust = get_config("robust_ddpg", "ieee13")
    assert robust.robust and robust.confidence == 0.95 and not col13.robust
    sac = get_config("sac", "123")
    assert isinstance(sac, SACConfig) and sac.hidden == (40, 60, 80)
    assert sac.hidden_activations == ("tanh", "relu", "relu")
    assert (sac.actor_lr, sac.critic_lr, sac.alpha, sac.rho) == (5e-4, 5e-4, 0.2, 0.99)
    assert sac.tau == pytest.approx(0.01)
    dqn = get_config("dqn", "ieee13")
    assert isinstance(dqn, DQNConfig) and dqn.hidden_activations == ("tanh",) * 3
    assert (dqn.lr, dqn.copy_steps, dqn.epsilon_length) == (5e-4, 30, 500)
    assert (dqn.epsilon_max, dqn.epsilon_min, dqn.q_options) == (1.0, 0.02, 100)
    with pytest.raises(dataclasses.FrozenInstanceError):
        col13.gamma = 0.5


def test_config_selection_errors_and_fallback():
    with pytest.raises(ValueError, match="unknown algorithm 'ppo'"):
        get_config("ppo")
    with pytest.raises(ValueError, match="no Table II column"):
        table_column("ieee34")
    assert table_column("ieee34", n_devices=9) == 0
    assert table_column("ckt5", n_devices=40) == 2
    assert get_config("ddpg", "ieee13", batch_size=8).batch_size == 8
    with pytest.raises(TypeError):
        get_config("ddpg", "ieee13", not_a_field=1)
    with pytest.raises(ValueError, match="hidden layers need as many"):
        DDPGConfig(hidden=(8, 8, 8, 8), gamma=0.9, noise=0.1)
