"""DDPG and robust DDPG: the update against Eqs. (16)-(21) by hand, and probe values."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from tolerances import FLOAT32_ACCUM_RTOL, FLOAT32_ATOL, FLOAT32_RTOL

from agents.config import get_config
from agents.ddpg import make_ddpg, make_robust_ddpg
from agents.networks import MLP
from agents.probes import (
    TargetAction,
    TwoStep,
    greedy_score,
    random_transitions,
    train_on_random,
    two_step_q,
)
from agents.spaces import action_to_unit

CFG = get_config("ddpg", "ieee13")
# One agent for every test here: TwoStep and TargetAction share the 13-bus action spec and a
# two-dimensional observation, so each jitted function compiles once for the whole module.
AGENT = make_ddpg(TwoStep().action_spec, 2, CFG)
INIT = jax.jit(AGENT.init)


def _on_grid_by_hand(x, n_reg):
    # taps to the nearest of the 33 positions, capacitors to 0/1, as the environment executes them
    return jnp.concatenate([jnp.round(32 * x[:, :n_reg]) / 32, (x[:, n_reg:] > 0.5) * 1.0], 1)


# the first update by hand: without TD3's target noise (a random draw), with and without twins
_NO_SMOOTHING = {"target_noise": 0.0}
_ONE_CRITIC = {"twin_critics": False, "policy_delay": 1, "target_noise": 0.0}


@pytest.mark.parametrize(
    "name,overrides",
    [
        ("ddpg_paper", {}),
        ("ddpg", _ONE_CRITIC),
        ("ddpg", _NO_SMOOTHING),
        ("ddpg", {**_ONE_CRITIC, "head_bound": 0.0, "head_penalty": 3.0}),
    ],
    ids=["paper", "rounded", "twin", "head-penalty"],
)
def test_one_update_is_eqs_16_to_21(name, overrides):
    env = TwoStep()
    spec, nd, nr = env.action_spec, env.action_spec.n_discrete, env.action_spec.n_regulators
    cfg = get_config(name, "ieee13", **overrides)
    agent = make_ddpg(spec, 2, cfg)
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    data = random_transitions(env, jax.random.PRNGKey(1), 3000)  # the same compile as below
    batch = jax.tree_util.tree_map(lambda x: x[: cfg.batch_size], data)
    new, metrics = jax.jit(agent.update)(jax.random.PRNGKey(2), state, batch)

    actor = MLP(cfg.hidden, cfg.hidden_activations, spec.n_devices)
    critic = MLP(cfg.hidden, cfg.hidden_activations, 1)

    def mu(params, s, rounded):
        z = actor.apply(params, s)
        d = jax.nn.sigmoid(z[:, :nd])
        if rounded:  # straight-through: the rounded value forward, the identity backward
            d = d + jax.lax.stop_gradient(_on_grid_by_hand(d, nr) - d)
        return jnp.concatenate([d, jnp.tanh(z[:, nd:])], axis=1)

    def qs(params, s, a):
        """[n_critics, B]"""
        one = (
            [params]
            if not cfg.twin_critics
            else [jax.tree_util.tree_map(lambda x, i=i: x[i], params) for i in range(2)]
        )
        return jnp.stack([critic.apply(p, jnp.concatenate([s, a], axis=1))[:, 0] for p in one])

    @jax.jit
    def by_hand(state, new, batch):
        a = jnp.concatenate(action_to_unit(spec, batch.action), axis=1)
        next_a = mu(state.actor_target, batch.next_obs, cfg.rounded_target)
        # Eq. (17) with the target networks (the smaller of two critics, TD3)
        y = batch.reward + cfg.gamma * (1 - batch.done) * jnp.min(
            qs(state.critic_target, batch.next_obs, next_a), 0
        )
        # Eq. (16), summed over the critics
        loss = jnp.sum(jnp.mean((qs(state.critic, batch.obs, a) - y[None]) ** 2, axis=1))

        # the actor's objective is evaluated with the updated (first) critic, Eq. (19)
        def objective(params):
            a = mu(params, batch.obs, cfg.straight_through)
            z = actor.apply(params, batch.obs)
            excess = jnp.maximum(jnp.abs(z) - cfg.head_bound, 0.0)
            penalty = cfg.head_penalty * jnp.mean(jnp.sum(excess**2, axis=1))
            return -jnp.mean(qs(new.critic, batch.obs, a)[0]) + penalty

        actor_obj, grad = jax.value_and_grad(objective)(state.actor)
        tx = optax.adam(cfg.actor_lr)
        step, _ = tx.update(grad, tx.init(state.actor), state.actor)
        stepped = optax.apply_updates(state.actor, step)
        # Eq. (21): targets move by tau towards the new online parameters
        soft = [
            jax.tree_util.tree_map(lambda o, t: cfg.tau * o + (1 - cfg.tau) * t, on, old)
            for on, old in ((new.critic, state.critic_target), (new.actor, state.actor_target))
        ]
        return loss, actor_obj, soft, stepped

    loss, actor_obj, (critic_t, actor_t), actor_new = by_hand(state, new, batch)
    np.testing.assert_allclose(metrics["critic_loss"], loss, rtol=FLOAT32_ACCUM_RTOL)
    np.testing.assert_allclose(metrics["actor_loss"], actor_obj, rtol=FLOAT32_ACCUM_RTOL)
    pairs = ((new.critic_target, critic_t), (new.actor_target, actor_t), (new.actor, actor_new))
    for got, want in pairs:
        for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            np.testing.assert_allclose(g, w, rtol=FLOAT32_RTOL, atol=FLOAT32_ATOL)
    assert int(new.step) == 1


def test_critic_learns_the_two_step_values():
    # Q(s0, a) = gamma * 1, Q(s1, a) = 1 for every action
    env = TwoStep()
    state, _, _ = train_on_random(AGENT, env, 3000)
    qs = np.asarray(two_step_q(AGENT, state, env.action_spec))
    for t, value in ((0, CFG.gamma), (1, 1.0)):
        assert abs(qs[t].mean() - value) < 0.03, (t, qs[t].mean())
        assert np.abs(qs[t] - value).max() < 0.08


def test_actor_finds_the_best_hybrid_action():
    # reward 0 at an observation-dependent tap, capacitor pattern and inverter Q; random ~ -2.5
    env = TargetAction()
    state, _, data = train_on_random(AGENT, env, 3000)
    assert float(data.reward.mean()) < -2.0
    score = greedy_score(env, AGENT, state)
    assert score["reward"] > -0.6, score
    assert score["tap_error"] < 1.0 and score["q_error"] < 0.15, score


def test_exploration_noise_is_gaussian_in_the_head_range():
    state = INIT(jax.random.PRNGKey(0))
    obs = jnp.array([1.0, 0.0])

    @jax.jit
    def draws(state):
        base = AGENT.act(jax.random.PRNGKey(0), state, obs, explore=False)
        keys = jax.random.split(jax.random.PRNGKey(1), 20_000)
        return base, jax.vmap(lambda k: AGENT.act(k, state, obs))(keys)

    base, noisy = jax.device_get(draws(state))
    # inverter heads start near tanh(0) = 0, far from the clip: q - q0 ~ N(0, noise^2)
    dev = noisy.q - base.q[None]
    np.testing.assert_allclose(dev.std(axis=0), CFG.noise, rtol=0.03)
    np.testing.assert_allclose(dev.mean(axis=0), 0.0, atol=5 * CFG.noise / np.sqrt(20_000))
    # tap heads near sigmoid(0) = 0.5 -> 16; noise 0.07 on [0, 1] is 2.24 positions
    np.testing.assert_allclose(noisy.taps.astype(float).std(), 32 * CFG.noise, rtol=0.05)


def test_robust_ddpg_is_ddpg_on_the_adversarial_state():
    env = TwoStep()
    with pytest.raises(ValueError, match="robust=True"):
        make_robust_ddpg(env.action_spec, 6, CFG)
    robust = get_config("robust_ddpg", "ieee13")
    # same learner, wider observation: [s, y_L, y_U]
    agent = make_robust_ddpg(env.action_spec, 6, robust)
    state = jax.eval_shape(agent.init, jax.random.PRNGKey(0))
    assert state.actor["params"]["Dense_0"]["kernel"].shape == (6, 30)
    assert state.critic["params"]["Dense_0"]["kernel"].shape == (2, 6 + 6, 30)  # twin critics
    assert jax.tree_util.tree_structure(state) == jax.tree_util.tree_structure(
        jax.eval_shape(make_ddpg(env.action_spec, 6, robust).init, jax.random.PRNGKey(0))
    )


def test_behaviour_cloning_pretraining_fits_the_actor_to_the_batch_actions():
    # "bc": the actor's loss is the squared distance, summed over heads, of its unit-form output
    # to the executed action's (Eq.-free: a regression on the history); "none" freezes it
    env = TwoStep()
    spec, nd = env.action_spec, env.action_spec.n_discrete
    state = INIT(jax.random.PRNGKey(0))
    batch = jax.tree_util.tree_map(
        lambda x: x[: CFG.batch_size], random_transitions(env, jax.random.PRNGKey(1), 3000)
    )
    update = jax.jit(AGENT.update, static_argnames="actor_objective")
    _, metrics = update(jax.random.PRNGKey(2), state, batch, actor_objective="bc")
    z = MLP(CFG.hidden, CFG.hidden_activations, spec.n_devices, out_scale=3e-3).apply(
        state.actor, batch.obs
    )
    head = jnp.concatenate([jax.nn.sigmoid(z[:, :nd]), jnp.tanh(z[:, nd:])], axis=1)
    target = jnp.concatenate(action_to_unit(spec, batch.action), axis=1)
    by_hand = jnp.mean(jnp.sum((head - target) ** 2, axis=1))
    np.testing.assert_allclose(metrics["actor_loss"], by_hand, rtol=FLOAT32_ACCUM_RTOL)
    frozen, _ = update(jax.random.PRNGKey(2), state, batch, actor_objective="none")
    for a, b in zip(jax.tree.leaves(frozen.actor), jax.tree.leaves(state.actor), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="actor objective 'imitate'"):
        AGENT.update(jax.random.PRNGKey(2), state, batch, actor_objective="imitate")


def test_td3_delays_the_actor_and_the_targets():
    # policy_delay 2 (the default): the first update moves the actor and both targets, the
    # second leaves them and moves only the critics
    env = TwoStep()
    assert (CFG.twin_critics, CFG.policy_delay) == (True, 2)
    data = random_transitions(env, jax.random.PRNGKey(1), 3000)
    batch = jax.tree_util.tree_map(lambda x: x[: CFG.batch_size], data)
    update = jax.jit(AGENT.update)
    s0 = INIT(jax.random.PRNGKey(0))
    s1, _ = update(jax.random.PRNGKey(2), s0, batch)
    s2, _ = update(jax.random.PRNGKey(3), s1, batch)

    def same(a, b):
        return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    assert not same(s1.actor, s0.actor) and not same(s1.actor_target, s0.actor_target)
    assert not same(s1.critic_target, s0.critic_target)
    assert same(s2.actor, s1.actor) and same(s2.actor_target, s1.actor_target)
    assert same(s2.critic_target, s1.critic_target) and not same(s2.critic, s1.critic)
