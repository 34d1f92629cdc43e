"""DQN over the devices' combined discrete actions, inverter Q split into 100 levels.

How the paper is read (Section IV.C, Table II): the DQN benchmark uses "a combined discrete action
space, partitioning the continuous control space into 100 linearly distributed discrete control
options". Taken literally the combined space is the product of every device's options,
``33^R 2^C 100^G`` (1.3e8 joint actions on the 13-bus case, 10^50 on the 8500-node one): no Q
network can have that many outputs. We keep the combined action (every device chosen by one
network, in one decision, with one reward) and make it tractable by **action branching**
(Tavakoli et al., AAAI 2018): a shared torso (Table II sizes, tanh-tanh-tanh) and one Q head per
device (33 outputs per regulator, 2 per capacitor, 100 per inverter on ``linspace(-1, 1, 100)``).

- **Greedy action**: each device's argmax. **Exploration**: epsilon-greedy on the combined action
  (one coin per decision; a random action draws every device uniformly), epsilon linear from 1.0
  to 0.02 over the first 500 environment interactions (``act``'s ``step``).
- **Target**: ``y = r + gamma (1 - done) mean_d max_k Q'_d(s', k)``, the branches' mean of the
  target network's greedy values (Tavakoli et al.'s shared target), so every head estimates the
  same joint return; loss: the Huber loss of each head's ``Q_d(s, a_d) - y``, averaged over heads
  and batch. Target network copied every ``copy_steps`` = 30 updates. Adam 5e-4.
- Stored actions map to heads by taps and capacitor states as they are and ``q`` to the nearest
  of the 100 levels (the historical ``q = 0`` falls between two levels and rounds to 0.0101).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from agents.base import Agent, Transition, check_actor_objective, check_batch
from agents.config import DQNConfig
from agents.losses import gradient_step, hard_update, huber, td_target
from agents.networks import MLP, Branches
from agents.spaces import ActionSpec, VVOAction

__all__ = ["DQNState", "make_dqn"]


@struct.dataclass
class DQNState:
    """Online and target Q parameters, the Adam state, the update count."""

    params: dict
    target: dict
    opt: optax.OptState
    step: jax.Array


def make_dqn(spec: ActionSpec, obs_dim: int, config: DQNConfig) -> Agent:
    """Branching DQN on observations of size ``obs_dim`` for the devices of ``spec``."""
    chex.assert_scalar_positive(obs_dim)
    n_levels = config.q_options
    heads = Branches(spec.discrete_sizes + (n_levels,) * spec.n_inverters)
    sizes = jnp.asarray(heads.sizes, jnp.int32)
    n_disc = spec.n_discrete
    net = MLP(config.hidden, config.hidden_activations, heads.total, param_dtype=config.param_dtype)
    tx = optax.adam(config.lr)
    epsilon = optax.linear_schedule(
        config.epsilon_max, config.epsilon_min, transition_steps=config.epsilon_length
    )
    levels = np.linspace(-1.0, 1.0, n_levels)

    def q_heads(params, obs):
        """``[..., D, K]`` per-device Q values (padding at a large negative value)."""
        return heads.pad(net.apply(params, obs))

    def to_action(choice, dtype) -> VVOAction:
        r = spec.n_regulators
        q = jnp.asarray(levels, dtype)[choice[..., n_disc:]]
        return VVOAction(taps=choice[..., :r], caps=choice[..., r:n_disc], q=q)

    def to_choice(action: VVOAction):
        idx = jnp.round((jnp.clip(action.q, -1.0, 1.0) + 1.0) * (n_levels - 1) / 2.0)
        parts = [action.taps, action.caps, idx.astype(jnp.int32)]
        return jnp.concatenate([p.astype(jnp.int32) for p in parts], axis=-1)

    def init(key: jax.Array) -> DQNState:
        params = net.init(key, jnp.zeros((obs_dim,), jnp.float32))
        return DQNState(params=params, target=params, opt=tx.init(params), step=jnp.int32(0))

    def act(key, state: DQNState, obs, *, step=0, explore: bool = True):
        chex.assert_axis_dimension(obs, -1, obs_dim)
        qs = q_heads(state.params, obs)
        choice = jnp.argmax(qs, axis=-1).astype(jnp.int32)
        if explore:
            k_coin, k_rand = jax.random.split(key)
            random = jax.random.randint(k_rand, choice.shape, 0, sizes, dtype=jnp.int32)
            coin = jax.random.uniform(k_coin, choice.shape[:-1]) < epsilon(step)
            choice = jnp.where(coin[..., None], random, choice)
        return to_action(choice, qs.dtype)

    def update(key, state: DQNState, batch: Transition, *, actor_objective: str = "q"):
        del key
        check_actor_objective(actor_objective)  # no actor: the Q heads are the policy
        check_batch(batch, obs_dim)
        choice = to_choice(batch.action)
        next_q = jnp.max(q_heads(state.target, batch.next_obs), axis=-1)
        target = td_target(batch.reward, batch.done, config.gamma, jnp.mean(next_q, axis=-1))

        def loss(params):
            qs = q_heads(params, batch.obs)
            # A one-hot product, not take_along_axis: its gradient would be a scatter.
            q_sa = jnp.sum(qs * jax.nn.one_hot(choice, heads.width, dtype=qs.dtype), axis=-1)
            return huber(q_sa, jnp.broadcast_to(target[..., None], q_sa.shape)), q_sa

        (value, q_sa), params, opt = gradient_step(tx, loss, state.params, state.opt)
        step = state.step + 1
        new = DQNState(
            params=params,
            target=hard_update(state.target, params, step, config.copy_steps),
            opt=opt,
            step=step,
        )
        return new, {"critic_loss": value, "q_mean": jnp.mean(q_sa)}

    def q(state: DQNState, obs, action):
        qs = q_heads(state.params, obs)
        one_hot = jax.nn.one_hot(to_choice(action), heads.width, dtype=qs.dtype)
        return jnp.mean(jnp.sum(qs * one_hot, axis=-1), axis=-1)

    return Agent(init=init, act=act, update=update, q=q)
