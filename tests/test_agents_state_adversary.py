"""SA-DDPG's state-adversarial regulariser on the conformal box: the box, the ascent against a
closed form (a linear policy's worst point is a vertex), the zero-width case, the update."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import FLOAT32_ATOL

from agents.config import get_config
from agents.ddpg import make_ddpg, make_robust_ddpg
from agents.probes import TargetAction, random_transitions
from agents.registry import make_agent
from agents.state_adversary import box_bounds, state_adversarial_penalty, worst_observation
from jaxvvo.env.obs import ForecastBox, ObsLayout

# observation [x0, x1, lo0, lo1, hi0, hi1, other]
BOX = ForecastBox(np.array([0, 1]), np.array([2, 3]), np.array([4, 5]))


def _obs(x, lo, hi, other=0.3):
    return jnp.asarray(np.concatenate([x, lo, hi, [other]]), jnp.float64)


def _linear(w):
    w = jnp.asarray(w, jnp.float64)
    return lambda params, obs: (obs @ w)[..., None] * params


def test_the_box_holds_the_observed_value_and_its_bounds():
    obs = _obs([0.5, -2.0], [0.0, -1.0], [1.0, 1.0])  # x1 below its bounds: widened to hold it
    x, lo, hi = box_bounds(BOX, obs)
    np.testing.assert_array_equal(np.asarray(x), [0.5, -2.0])
    np.testing.assert_array_equal(np.asarray(lo), [0.0, -2.0])
    np.testing.assert_array_equal(np.asarray(hi), [1.0, 1.0])


def test_a_linear_policy_is_pushed_to_its_worst_vertex():
    # mu(s) = w . s: ||mu(s') - mu(s)||^2 = (w . (x' - x))^2 over the box is largest at the
    # vertex x'_i = hi_i where sign(w_i) agrees with the push and lo_i elsewhere; from any start
    # the signed ascent keeps one direction and reaches it in `steps` steps of width / steps
    w = np.array([2.0, -1.0, 0.0, 0.0, 0.0, 0.0, 5.0])
    x, lo, hi = np.array([0.2, 0.1]), np.array([-0.5, -1.0]), np.array([0.6, 0.4])
    obs = _obs(x, lo, hi)
    up = np.where(w[:2] > 0, hi, lo)  # raises w . x'
    down = np.where(w[:2] > 0, lo, hi)
    best = {
        tuple(up): float(w[:2] @ (up - x)) ** 2,
        tuple(down): float(w[:2] @ (down - x)) ** 2,
    }
    for seed in range(4):
        z = worst_observation(_linear(w), 1.0, BOX, obs, jax.random.PRNGKey(seed), steps=4)
        z = tuple(np.round(np.asarray(z), 12))
        assert z in best, z
        pen = state_adversarial_penalty(_linear(w), 1.0, BOX, obs, jax.random.PRNGKey(seed),
                                        steps=4)  # fmt: skip
        np.testing.assert_allclose(float(pen), best[z], rtol=1e-12)


def test_the_iterates_stay_in_the_box_of_a_batch():
    key = jax.random.PRNGKey(0)
    obs = jax.random.normal(key, (16, 7), jnp.float64)
    params = jax.random.normal(jax.random.PRNGKey(1), (7, 3), jnp.float64)
    policy = lambda p, o: jnp.tanh(o @ p)  # noqa: E731
    z = worst_observation(policy, params, BOX, obs, jax.random.PRNGKey(2), steps=3)
    _, lo, hi = box_bounds(BOX, obs)
    assert z.shape == (16, 2)
    assert bool(jnp.all(z >= lo)) and bool(jnp.all(z <= hi))


def test_zero_width_bounds_give_no_penalty_and_no_gradient():
    obs = _obs([0.2, 0.1], [0.2, 0.1], [0.2, 0.1])
    params = jax.random.normal(jax.random.PRNGKey(1), (7, 3), jnp.float64)
    policy = lambda p, o: jnp.tanh(o @ p)  # noqa: E731
    pen, grad = jax.value_and_grad(
        lambda p: state_adversarial_penalty(policy, p, BOX, obs, jax.random.PRNGKey(0), steps=5)
    )(params)
    assert float(pen) == 0.0
    assert float(jnp.max(jnp.abs(grad))) == 0.0


def test_the_forecast_box_of_a_robust_layout_pairs_each_forecast_with_its_bounds():
    layout = ObsLayout(("a", "b", "c"), np.array([0, 1]), np.array([2]), 1, 1, robust=True)
    sl, box = layout.slices(), layout.forecast_box()
    for block, (lo, hi) in (("p_hat", ("p_lo", "p_hi")), ("q_hat", ("q_lo", "q_hi"))):
        i = np.arange(sl[block].start, sl[block].stop)
        j = np.searchsorted(box.value, i)
        np.testing.assert_array_equal(box.lo[j], np.arange(sl[lo].start, sl[lo].stop))
        np.testing.assert_array_equal(box.hi[j], np.arange(sl[hi].start, sl[hi].stop))
    with pytest.raises(ValueError, match="no conformal bounds"):
        ObsLayout(("a",), np.array([0]), np.array([0]), 1, 1).forecast_box()


def test_the_update_adds_the_penalty_and_refuses_without_the_box():
    env = TargetAction(obs_dim=7)
    spec = env.action_spec
    cfg = get_config("robust_ddpg", "ieee13", sa_weight=2.0, sa_steps=3, target_noise=0.0)
    with pytest.raises(ValueError, match="obs_box"):
        make_robust_ddpg(spec, 7, cfg)
    with pytest.raises(ValueError, match="robust"):
        get_config("ddpg", "ieee13", sa_weight=1.0)
    data = random_transitions(env, jax.random.PRNGKey(1), 64)
    agent = make_robust_ddpg(spec, 7, cfg, obs_box=BOX)
    plain = make_ddpg(spec, 7, get_config("robust_ddpg", "ieee13", target_noise=0.0))
    state = agent.init(jax.random.PRNGKey(0))
    _, metrics = jax.jit(agent.update)(jax.random.PRNGKey(2), state, data)
    _, base = jax.jit(plain.update)(jax.random.PRNGKey(2), state, data)
    assert "sa_penalty" not in base and float(metrics["sa_penalty"]) >= 0.0
    # the same critic step: the regulariser only enters the actor's loss
    np.testing.assert_allclose(
        float(metrics["critic_loss"]), float(base["critic_loss"]), atol=FLOAT32_ATOL
    )


def test_sac_adds_the_penalty_and_dqn_refuses_it():
    env = TargetAction(obs_dim=7)
    spec = env.action_spec
    cfg = get_config("sac", "ieee13", robust=True, sa_weight=1.0, sa_steps=2)
    data = random_transitions(env, jax.random.PRNGKey(1), 64)
    agent = make_agent("sac", spec, 7, cfg, obs_box=BOX)
    _, metrics = jax.jit(agent.update)(jax.random.PRNGKey(2), agent.init(jax.random.PRNGKey(0)),
                                       data)  # fmt: skip
    assert float(metrics["sa_penalty"]) > 0.0
    with pytest.raises(ValueError, match="state-adversarial"):
        make_agent("dqn", spec, 7, get_config("dqn", "ieee13", robust=True, sa_weight=1.0))
