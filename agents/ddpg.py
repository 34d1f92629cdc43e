"""DDPG with the paper's hybrid action, and robust DDPG (the same learner on s_adv).

How the paper is read (Sections III.D, IV.C, Algorithm 1, Table II):

- **Actor** ``mu(s)``: one MLP (Table II hidden sizes, relu) with ``R + C + G`` outputs; the
  ``R + C`` discrete heads (regulator taps, capacitors) go through a sigmoid into [0, 1], the ``G``
  inverter heads through tanh into [-1, 1]. The environment rounds the discrete heads
  (:func:`~agents.spaces.action_from_unit`: ``tap = round(32 x)``, ``cap = x > 0.5``).
- **Critic** ``Q(s, a)``: an MLP of the same shape on ``[s, a]`` with ``a`` in that unit form. The
  replay buffer stores the *executed* action (rounded taps and capacitors), mapped back with
  :func:`~agents.spaces.action_to_unit`, so the critic learns the value of what the feeder saw;
  the actor's gradient (Eq. 19) flows through the critic at the actor's unrounded output.
- **Exploration**: Gaussian noise of standard deviation ``noise`` (Table II {0.07, 0.05, 0.1})
  added to every head's output in its own range, then clipped to the range.
- **Update** (Algorithm 1 lines 13-17): critic on Eq. (16) with the target of Eq. (17) computed
  with the target actor and critic (the usual DDPG; Eq. 17 as printed omits the prime), then the
  actor by Eq. (19) through the just-updated critic, then both targets by Eq. (21), ``tau`` 0.005.
  Adam, learning rate 1e-3 for both. Output layers start uniform in +-3e-3 (Lillicrap et al.).
- **Robust DDPG** is this learner on the adversarial state ``s_adv = [s, y_L, y_U]`` (Eq. 15):
  the environment appends the EnbPI bounds when built robust, so the agent only sees a wider
  ``obs_dim``. :func:`make_robust_ddpg` is that thin wrapper.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from agents.base import Agent, Transition, check_batch
from agents.config import DDPGConfig
from agents.losses import gradient_step, mse, soft_update, td_target
from agents.networks import MLP, critic_input
from agents.spaces import ActionSpec, action_from_unit, action_to_unit

__all__ = ["DDPGState", "make_ddpg", "make_robust_ddpg"]

_OUT_SCALE = 3e-3


@struct.dataclass
class DDPGState:
    """Online and target parameters of actor and critic, their Adam states, the update count."""

    actor: dict
    critic: dict
    actor_target: dict
    critic_target: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array


def make_ddpg(spec: ActionSpec, obs_dim: int, config: DDPGConfig) -> Agent:
    """DDPG on observations of size ``obs_dim`` controlling the devices of ``spec``."""
    chex.assert_scalar_positive(obs_dim)
    n_disc = spec.n_discrete
    acts = config.hidden_activations
    actor = MLP(
        config.hidden, acts, spec.n_devices, out_scale=_OUT_SCALE, param_dtype=config.param_dtype
    )
    critic = MLP(config.hidden, acts, 1, out_scale=_OUT_SCALE, param_dtype=config.param_dtype)
    actor_tx = optax.adam(config.actor_lr)
    critic_tx = optax.adam(config.critic_lr)

    def policy(params, obs):
        """``(discrete01[..., R + C], continuous[..., G])``: the actor's heads."""
        z = actor.apply(params, obs)
        return jax.nn.sigmoid(z[..., :n_disc]), jnp.tanh(z[..., n_disc:])

    def q_value(params, obs, discrete01, continuous):
        return critic.apply(params, critic_input(obs, discrete01, continuous))[..., 0]

    def init(key: jax.Array) -> DDPGState:
        ka, kc = jax.random.split(key)
        obs = jnp.zeros((obs_dim,), jnp.float32)
        a_params = actor.init(ka, obs)
        c_params = critic.init(kc, critic_input(obs, jnp.zeros((spec.n_devices,))))
        return DDPGState(
            actor=a_params,
            critic=c_params,
            actor_target=a_params,
            critic_target=c_params,
            actor_opt=actor_tx.init(a_params),
            critic_opt=critic_tx.init(c_params),
            step=jnp.int32(0),
        )

    def act(key, state: DDPGState, obs, *, step=0, explore: bool = True):
        del step
        chex.assert_axis_dimension(obs, -1, obs_dim)
        disc, cont = policy(state.actor, obs)
        if explore:
            kd, kc = jax.random.split(key)
            disc = jnp.clip(
                disc + config.noise * jax.random.normal(kd, disc.shape, disc.dtype), 0, 1
            )
            cont = jnp.clip(
                cont + config.noise * jax.random.normal(kc, cont.shape, cont.dtype), -1, 1
            )
        return action_from_unit(spec, disc, cont)

    def update(key, state: DDPGState, batch: Transition):
        del key
        check_batch(batch, obs_dim)
        disc, cont = action_to_unit(spec, batch.action)
        next_disc, next_cont = policy(state.actor_target, batch.next_obs)
        next_q = q_value(state.critic_target, batch.next_obs, next_disc, next_cont)
        target = td_target(batch.reward, batch.done, config.gamma, next_q)

        def critic_loss(params):
            q = q_value(params, batch.obs, disc, cont)
            return mse(q, target), q

        (c_loss, q), critic_params, critic_opt = gradient_step(
            critic_tx, critic_loss, state.critic, state.critic_opt
        )

        def actor_loss(params):
            return -jnp.mean(q_value(critic_params, batch.obs, *policy(params, batch.obs))), None

        (a_loss, _), actor_params, actor_opt = gradient_step(
            actor_tx, actor_loss, state.actor, state.actor_opt
        )

        new = DDPGState(
            actor=actor_params,
            critic=critic_params,
            actor_target=soft_update(state.actor_target, actor_params, config.tau),
            critic_target=soft_update(state.critic_target, critic_params, config.tau),
            actor_opt=actor_opt,
            critic_opt=critic_opt,
            step=state.step + 1,
        )
        metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q)}
        return new, metrics

    def q(state: DDPGState, obs, action):
        return q_value(state.critic, obs, *action_to_unit(spec, action))

    return Agent(init=init, act=act, update=update, q=q)


def make_robust_ddpg(spec: ActionSpec, obs_dim: int, config: DDPGConfig) -> Agent:
    """Robust DDPG (Algorithm 1): :func:`make_ddpg` on the adversarial state of size ``obs_dim``.

    ``obs_dim`` must be that of the robust environment (state plus EnbPI bounds, Eq. 15);
    ``config.robust`` must be set, so a plain-DDPG config is not trained under the robust name.
    """
    if not config.robust:
        raise ValueError(
            "make_robust_ddpg needs a config with robust=True (get_config('robust_ddpg'))"
        )
    return make_ddpg(spec, obs_dim, config)
