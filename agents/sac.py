"""SAC with a policy factored over the devices (linear in their number) and twin critics.

How the paper is read (Section IV.C, Table II): the SAC benchmark has "a neural network structure
decoupled from devices, scaling linearly with the number of devices rather than exponentially".

- **Actor**: one MLP torso (Table II hidden sizes, tanh-relu-relu) with, per discrete device, a
  categorical head (33 logits per regulator, 2 per capacitor) and, per inverter, a squashed
  Gaussian head (mean, log-std; ``q = tanh(u)``). The policy is the product of the per-device
  distributions, so its log-density and entropy are sums over devices and the output count is
  ``33 R + 2 C + 2 G``.
- **Critics**: two MLPs (same sizes) on ``[s, one_hot(taps, caps), q]``: the action enters as
  per-device one-hots (again linear in the devices), the clipped double-Q minimum is used.
- **Actor loss**: ``E[alpha (log pi_c(q|s) - H_d(s)) - min_i Q_i(s, a)]`` with the exact categorical
  entropy ``H_d`` of the discrete heads and a reparameterised inverter sample; the discrete sample
  enters the critic as a straight-through one-hot (the sampled one-hot forward, the gradient of
  the probabilities backward, as DreamerV2's categorical latents), so one critic call serves all
  devices; a Gumbel-softmax relaxation would need one random draw per option instead of per
  device, which costs more than the rest of the update on a CPU.
- **Critic target**: ``r + gamma (1 - done) V(s')`` with
  ``V(s') = min_i Q'_i(s', a') - alpha (log pi_c(q'|s') - H_d(s'))`` and ``a' ~ pi(s')``;
  replacing the sampled discrete log-probability by its expectation (the entropy) keeps the
  estimate unbiased and lowers its variance.
- **Table II**: Adam 5e-4 for actor and critics, ``alpha`` 0.2 fixed (no automatic tuning),
  smoothing ``rho`` 0.99 read as ``target <- rho target + (1 - rho) online`` (``tau`` 0.01).
- **Pre-training** (``actor_objective``): ``"bc"`` maximises the likelihood of the historical
  actions (behaviour cloning) while the critics learn their values; ``"none"`` updates the
  critics only.
- **State-adversarial regulariser** (``sa_weight > 0``, on the robust state): the actor's loss
  adds ``sa_weight`` times the squared change of its probabilities and inverter means between
  the observation and the worst one whose forecasts lie inside their conformal bounds
  (:mod:`agents.state_adversary`); the factory then needs the observation's ``obs_box``.
- **Acting**: ``explore=True`` samples the policy; ``explore=False`` takes each categorical's mode
  and ``tanh(mean)``.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from agents.base import Agent, Transition, check_actor_objective, check_batch
from agents.config import SACConfig
from agents.losses import gradient_step, mse, soft_update, squashed_gaussian, td_target
from agents.networks import MLP, Branches, apply_twin, critic_input, init_twin
from agents.spaces import ActionSpec, VVOAction
from agents.state_adversary import state_adversarial_penalty
from jaxvvo.env.obs import ForecastBox

__all__ = ["SACState", "make_sac"]

_LOG_STD_MIN, _LOG_STD_MAX = -5.0, 2.0


@struct.dataclass
class SACState:
    """Actor, twin critics (stacked on a leading axis of 2) and their targets, Adam states."""

    actor: dict
    critic: dict
    critic_target: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array


def make_sac(
    spec: ActionSpec, obs_dim: int, config: SACConfig, *, obs_box: ForecastBox | None = None
) -> Agent:
    """SAC on observations of size ``obs_dim`` controlling the devices of ``spec``.

    ``obs_box``: where the forecasts and their bounds sit in the observation, for the
    state-adversarial regulariser (needed where ``config.sa_weight > 0``, ignored otherwise).
    """
    chex.assert_scalar_positive(obs_dim)
    if config.sa_weight > 0 and obs_box is None:
        raise ValueError(
            "SAC with sa_weight > 0 needs the observation's obs_box "
            "(env.layout.forecast_box() of a robust environment)"
        )
    if spec.n_discrete < 1:
        raise ValueError("make_sac: the action spec has no regulator or capacitor")
    heads = Branches(spec.discrete_sizes)
    sizes = jnp.asarray(heads.sizes, jnp.int32)
    upper = np.triu(np.ones((heads.width, heads.width)))
    n_logits, n_inv = heads.total, spec.n_inverters
    acts = config.hidden_activations
    actor = MLP(config.hidden, acts, n_logits + 2 * n_inv, param_dtype=config.param_dtype)
    critic = MLP(config.hidden, acts, 1, param_dtype=config.param_dtype)
    actor_tx = optax.adam(config.actor_lr)
    critic_tx = optax.adam(config.critic_lr)
    alpha = config.alpha

    def distribution(params, obs):
        """``(log_probs[..., D, K], mean[..., G], log_std[..., G])`` of the factored policy."""
        z = actor.apply(params, obs)
        log_probs = jax.nn.log_softmax(heads.pad(z[..., :n_logits]), axis=-1)
        mean = z[..., n_logits : n_logits + n_inv]
        log_std = jnp.clip(z[..., n_logits + n_inv :], _LOG_STD_MIN, _LOG_STD_MAX)
        return log_probs, mean, log_std

    def entropy(log_probs):
        """Summed categorical entropy of the discrete heads, ``[...]``."""
        return -jnp.sum(jnp.exp(log_probs) * log_probs, axis=(-2, -1))

    def sample(key, params, obs, straight_through: bool = False):
        """A policy sample: ``(one_hot[..., sum K], choice[..., D], q[..., G], log_pi_c, H_d)``.

        Categoricals are drawn by inverting their CDF with one uniform per device (a Gumbel draw
        needs one per option and costs most of an update on a CPU). With ``straight_through`` the
        one-hot carries the gradient of the probabilities (``hard + p - stop_gradient(p)``).
        """
        kd, kc = jax.random.split(key)
        log_probs, mean, log_std = distribution(params, obs)
        probs = jnp.exp(log_probs)
        u = jax.random.uniform(kd, (*log_probs.shape[:-1], 1), log_probs.dtype)
        # The CDF as a product with a triangular matrix: XLA's cumsum is slow on a CPU.
        below = jnp.sum(probs @ upper.astype(probs.dtype) < u, axis=-1)
        choice = jnp.minimum(below, jnp.broadcast_to(sizes - 1, below.shape))
        hard = jax.nn.one_hot(choice, heads.width, dtype=probs.dtype)
        if straight_through:
            hard = hard + probs - jax.lax.stop_gradient(probs)
        q, log_pi_c = squashed_gaussian(kc, mean, log_std)
        return heads.flatten(hard), choice, q, log_pi_c, entropy(log_probs)

    def q_values(params, obs, one_hot, q):
        """``[2, ...]``: both critics."""
        return apply_twin(critic, params, critic_input(obs, one_hot, q))[..., 0]

    def log_likelihood(params, obs, action: VVOAction):
        """``log pi(a | s)`` of an executed action ``[...]`` (behaviour cloning): the categorical
        log-probabilities of its taps and capacitor states plus the squashed Gaussian density
        of its ``q``."""
        log_probs, mean, log_std = distribution(params, obs)
        choice = jnp.concatenate([action.taps, action.caps], axis=-1).astype(jnp.int32)
        hot = jax.nn.one_hot(choice, heads.width, dtype=log_probs.dtype)
        discrete = jnp.sum(jnp.where(hot > 0, log_probs, 0.0), axis=(-2, -1))
        q = jnp.clip(action.q.astype(mean.dtype), -1.0 + 1e-6, 1.0 - 1e-6)
        u = jnp.arctanh(q)
        eps = (u - mean) * jnp.exp(-log_std)
        log_normal = -0.5 * jnp.square(eps) - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
        return discrete + jnp.sum(log_normal - jnp.log1p(-jnp.square(q)), axis=-1)

    def encode(action: VVOAction, dtype):
        choice = jnp.concatenate([action.taps, action.caps], axis=-1).astype(jnp.int32)
        return heads.one_hot(choice, dtype), action.q.astype(dtype)

    def init(key: jax.Array) -> SACState:
        ka, kc = jax.random.split(key)
        obs = jnp.zeros((obs_dim,), jnp.float32)
        a_params = actor.init(ka, obs)
        c_params = init_twin(critic, kc, critic_input(obs, jnp.zeros((n_logits + n_inv,))))
        return SACState(
            actor=a_params,
            critic=c_params,
            critic_target=c_params,
            actor_opt=actor_tx.init(a_params),
            critic_opt=critic_tx.init(c_params),
            step=jnp.int32(0),
        )

    def act(key, state: SACState, obs, *, step=0, explore: bool = True):
        del step
        chex.assert_axis_dimension(obs, -1, obs_dim)
        if explore:
            _, choice, q, _, _ = sample(key, state.actor, obs)
        else:
            log_probs, mean, _ = distribution(state.actor, obs)
            choice, q = jnp.argmax(log_probs, axis=-1), jnp.tanh(mean)
        r = spec.n_regulators
        choice = choice.astype(jnp.int32)
        return VVOAction(taps=choice[..., :r], caps=choice[..., r:], q=q)

    def policy_heads(params, obs):
        """``[..., D K + G]``: the probabilities and inverter means the regulariser compares."""
        log_probs, mean, _ = distribution(params, obs)
        flat = jnp.exp(log_probs).reshape(*log_probs.shape[:-2], -1)
        return jnp.concatenate([flat, jnp.tanh(mean)], axis=-1)

    def update(key, state: SACState, batch: Transition, *, actor_objective: str = "q"):
        check_batch(batch, obs_dim)
        check_actor_objective(actor_objective)
        if config.sa_weight > 0:  # without it, the same draws as a learner without the option
            key, k_sa = jax.random.split(key)
        k_next, k_pi = jax.random.split(key)
        dtype = batch.obs.dtype
        next_oh, _, next_q, next_logp, next_h = sample(k_next, state.actor, batch.next_obs)
        next_min = jnp.min(q_values(state.critic_target, batch.next_obs, next_oh, next_q), axis=0)
        soft_value = next_min - alpha * (next_logp - next_h)
        target = td_target(batch.reward, batch.done, config.gamma, soft_value)
        one_hot, q_act = encode(batch.action, dtype)

        def critic_loss(params):
            qs = q_values(params, batch.obs, one_hot, q_act)
            return mse(qs[0], target) + mse(qs[1], target), qs

        (c_loss, qs), critic_params, critic_opt = gradient_step(
            critic_tx, critic_loss, state.critic, state.critic_opt
        )

        def actor_loss(params):
            if actor_objective == "bc":
                bc = -jnp.mean(log_likelihood(params, batch.obs, batch.action))
                return bc, (jnp.zeros(()), jnp.zeros(()))
            oh, _, q, logp, h = sample(k_pi, params, batch.obs, straight_through=True)
            q_min = jnp.min(q_values(critic_params, batch.obs, oh, q), axis=0)
            loss = jnp.mean(alpha * (logp - h) - q_min)
            sa = jnp.zeros(())
            if config.sa_weight > 0:
                sa = state_adversarial_penalty(
                    policy_heads, params, obs_box, batch.obs, k_sa, steps=config.sa_steps
                )
            return loss + config.sa_weight * sa, (jnp.mean(h - logp), sa)

        if actor_objective != "none":
            (a_loss, (ent, sa_loss)), actor_params, actor_opt = gradient_step(
                actor_tx, actor_loss, state.actor, state.actor_opt
            )
        else:
            (a_loss, (ent, sa_loss)), actor_params, actor_opt = (
                actor_loss(state.actor),
                state.actor,
                state.actor_opt,
            )

        new = SACState(
            actor=actor_params,
            critic=critic_params,
            critic_target=soft_update(state.critic_target, critic_params, config.tau),
            actor_opt=actor_opt,
            critic_opt=critic_opt,
            step=state.step + 1,
        )
        metrics = {
            "critic_loss": c_loss,
            "actor_loss": a_loss,
            "q_mean": jnp.mean(qs),
            "entropy": ent,
        }
        if config.sa_weight > 0:
            metrics["sa_penalty"] = sa_loss
        return new, metrics

    def q(state: SACState, obs, action):
        return jnp.min(q_values(state.critic, obs, *encode(action, obs.dtype)), axis=0)

    return Agent(init=init, act=act, update=update, q=q)
