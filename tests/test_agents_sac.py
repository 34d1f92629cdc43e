"""SAC with per-device heads: sampling, log-densities, soft values on probes."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats
from tolerances import LOG_DENSITY_RTOL

from agents.base import Transition
from agents.config import get_config
from agents.losses import squashed_gaussian
from agents.networks import MLP
from agents.probes import (
    TargetAction,
    TwoStep,
    greedy_score,
    train_on_random,
    two_step_q,
)
from agents.sac import make_sac
from agents.spaces import VVOAction

CFG = get_config("sac", "ieee13")
AGENT = make_sac(TwoStep().action_spec, 2, CFG)
INIT = jax.jit(AGENT.init)


def test_squashed_gaussian_density_is_the_change_of_variables():
    mean, log_std = jnp.array([0.3, -1.0, 2.0]), jnp.array([-0.5, 0.2, -1.0])
    q, logp = squashed_gaussian(jax.random.PRNGKey(0), mean, log_std)
    u = np.arctanh(np.asarray(q, np.float64))
    by_hand = stats.norm.logpdf(u, mean, np.exp(log_std)) - np.log(1 - np.tanh(u) ** 2)
    np.testing.assert_allclose(logp, by_hand.sum(), rtol=LOG_DENSITY_RTOL)


def test_policy_samples_follow_its_own_distribution():
    state = INIT(jax.random.PRNGKey(0))
    # push the tap logits away from uniform so a wrong sampler would show
    logits = state.actor["params"]["Dense_3"]["bias"]
    state = state.replace(
        actor={
            "params": {
                **state.actor["params"],
                "Dense_3": {
                    **state.actor["params"]["Dense_3"],
                    "bias": logits.at[:33].set(jnp.linspace(-2, 2, 33, dtype=logits.dtype)),
                },
            }
        }
    )
    obs = jnp.array([0.0, 1.0])

    @jax.jit
    def draws(state):
        keys = jax.random.split(jax.random.PRNGKey(1), 20_000)
        taps = jax.vmap(lambda k: AGENT.act(k, state, obs))(keys).taps[:, 0]
        return taps, _logits(state, obs)[:33]

    taps, z = (np.asarray(x, np.float64) for x in draws(state))
    taps = taps.astype(int)
    p = np.exp(z - z.max()) / np.exp(z - z.max()).sum()
    counts = np.bincount(taps, minlength=33)
    chi2 = ((counts - 20_000 * p) ** 2 / (20_000 * p)).sum()
    assert chi2 < stats.chi2.ppf(0.999, 32), chi2


def _logits(state, obs):
    """The actor's raw outputs: 33 + 2 + 2 logits, then 3 means and 3 log-stds."""
    return MLP(CFG.hidden, CFG.hidden_activations, 33 + 2 + 2 + 6).apply(state.actor, obs)


def test_soft_q_values_on_two_steps():
    # Q(s1, a) = 1 (terminal); Q(s0, a) = gamma (1 + alpha H(pi(.|s1))): the soft value of s1
    # is its reward plus the temperature times the policy's entropy there.
    env = TwoStep()
    state, _, _ = train_on_random(AGENT, env, 2000)
    qs = np.asarray(two_step_q(AGENT, state, env.action_spec))
    assert abs(qs[1].mean() - 1.0) < 0.05, qs[1].mean()

    @jax.jit
    def entropy_at_s1(state):
        # discrete heads exactly, inverter heads by Monte Carlo on -log pi
        z = _logits(state, jnp.array([0.0, 1.0]))
        h = 0.0
        for lo, hi in ((0, 33), (33, 35), (35, 37)):
            lp = jax.nn.log_softmax(z[lo:hi])
            h -= jnp.sum(jnp.exp(lp) * lp)
        mean, log_std = z[37:40], jnp.clip(z[40:43], -5.0, 2.0)
        keys = jax.random.split(jax.random.PRNGKey(7), 20_000)
        logp = jax.vmap(lambda k: squashed_gaussian(k, mean, log_std)[1])(keys)
        return h - jnp.mean(logp)

    expected = CFG.gamma * (1.0 + CFG.alpha * float(entropy_at_s1(state)))
    assert abs(qs[0].mean() - expected) < 0.08, (qs[0].mean(), expected)
    assert expected > CFG.gamma + 0.5  # the entropy term is really there


def test_actor_finds_the_best_hybrid_action():
    env = TargetAction()
    state, _, _ = train_on_random(AGENT, env, 2000)
    score = greedy_score(env, AGENT, state)
    assert score["reward"] > -1.0, score
    assert score["cap_accuracy"] > 0.9 and score["q_error"] < 0.15, score


def test_behaviour_cloning_loss_is_the_negative_log_likelihood_and_none_freezes_the_actor():
    # the BC objective at one state and one action, by hand from the heads' logits:
    # log softmax of the chosen tap and capacitor options + the squashed Gaussian density of q
    spec = TwoStep().action_spec
    state = INIT(jax.random.PRNGKey(0))
    obs = jnp.tile(jnp.array([[0.0, 1.0]], jnp.float32), (4, 1))
    action = VVOAction(
        taps=jnp.full((4, 1), 21, jnp.int32),
        caps=jnp.tile(jnp.array([[1, 0]], jnp.int32), (4, 1)),
        q=jnp.tile(jnp.array([[0.3, -0.6, 0.0]], jnp.float32), (4, 1)),
    )
    batch = Transition(obs, action, jnp.zeros(4), obs, jnp.zeros(4, bool))
    update = jax.jit(AGENT.update, static_argnames="actor_objective")
    new, metrics = update(jax.random.PRNGKey(1), state, batch, actor_objective="bc")
    z = np.asarray(_logits(state, obs[0]), np.float64)
    n_logits = 33 + 2 + 2
    tap, c0, c1 = z[:33], z[33:35], z[35:37]
    mean, log_std = z[n_logits : n_logits + 3], np.clip(z[n_logits + 3 :], -5.0, 2.0)
    q = np.array([0.3, -0.6, 0.0])
    loglik = (
        stats.norm.logpdf(np.arctanh(q), mean, np.exp(log_std)).sum()
        - np.log(1 - q**2).sum()
        + (tap - np.log(np.exp(tap).sum()))[21]
        + (c0 - np.log(np.exp(c0).sum()))[1]
        + (c1 - np.log(np.exp(c1).sum()))[0]
    )
    np.testing.assert_allclose(metrics["actor_loss"], -loglik, rtol=LOG_DENSITY_RTOL)
    assert spec.n_discrete == 3
    frozen, _ = update(jax.random.PRNGKey(1), state, batch, actor_objective="none")
    for a, b in zip(jax.tree.leaves(frozen.actor), jax.tree.leaves(state.actor), strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(jax.tree.leaves(new.actor)[0], jax.tree.leaves(state.actor)[0])
