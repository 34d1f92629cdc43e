"""Algorithm 1's training loop: learning, bootstrapping, resume, seeds, no retrace."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import SEEDS_VMAP_ATOL, SEEDS_VMAP_FIRST_ATOL

from agents.config import get_config
from agents.probes import EndlessReward, TargetAction, greedy_score, random_transitions
from agents.registry import make_agent
from agents.run import fit, load_logs
from agents.train import TrainConfig, make_trainer


def _leaves_equal(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# DDPG's return is checked in the resume test below (same compile); SAC's learning on the probes
# in test_agents_sac (its training compile is the longest of all).
@pytest.mark.parametrize("algo", ["dqn"])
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
    # float64 parameters: see the vmap-over-seeds check below
    env = TargetAction()
    cfg = get_config("ddpg", "ieee13", param_dtype="float64")
    agent = make_agent("ddpg", env.action_spec, env.obs_dim, cfg)
    config = TrainConfig(total_steps=1100, chunk_steps=250, pretrain_steps=40)
    history = random_transitions(env, jax.random.PRNGKey(9), 200)
    return make_trainer(env, agent, cfg, config), history, agent


def test_seeds_vmapped_killed_and_resumed_give_the_single_seed_result(tmp_path):
    """One DDPG run on a probe, 2 seeds: it learns; vmapped over seeds (fit) it equals each
    seed's own ``train``; killed after two chunks and resumed by a fresh trainer it equals the
    uninterrupted run exactly; its chunks compile once."""
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    trainer, history, agent = _resume_setup()
    traces, chunk, train = [], trainer.chunk, trainer.train

    def counted(*args):
        traces.append(1)
        return chunk(*args)

    trainer = trainer._replace(chunk=counted)
    whole = fit(trainer, keys, None, tmp_path / "whole", history=history, progress=False)
    assert len(traces) == 1  # five chunks, the last one partial, one trace
    assert whole.finished and whole.logs["reward"].shape == (2, 1100)
    # and DDPG learned: the optimum is 0, a random policy scores about -2.5
    reward = whole.logs["reward"]
    assert reward[:, -300:].mean() > reward[:, :100].mean() + 1.0, reward.mean(axis=0)
    for seed in range(2):
        state = jax.tree_util.tree_map(lambda x, s=seed: x[s], whole.state.agent)
        assert float(greedy_score(TargetAction(), agent, state)["reward"]) > -1.0
    # pre-training ran its 40 updates on the history, then one update per step
    np.testing.assert_array_equal(whole.state.agent.step, 40 + 1100)
    assert load_logs(tmp_path / "whole" / "logs" / "pretrain.npz")["critic_loss"].shape == (2, 40)
    assert not np.array_equal(reward[0], reward[1])  # the seeds' keys really differ

    # vmapped over seeds (fit's init, pre-training and chunks) = each seed's train(key), up to
    # rounding: XLA's batched and unbatched matmuls round differently (1e-16 in float64), and
    # training amplifies that about tenfold per 100 steps until, near step 700, one tap rounds the
    # other way and the runs part. So the rewards agree to 1e-7 over the first 400 steps (the
    # difference there is 2e-9; in float32 the first flip comes within 300 steps).
    one = jax.jit(train)
    for i in range(2):
        _, logs = one(keys[i], None, history)
        np.testing.assert_allclose(
            whole.logs["reward"][i, :400], logs["reward"][:400], atol=SEEDS_VMAP_ATOL
        )
        np.testing.assert_allclose(
            whole.logs["reward"][i, :10], logs["reward"][:10], atol=SEEDS_VMAP_FIRST_ATOL
        )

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


def test_normalised_rewards_are_the_rewards_divided_by_their_mean_magnitude():
    # with normalisation the learner sees r / mean|r_history|: pre-training on a history equals,
    # leaf for leaf, pre-training without normalisation on that history's rewards divided by it
    env = TargetAction()
    history = random_transitions(env, jax.random.PRNGKey(9), 200)
    scale = float(np.mean(np.abs(np.asarray(history.reward))))
    config = TrainConfig(total_steps=10, chunk_steps=10, pretrain_steps=30)
    states = []
    for normalize, hist in (
        (True, history),
        (False, history._replace(reward=history.reward / scale)),
    ):
        cfg = get_config("ddpg", "ieee13", param_dtype="float64", normalize_rewards=normalize)
        agent = make_agent("ddpg", env.action_spec, env.obs_dim, cfg)
        trainer = make_trainer(env, agent, cfg, config)
        state = jax.jit(trainer.init)(jax.random.PRNGKey(0), None, hist)
        states.append(jax.jit(trainer.pretrain)(state)[0])
    np.testing.assert_allclose(float(states[0].reward_scale), scale, rtol=1e-12)
    assert float(states[1].reward_scale) == 1.0
    for a, b in zip(*(jax.tree_util.tree_leaves(s.agent) for s in states), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-12)


def test_without_a_history_the_scale_comes_from_an_exploratory_rollout():
    # TargetAction's reward under a near-random initial policy: mean |r| about 2.5 (see probes)
    env = TargetAction()
    cfg = get_config("ddpg", "ieee13")
    agent = make_agent("ddpg", env.action_spec, env.obs_dim, cfg)
    trainer = make_trainer(env, agent, cfg, TrainConfig(total_steps=10, chunk_steps=10))
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), None)
    assert 0.5 < float(state.reward_scale) < 5.0
    paper = get_config("ddpg_paper", "ieee13")
    trainer = make_trainer(env, make_agent("ddpg_paper", env.action_spec, 2, paper), paper)
    assert float(jax.jit(trainer.init)(jax.random.PRNGKey(0), None).reward_scale) == 1.0


def test_critic_warmup_leaves_the_actor_as_it_was_pretrained():
    # the first critic_warmup steps' updates train the critic only; later ones both
    env = TargetAction()
    cfg = get_config("ddpg", "ieee13", critic_warmup=100, pretrain_actor="bc")
    agent = make_agent("ddpg", env.action_spec, env.obs_dim, cfg)
    history = random_transitions(env, jax.random.PRNGKey(9), 200)
    config = TrainConfig(total_steps=150, chunk_steps=50, pretrain_steps=20)
    trainer = make_trainer(env, agent, cfg, config)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), None, history)
    state, _ = jax.jit(trainer.pretrain)(state)
    pretrained = state.agent
    chunk = jax.jit(trainer.chunk)
    for c in range(3):
        state, logs = chunk(state, None, jnp.int32(50))
        same_actor = all(
            np.array_equal(a, b)
            for a, b in zip(jax.tree.leaves(state.agent.actor), jax.tree.leaves(pretrained.actor))
        )
        # the history's 200 transitions fill more than a minibatch: updates from the first step
        assert bool(np.asarray(logs["updated"]).all())
        assert same_actor == (c < 2), c
    assert not np.array_equal(
        jax.tree.leaves(state.agent.critic)[0], jax.tree.leaves(pretrained.critic)[0]
    )
