"""Algorithm 1's training loop: learning, bootstrapping, resume, seeds, no retrace."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agents.config import get_config
from agents.probes import EndlessReward, TargetAction, greedy_score, random_transitions
from agents.registry import make_agent
from agents.run import fit, load_logs
from agents.train import TrainConfig, make_trainer


def _leaves_equal(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# SAC's learning is checked on the probes in test_agents_sac (its compile is the longest here).
@pytest.mark.parametrize("algo", ["ddpg", "dqn"])
def test_short_training_improves_the_return(algo, tmp_path):
    env = TargetAction()
    cfg = get_config(algo, "ieee13")
    agent = make_agent(algo, env.action_spec, env.obs_dim, cfg)
    trainer = make_trainer(env, agent, cfg, TrainConfig(total_steps=1500, chunk_steps=500))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    untrained = float(greedy_score(env, agent, jax.jit(agent.init)(keys[0]))["reward"])
    result = fit(trainer, keys, None, tmp_path, progress=False)
    assert result.finished
    reward = result.logs["reward"]
    assert reward.shape == (2, 1500)
    # updates start once the buffer holds one minibatch (64 transitions)
    np.testing.assert_array_equal(result.logs["updated"][:, :64], False)
    assert result.logs["updated"][:, 64:].all()
    # the optimum is 0 and a random policy scores about -2.5
    first, last = reward[:, :250].mean(), reward[:, -500:].mean()
    assert last > first + 1.5, (first, last)
    for seed in range(2):
        state = jax.tree_util.tree_map(lambda x, s=seed: x[s], result.state.agent)
        score = float(greedy_score(env, agent, state)["reward"])
        assert score > max(-1.5, untrained + 1.5), (seed, score, untrained)
    # the two seeds really differ
    assert not np.array_equal(reward[0], reward[1])
    assert (tmp_path / "train_log.csv").exists() and (tmp_path / "train_log.npz").exists()


def test_truncation_bootstraps_and_termination_does_not():
    # reward 1 forever, cut every 4 steps: Q = 1 / (1 - gamma) = 2 in every state, including
    # the last one before the cut (1 if truncation were taken for termination)
    env = EndlessReward()
    cfg = get_config("ddpg", "ieee13", gamma=0.5)
    agent = make_agent("ddpg", env.action_spec, env.obs_dim, cfg)
    trainer = make_trainer(env, agent, cfg, TrainConfig(total_steps=3000, chunk_steps=3000))
    state, logs = jax.jit(trainer.train)(jax.random.PRNGKey(0), None)
    np.testing.assert_array_equal(np.asarray(logs["truncated"])[3::4], True)
    assert not np.asarray(logs["terminated"]).any()

    @jax.jit
    def q_per_step(agent_state):
        acts = jax.vmap(lambda o: agent.act(jax.random.PRNGKey(0), agent_state, o, explore=False))
        obs = jnp.eye(4, dtype=jnp.float32)
        return jax.vmap(agent.q, in_axes=(None, 0, 0))(agent_state, obs, acts(obs))

    np.testing.assert_allclose(q_per_step(state.agent), 2.0, atol=0.1)


def _resume_setup():
    env = TargetAction()
    cfg = get_config("ddpg", "ieee13")
    agent = make_agent("ddpg", env.action_spec, env.obs_dim, cfg)
    config = TrainConfig(total_steps=1100, chunk_steps=250, pretrain_steps=40)
    history = random_transitions(env, jax.random.PRNGKey(9), 200)
    return make_trainer(env, agent, cfg, config), history


def test_killed_run_resumes_to_the_same_result_without_retrace(tmp_path):
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    trainer, history = _resume_setup()
    traces, chunk = [], trainer.chunk

    def counted(*args):
        traces.append(1)
        return chunk(*args)

    trainer = trainer._replace(chunk=counted)
    whole = fit(trainer, keys, None, tmp_path / "whole", history=history, progress=False)
    assert len(traces) == 1  # five chunks, the last one partial, one trace
    assert whole.finished and whole.logs["reward"].shape == (2, 1100)
    # pre-training ran its 40 updates on the history, then one update per step
    np.testing.assert_array_equal(whole.state.agent.step, 40 + 1100)
    assert load_logs(tmp_path / "whole" / "logs" / "pretrain.npz")["critic_loss"].shape == (2, 40)

    # the same run killed after two chunks (here: stopped), with a half-written log of the third
    part = tmp_path / "part"
    first = fit(trainer, keys, None, part, history=history, progress=False, max_chunks=2)
    assert len(traces) == 1  # the compiled chunk is reused across calls
    assert not first.finished and first.logs["reward"].shape == (2, 500)
    (part / "logs" / "chunk_00002.npz").write_bytes(b"garbage from a killed run")
    # resumed by a fresh trainer, as a new process would build it
    resumed = fit(_resume_setup()[0], keys, None, part, history=history, progress=False)
    assert resumed.finished
    _leaves_equal(resumed.state, whole.state)
    for name, value in whole.logs.items():
        np.testing.assert_array_equal(resumed.logs[name], value, err_msg=name)

    with pytest.raises(ValueError, match="other settings"):
        fit(_resume_setup()[0], keys[:1], None, part, history=history, progress=False)


def test_vmap_over_seeds_equals_one_seed_at_a_time():
    # In float64 the batched and the single-seed programs agree to rounding over 300 steps. (In
    # float32, XLA's batched and unbatched matmuls round differently, by 1e-7, until one of those
    # differences flips a tap rounding, and the runs part: equality is a float64 property.)
    env = TargetAction()
    cfg = get_config("ddpg", "ieee13", param_dtype="float64")
    agent = make_agent("ddpg", env.action_spec, env.obs_dim, cfg)
    trainer = make_trainer(env, agent, cfg, TrainConfig(total_steps=300, chunk_steps=100))
    keys = jax.random.split(jax.random.PRNGKey(2), 3)
    many = jax.jit(jax.vmap(trainer.train, in_axes=(0, None)))(keys, None)
    one = jax.jit(trainer.train)
    for i in range(3):
        single = one(keys[i], None)
        picked = jax.tree_util.tree_map(lambda x, i=i: x[i], many)
        for x, y in zip(jax.tree_util.tree_leaves(picked), jax.tree_util.tree_leaves(single)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-9, atol=1e-10)
    rewards = np.asarray(many[1]["reward"])
    assert not np.array_equal(rewards[0], rewards[1]) and not np.array_equal(rewards[1], rewards[2])
