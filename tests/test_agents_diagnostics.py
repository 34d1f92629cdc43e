"""agents.diagnostics against closed forms: the tap sweep on a probe with a known reward, rank
correlation against scipy, dead units of hand-set weights, behaviour of hand-made records, and
one sweep on the 13-bus case against the environment's own step."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from tolerances import FLOAT64_EXACT

from agents import get_config, make_ddpg, rollout
from agents.base import Agent
from agents.diagnostics import (
    actor_network,
    actor_params,
    critic_tap_sweep,
    head_saturation,
    policy_behaviour,
    rank,
    spearman,
    sweep_states,
    sweep_summary,
    unit_activity,
)
from agents.probes import TargetAction
from agents.spaces import ActionSpec, VVOAction

PROBE = TargetAction()


def probe_agent(*, sign=1.0, tap_shift=0):
    """A hand-built agent on :class:`TargetAction`: it plays the optimum with its tap moved by
    ``tap_shift``, and its critic is ``sign`` times the true reward."""

    def act(key, state, obs, *, step=0, explore=True):
        best = PROBE.optimal_action(obs)
        return best._replace(taps=jnp.clip(best.taps + tap_shift, 0, 32))

    def q(state, obs, action):
        return sign * PROBE.reward(obs, action)

    return Agent(init=lambda k: None, act=act, update=None, q=q)


def probe_states(n):
    return jax.vmap(PROBE.reset)(jax.random.split(jax.random.PRNGKey(7), n))


def _sweep(agent, n=16):
    obs, states = probe_states(n)
    run = jax.jit(
        lambda o, s: critic_tap_sweep(
            PROBE, None, agent, None, o, s, regulator=0, key=jax.random.PRNGKey(0)
        )
    )
    return obs, run(obs, states)


def test_true_critic_ranks_the_taps_exactly():
    obs, sw = _sweep(probe_agent(tap_shift=2))
    best = np.round(16 + 12 * np.asarray(obs[:, 0])).astype(int)
    # the other devices sit at the policy's optimal caps and q: reward -|k - tap*| / 4
    want = -np.abs(np.arange(33)[None, :] - best[:, None]) / 4.0
    np.testing.assert_allclose(sw.reward, want, rtol=0, atol=FLOAT64_EXACT)
    np.testing.assert_array_equal(sw.policy_tap, np.minimum(best + 2, 32))
    s = sweep_summary(sw)
    np.testing.assert_allclose(s["spearman"], 1.0, rtol=0, atol=FLOAT64_EXACT)
    assert np.all(s["hit"]) and np.all(s["hit1"])
    np.testing.assert_allclose(s["regret"], 0.0, rtol=0, atol=FLOAT64_EXACT)
    np.testing.assert_allclose(
        s["policy_regret"], (np.minimum(best + 2, 32) - best) / 4.0, rtol=0, atol=FLOAT64_EXACT
    )
    assert np.all(sw.converged)


def test_reversed_critic_picks_the_farthest_tap():
    obs, sw = _sweep(probe_agent(sign=-1.0))
    best = np.round(16 + 12 * np.asarray(obs[:, 0])).astype(int)
    s = sweep_summary(sw)
    np.testing.assert_allclose(s["spearman"], -1.0, rtol=0, atol=FLOAT64_EXACT)
    np.testing.assert_allclose(
        s["regret"], np.maximum(best, 32 - best) / 4.0, rtol=0, atol=FLOAT64_EXACT
    )
    assert not np.any(s["hit1"])


def test_rank_correlation_with_ties_is_scipys():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 5, 33).astype(float)  # many ties
    b = a + rng.normal(0, 2, 33)
    np.testing.assert_allclose(rank(jnp.asarray(a)), scipy.stats.rankdata(a) - 1, atol=0)
    np.testing.assert_allclose(
        spearman(jnp.asarray(a), jnp.asarray(b)),
        scipy.stats.spearmanr(a, b).statistic,
        rtol=0,
        atol=FLOAT64_EXACT,
    )
    assert float(spearman(jnp.ones(33), jnp.asarray(b))) == 0.0  # a constant critic: no order


def test_dead_and_saturated_units_of_hand_set_weights():
    config = types.SimpleNamespace(
        hidden=(3, 2), hidden_activations=("relu", "tanh"), param_dtype="float64"
    )
    # on inputs in [0.1, 1]^2: relu unit 0 always on, unit 1 never (dead), unit 2 either;
    # tanh unit 0 driven past 0.99 at every state (dead), unit 1 small
    k0 = np.array([[1.0, -1.0, 1.0], [1.0, -1.0, -1.0]])
    k1 = np.array([[100.0, 0.1], [0.0, 0.1], [0.0, 0.1]])
    k2 = np.array([[1.0], [2.0]])
    layers = {
        "Dense_0": {"kernel": k0, "bias": np.zeros(3)},
        "Dense_1": {"kernel": k1, "bias": np.zeros(2)},
        "Dense_2": {"kernel": k2, "bias": np.array([0.5])},
    }
    params = jax.tree_util.tree_map(jnp.asarray, {"params": layers})
    net = actor_network(config, params)
    assert net.out == 1
    x = np.random.default_rng(1).uniform(0.1, 1.0, (50, 2))
    out = unit_activity(net, params, jnp.asarray(x))
    np.testing.assert_allclose(out["dead"], [1 / 3, 1 / 2], rtol=0, atol=FLOAT64_EXACT)
    h1 = np.tanh(np.maximum(x @ k0, 0) @ k1)
    np.testing.assert_allclose(out["outputs"], h1 @ k2 + 0.5, rtol=0, atol=FLOAT64_EXACT)
    np.testing.assert_allclose(
        out["preact_abs"][0], np.mean(np.abs(x @ k0)), rtol=0, atol=FLOAT64_EXACT
    )


def test_actor_network_rebuilds_a_ddpg_actor():
    spec = ActionSpec(n_regulators=1, n_capacitors=2, n_inverters=3)
    config = get_config("ddpg", "ieee13", param_dtype="float64")
    agent = make_ddpg(spec, 5, config)
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (8, 5))
    net = actor_network(config, actor_params(state))
    z = jax.jit(lambda p, o: unit_activity(net, p, o)["outputs"])(state.actor, obs)
    a = jax.jit(jax.vmap(lambda o: agent.act(None, state, o, explore=False)))(obs)
    np.testing.assert_allclose(jnp.tanh(z[:, 3:]), a.q, rtol=0, atol=FLOAT64_EXACT)


def test_head_saturation_by_algorithm():
    spec = ActionSpec(n_regulators=1, n_capacitors=2, n_inverters=1)
    z = jnp.array([[10.0, 0.0, -10.0, 3.0]])
    np.testing.assert_array_equal(head_saturation("ddpg", spec, z), [[True, False, True, True]])
    tap = np.zeros(33)
    tap[4] = 20.0  # one dominant tap logit: saturated; capacitor 0 even, capacitor 1 not
    z_sac = jnp.asarray(np.concatenate([tap, [0.0, 0.0, 0.0, 9.0], [0.1, -1.0]])[None])
    np.testing.assert_array_equal(head_saturation("sac", spec, z_sac), [[True, False, True, False]])
    assert head_saturation("dqn", spec, z).shape == (1, 0)


def test_constant_policy_does_not_act_on_the_state():
    t = 96
    b = policy_behaviour(
        np.full((t, 2), 16), np.ones((t, 1), int), np.full((t, 3), -1.0), steps_per_day=48
    )
    np.testing.assert_array_equal(b["taps_std"], 0.0)
    np.testing.assert_array_equal(b["q_std"], 0.0)
    np.testing.assert_array_equal(b["q_saturated"], 1.0)
    assert bool(np.all(b["q_pinned"])) and not bool(b["acts_on_state"])
    assert float(b["discrete_changes_per_day"]) == 0.0


def test_switching_rates_of_a_known_record():
    t = 96  # two days
    taps = np.stack([np.arange(t) % 2 + 15, np.full(t, 3)], axis=1)  # reg 0 moves every step
    caps = (np.arange(t)[:, None] // 24) % 2  # switches at 24, 48, 72
    q = np.linspace(-1, 1, t)[:, None]
    b = policy_behaviour(taps, caps, q, steps_per_day=48)
    np.testing.assert_allclose(b["tap_changes_per_day"], [95 / 2, 0.0])
    np.testing.assert_allclose(b["cap_switches_per_day"], [3 / 2])
    np.testing.assert_allclose(b["cap_switch_rate"], 3 / 95)
    np.testing.assert_allclose(b["q_saturated"], [np.mean(np.abs(q) > 0.99)])
    np.testing.assert_allclose(b["taps_std"], [0.5, 0.0])
    assert bool(b["acts_on_state"]) and not bool(np.any(b["q_pinned"]))


def test_sweep_states_takes_the_rollouts_steps():
    agent = probe_agent(tap_shift=1)
    key = jax.random.PRNGKey(3)
    init = PROBE.reset(jax.random.PRNGKey(4))
    obs, states, record = sweep_states(PROBE, None, agent, None, key, init, n_states=4, every=3)
    ref = rollout(PROBE, None, agent, None, key, 12, init=init)
    for name in ("taps", "caps", "q", "reward"):
        np.testing.assert_array_equal(record[name], ref[name])
    np.testing.assert_array_equal(obs, ref["obs"][::3])
    np.testing.assert_array_equal(states.obs, ref["obs"][::3])


@pytest.fixture(scope="module")
def ieee13():
    from jaxvvo.data import synthetic_series
    from jaxvvo.env import make_env, make_params
    from jaxvvo.grid import powerflow_network
    from jaxvvo.grid.opendss import OpenDSSCase

    engine = OpenDSSCase("builtin:ieee13")
    env = make_env(engine, obs_dtype=jnp.float64)
    params = make_params(
        env, engine, synthetic_series(engine), split="test", observe="forecast",
        network=powerflow_network(engine),
    )  # fmt: skip
    return env, params


def test_ieee13_sweep_reward_is_the_environment_step(ieee13):
    env, params = ieee13
    config = get_config("ddpg", "ieee13", param_dtype="float64")
    agent = make_ddpg(env.action_spec, env.obs_dim, config)
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    obs, env_states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.PRNGKey(1), 2), params
    )
    key = jax.random.PRNGKey(2)
    sw = jax.jit(
        lambda o, es: critic_tap_sweep(env, params, agent, state, o, es, regulator=0, key=key)
    )(obs, env_states)
    assert sw.reward.shape == sw.q.shape == (2, 33)
    assert np.all(sw.converged)
    # the sweep's key per state, as critic_tap_sweep splits it (only a reset would use it)
    keys = jax.random.split(key, 2)

    @jax.jit
    def direct(k, o, es, tap):
        base = agent.act(k, state, o, explore=False)
        a = VVOAction(base.taps.at[0].set(tap), base.caps, base.q)
        return env.step(k, es, a, params)[2], agent.q(state, o, a), base.taps[0]

    for s in range(2):
        es = jax.tree_util.tree_map(lambda x, s=s: x[s], env_states)
        for tap in (0, 16, 32):
            r, q, policy_tap = direct(keys[s], obs[s], es, tap)
            np.testing.assert_allclose(sw.reward[s, tap], r, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(sw.q[s, tap], q, rtol=0, atol=FLOAT64_EXACT)
            assert int(sw.policy_tap[s]) == int(policy_tap)


def test_run_config_reads_run_json_back():
    import dataclasses
    import json

    from jaxvvo.cli.runs import run_config

    cfg = get_config("sac", "ieee123", alpha=0.1)
    run = {"algo": "sac", "agent_config": json.loads(json.dumps(dataclasses.asdict(cfg)))}
    assert run_config(run, "ieee123", 17) == cfg  # lists back to tuples
    run["agent_config"]["twin"] = True
    with pytest.raises(ValueError, match="twin"):
        run_config(run, "ieee123", 17)
