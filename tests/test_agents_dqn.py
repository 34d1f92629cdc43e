"""Branching DQN: per-device heads, the inverter levels, epsilon, target copies, probe values."""

import jax
import jax.numpy as jnp
import numpy as np
from tolerances import FLOAT64_EXACT, FRACTION_ROUNDING

from agents.config import get_config
from agents.dqn import make_dqn
from agents.probes import (
    TargetAction,
    TwoStep,
    greedy_score,
    random_transitions,
    train_on_random,
    two_step_q,
)
from agents.spaces import VVOAction

CFG = get_config("dqn", "ieee13")
SPEC = TwoStep().action_spec
AGENT = make_dqn(SPEC, 2, CFG)
INIT = jax.jit(AGENT.init)


def test_heads_are_linear_in_the_devices():
    state = INIT(jax.random.PRNGKey(0))
    out = state.params["params"]["Dense_3"]["kernel"].shape[1]
    assert out == 33 * SPEC.n_regulators + 2 * SPEC.n_capacitors + 100 * SPEC.n_inverters  # 337


@jax.jit
def _greedy_and_explored(state, step):
    obs = jnp.array([1.0, 0.0])
    greedy = AGENT.act(jax.random.PRNGKey(0), state, obs, explore=False)
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)
    explored = jax.vmap(lambda k: AGENT.act(k, state, obs, step=step))(keys)
    return greedy, explored


def test_epsilon_is_linear_from_one_to_002_over_500_steps():
    state = INIT(jax.random.PRNGKey(0))
    for step, eps in ((0, 1.0), (250, 1.0 - 0.98 * 0.5), (500, 0.02), (5000, 0.02)):
        greedy, explored = _greedy_and_explored(state, step)
        # a random combined action equals the greedy one with probability 1/(33 4 100^3): never
        random = np.asarray(
            (explored.taps != greedy.taps[None]).any(-1)
            | (explored.caps != greedy.caps[None]).any(-1)
            | (explored.q != greedy.q[None]).any(-1)
        )
        sd = np.sqrt(eps * (1 - eps) / random.size)
        assert abs(random.mean() - eps) <= 4 * sd + FRACTION_ROUNDING, (step, random.mean(), eps)
    levels = np.unique(np.asarray(explored.q))
    assert np.isin(levels, np.linspace(-1, 1, 100).astype(levels.dtype)).all()


def test_target_is_copied_every_30_updates():
    env = TwoStep()
    state0 = INIT(jax.random.PRNGKey(0))
    data = random_transitions(env, jax.random.PRNGKey(1), 3000)

    @jax.jit
    def run(state):
        def body(s, k):
            s, _ = AGENT.update(k, s, jax.tree_util.tree_map(lambda x: x[:64], data))
            leaf = lambda p: p["params"]["Dense_0"]["kernel"]  # noqa: E731
            return s, (leaf(s.params), leaf(s.target))

        return jax.lax.scan(body, state, jax.random.split(jax.random.PRNGKey(2), 61))[1]

    online, target = jax.device_get(run(state0))
    first = np.asarray(state0.params["params"]["Dense_0"]["kernel"])
    for i in range(61):  # after update i + 1
        copied = (i + 1) // 30 * 30  # the last multiple of 30 reached
        want = first if copied == 0 else online[copied - 1]
        np.testing.assert_array_equal(target[i], want, err_msg=f"after update {i + 1}")
    assert not np.array_equal(online[28], first)


def test_stored_actions_map_to_the_nearest_level():
    state = INIT(jax.random.PRNGKey(0))
    obs = jnp.array([0.3, -0.7])

    # Q of a stored action is the mean over heads of the chosen entries: compare q = 0.0101 and
    # q = 0.0 (nearest level 50 is 1/99 = 0.0101) and q = 1 (level 99)
    def a(q):
        return VVOAction(jnp.array([16]), jnp.array([0, 1]), jnp.full((3,), q))

    q = jax.jit(AGENT.q)
    np.testing.assert_allclose(q(state, obs, a(0.0)), q(state, obs, a(1 / 99)), rtol=FLOAT64_EXACT)
    assert q(state, obs, a(0.0)) != q(state, obs, a(-1 / 99))
    np.testing.assert_allclose(q(state, obs, a(1.0)), q(state, obs, a(0.995)), rtol=FLOAT64_EXACT)


def test_every_head_learns_the_two_step_values():
    env = TwoStep()
    state, _, _ = train_on_random(AGENT, env, 3000)
    qs = np.asarray(two_step_q(AGENT, state, env.action_spec))
    for t, value in ((0, CFG.gamma), (1, 1.0)):
        assert np.abs(qs[t] - value).max() < 0.03, (t, qs[t].min(), qs[t].max())


def test_greedy_heads_find_the_best_combined_action():
    env = TargetAction()
    state, _, _ = train_on_random(AGENT, env, 3000)
    score = greedy_score(env, AGENT, state)
    assert score["reward"] > -1.0, score
    assert score["cap_accuracy"] > 0.75 and score["q_error"] < 0.4, score
