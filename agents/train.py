"""Algorithm 1 as pure functions: pre-training, then environment steps and updates in ``lax.scan``.

:func:`make_trainer` closes over a static environment, an agent and the settings and returns a
:class:`Trainer` of pure, unbatched functions of one seed:

- ``init(key, env_params, history) -> TrainState``: agent, environment and replay buffer; the
  historical transitions (``Transition`` with leaves ``[H, ...]``, or ``None``) go into the buffer
  (Algorithm 1's input D; the paper's 1000 hours are 2000 half-hours, within the 3000 slots).
- ``pretrain(state) -> (state, metrics[P])``: ``pretrain_steps`` updates (Table II: 500) on
  minibatches of that buffer before the first interaction (only called with a history).
- ``chunk(state, env_params, n_active) -> (state, logs[chunk_steps])``: ``chunk_steps``
  iterations of Algorithm 1's inner loop (lines 5-17): act with exploration on the (adversarial)
  observation, step the environment, push the transition (the oldest drops out once full), and,
  once the buffer holds ``learning_starts`` transitions, one update on a uniform minibatch. (The
  scan body starts with the update and ends with the push, the same sequence cut at another
  place, so that the replay buffer is written in place: see ``interact``.) Iterations from
  ``n_active`` on leave the state as it was (masked), so the last, shorter chunk reuses the same
  compiled function: no retrace.
- ``train(key, env_params, history) -> (state, logs[total_steps])``: all of it in one function, the
  reference that the vmapped run of each seed is checked against. They agree to rounding, not
  bit for bit: XLA rounds batched and unbatched matmuls differently, and training amplifies
  that (about tenfold per 100 steps) until a tap rounds the other way and the runs part.

Reward normalisation (where the agent config's ``normalize_rewards`` is set): every minibatch's
rewards are divided by ``TrainState.reward_scale``, fixed in ``init`` before any update: the mean
absolute reward of the historical transitions, or, without a history, of a short exploratory
rollout of the initial policy (``learning_starts`` steps, discarded). On a feeder with hundreds
of monitored phases the rewards reach -1,000 per step, and a critic whose output starts near 0
then chases targets of -20,000 at Adam's step size; normalised, the values have the same size
on every feeder. The logged rewards are the environment's.

Critic warm-up (the agent config's ``critic_warmup``): for that many environment steps the
updates leave the actor as it is (``actor_objective="none"``), so that the policy the agent
explores around (the pre-trained one) is not moved by a critic that has seen only the
historical controllers' actions.

:func:`agents.run.fit` drives these chunk by chunk (vmapped over seeds) with progress, logs and
checkpoints. Every step's randomness comes from the state's key, split once per step, so a run
is a deterministic function of its seed and a resumed run repeats exactly.

Truncation: an episode cut by the time limit is not terminal. Where the environment's ``info``
has ``final_obs`` (the observation reached before the auto-reset), the transition stores it and
bootstraps from it; otherwise ``next_obs`` would be the next episode's first observation, so a
truncated step is then stored as ``done`` (no bootstrap) rather than bootstrapping from the wrong
state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from jax.flatten_util import ravel_pytree

from agents.base import Agent, Transition
from agents.buffer import BufferState, buffer_add, buffer_add_many, buffer_init, buffer_sample

__all__ = [
    "TrainConfig",
    "TrainState",
    "Trainer",
    "make_trainer",
    "offline_updates",
    "reward_scale",
    "scalar_info",
]


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """How long to train and how to cut the run (the algorithm's settings are its config).

    ``total_steps``: environment interactions (the paper's 19,354 training samples);
    ``chunk_steps``: interactions per jitted chunk (one log file and checkpoint per chunk);
    ``learning_starts``: buffer fill before updates begin (``None``: one minibatch, Algorithm 1's
    ``t <= B`` test); ``pretrain_steps``, ``buffer_size``, ``batch_size``: ``None`` takes the
    agent config's (Table II: 500, 3000, 64).
    """

    total_steps: int = 19354
    chunk_steps: int = 1000
    learning_starts: int | None = None
    pretrain_steps: int | None = None
    buffer_size: int | None = None
    batch_size: int | None = None

    def resolved(self, agent_config) -> TrainConfig:
        """A copy with every ``None`` filled from ``agent_config``."""
        batch = self.batch_size or agent_config.batch_size
        return TrainConfig(
            total_steps=self.total_steps,
            chunk_steps=self.chunk_steps,
            learning_starts=batch if self.learning_starts is None else self.learning_starts,
            pretrain_steps=(
                agent_config.pretrain_steps if self.pretrain_steps is None else self.pretrain_steps
            ),
            buffer_size=self.buffer_size or agent_config.buffer_size,
            batch_size=batch,
        )

    @property
    def n_chunks(self) -> int:
        return -(-self.total_steps // self.chunk_steps)


@struct.dataclass
class TrainState:
    """One seed's run: agent, replay buffer, environment, current observation, key, step count,
    and the scale the learner's rewards are divided by (1 without normalisation)."""

    agent: Any
    buffer: BufferState
    env_state: Any
    obs: jax.Array
    key: jax.Array
    step: jax.Array
    reward_scale: jax.Array


class Trainer(NamedTuple):
    """Pure functions of one seed (see the module docstring); ``config`` is resolved."""

    init: Callable
    pretrain: Callable
    chunk: Callable
    train: Callable
    config: TrainConfig


def scalar_info(info: dict) -> dict:
    """The scalar entries of an environment ``info`` dict (what the per-step logs keep)."""
    return {k: v for k, v in info.items() if jnp.ndim(v) == 0}


def reward_scale(rewards: jax.Array) -> jax.Array:
    """The normalising scale of ``rewards[H]``: their mean magnitude (1 where that is 0)."""
    m = jnp.mean(jnp.abs(rewards))
    return jnp.where(m > 0, m, jnp.ones_like(m))


def offline_updates(agent: Agent, state, data: Transition, key, n_updates: int, batch_size: int):
    """``n_updates`` (static) updates on minibatches drawn uniformly from ``data`` (leaves ``[H]``).

    Off-policy learning on a fixed set of transitions, as pre-training does, without an
    environment: returns ``(state, metrics[n_updates])``. Jit it at the call site.
    """
    n = jax.tree_util.tree_leaves(data)[0].shape[0]

    def body(agent_state, k):
        k_idx, k_update = jax.random.split(k)
        idx = jax.random.randint(k_idx, (batch_size,), 0, n)
        batch = jax.tree_util.tree_map(lambda x: x[idx], data)
        return agent.update(k_update, agent_state, batch)

    return jax.lax.scan(body, state, jax.random.split(key, n_updates))


def _unravel_for(example: Transition):
    """``row -> Transition`` for transitions shaped like ``example`` (see :func:`_pack`)."""
    return ravel_pytree(example)[1]


def _pack(t: Transition) -> jax.Array:
    """The buffer's layout: each transition as one flat row (taps and flags as exact floats).

    One leaf written per step, and that row depends on the step's action, hence on the update
    just before it: XLA then orders the minibatch read before the write and updates the buffer
    in place. With ``s`` in a leaf of its own (it does not depend on the action) XLA copies the
    whole buffer every step, which costs more than the update itself.
    """
    return ravel_pytree(t)[0]


def make_trainer(env, agent: Agent, agent_config, config: TrainConfig = TrainConfig()) -> Trainer:
    """Algorithm 1 for ``agent`` on ``env`` (the environment interface of DESIGN.md)."""
    cfg = config.resolved(agent_config)
    if cfg.chunk_steps < 1 or cfg.total_steps < 1:
        raise ValueError(f"TrainConfig: steps must be >= 1, got {cfg}")
    batch_size = cfg.batch_size
    normalize = bool(getattr(agent_config, "normalize_rewards", False))
    pretrain_actor = getattr(agent_config, "pretrain_actor", "q")
    critic_warmup = int(getattr(agent_config, "critic_warmup", 0))

    def example_transition(obs, key):
        action = jax.eval_shape(lambda o: agent.act(key, agent.init(key), o), obs)
        zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), action)
        return Transition(
            obs=obs, action=zeros, reward=jnp.zeros((), obs.dtype), next_obs=obs, done=jnp.bool_(0)
        )

    def probe_rewards(key, agent_state, env_params):
        """Rewards of ``learning_starts`` exploratory steps of the initial policy."""
        obs, env_state = env.reset(key, env_params)

        def body(carry, k):
            obs, env_state = carry
            k_act, k_env = jax.random.split(k)
            action = agent.act(k_act, agent_state, obs, step=0, explore=True)
            obs, env_state, reward, *_ = env.step(k_env, env_state, action, env_params)
            return (obs, env_state), reward

        keys = jax.random.split(key, max(cfg.learning_starts, 1))
        return jax.lax.scan(body, (obs, env_state), keys)[1]

    def init(key, env_params, history=None) -> TrainState:
        k_agent, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = env.reset(k_env, env_params)
        buffer = buffer_init(_pack(example_transition(obs, k_agent)), cfg.buffer_size)
        agent_state = agent.init(k_agent)
        if history is not None:
            buffer = buffer_add_many(buffer, jax.vmap(_pack)(history))
        if not normalize:
            scale = jnp.ones((), obs.dtype)
        elif history is not None:
            scale = reward_scale(history.reward).astype(obs.dtype)
        else:
            # its own key: the run's stream of keys is the same with and without normalisation
            k_probe = jax.random.fold_in(k_env, 1)
            scale = reward_scale(probe_rewards(k_probe, agent_state, env_params)).astype(obs.dtype)
        return TrainState(
            agent=agent_state,
            buffer=buffer,
            env_state=env_state,
            obs=obs,
            key=k_run,
            step=jnp.int32(0),
            reward_scale=scale,
        )

    def normalized(batch: Transition, scale) -> Transition:
        return batch._replace(reward=batch.reward / scale.astype(batch.reward.dtype))

    def sample(key, buffer, obs):
        unravel = _unravel_for(example_transition(obs, key))
        return jax.vmap(unravel)(buffer_sample(buffer, key, batch_size))

    def pretrain(state: TrainState):
        def body(carry, _):
            agent_state, key = carry
            key, k = jax.random.split(key)
            k_sample, k_update = jax.random.split(k)
            batch = normalized(sample(k_sample, state.buffer, state.obs), state.reward_scale)
            # the keyword only where it is not the default, for agents without the option
            objective = {} if pretrain_actor == "q" else {"actor_objective": pretrain_actor}
            agent_state, metrics = agent.update(k_update, agent_state, batch, **objective)
            return (agent_state, key), metrics

        if cfg.pretrain_steps == 0:
            return state, {}
        (agent_state, key), metrics = jax.lax.scan(
            body, (state.agent, state.key), None, length=cfg.pretrain_steps
        )
        return state.replace(agent=agent_state, key=key), metrics

    def interact(state: TrainState, env_params, active):
        # Algorithm 1's loop rotated by half an iteration: update on the buffer, then act, step
        # and store. The order of operations over a run is the same (act, store, update, act,
        # ...); the rotation makes the buffer write depend on the minibatch read through the
        # updated policy, so XLA writes the buffer in place instead of copying it every step.
        key, k_act, k_env, k_learn = jax.random.split(state.key, 4)
        k_sample, k_update = jax.random.split(k_learn)
        batch = normalized(sample(k_sample, state.buffer, state.obs), state.reward_scale)
        metric_shapes = jax.eval_shape(agent.update, k_update, state.agent, batch)[1]
        no_metrics = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes)
        warm = (state.buffer.size >= cfg.learning_starts) & active
        if critic_warmup > 0:
            # 0: no update, 1: the critic only (the first critic_warmup steps), 2: both
            branch = jnp.where(warm, jnp.where(state.step < critic_warmup, 1, 2), 0)
            agent_state, metrics = jax.lax.switch(
                branch,
                [
                    lambda a, b: (a, no_metrics),
                    lambda a, b: agent.update(k_update, a, b, actor_objective="none"),
                    lambda a, b: agent.update(k_update, a, b),
                ],
                state.agent,
                batch,
            )
        else:
            agent_state, metrics = jax.lax.cond(
                warm,
                lambda a, b: agent.update(k_update, a, b),
                lambda a, b: (a, no_metrics),
                state.agent,
                batch,
            )
        action = agent.act(k_act, agent_state, state.obs, step=state.step, explore=True)
        obs, env_state, reward, terminated, truncated, info = env.step(
            k_env, state.env_state, action, env_params
        )
        if "final_obs" in info:
            next_obs, done = info["final_obs"], terminated
        else:
            next_obs, done = obs, terminated | truncated
        transition = Transition(
            obs=state.obs, action=action, reward=reward, next_obs=next_obs, done=done
        )
        buffer = buffer_add(state.buffer, _pack(transition), where=active)
        logs = {
            "reward": reward,
            "terminated": terminated,
            "truncated": truncated,
            "updated": warm,
            **{f"info/{k}": v for k, v in scalar_info(info).items()},
            **{f"train/{k}": v for k, v in metrics.items()},
        }

        def keep(new, old):
            return jnp.where(active, new, old)

        new = TrainState(
            agent=agent_state,
            buffer=buffer,
            env_state=jax.tree_util.tree_map(keep, env_state, state.env_state),
            obs=keep(obs, state.obs),
            key=keep(key, state.key),
            step=state.step + active.astype(state.step.dtype),
            reward_scale=state.reward_scale,
        )
        return new, logs

    def chunk(state: TrainState, env_params, n_active):
        # Steps from n_active on are computed and discarded (masked), not skipped with a cond:
        # a cond carrying the replay buffer makes XLA copy the buffer every step. Only the last
        # chunk of a run is partial, so the waste is less than one chunk per run.
        def body(carry, i):
            return interact(carry, env_params, i < n_active)

        return jax.lax.scan(body, state, jnp.arange(cfg.chunk_steps))

    def train(key, env_params, history=None):
        state = init(key, env_params, history)
        if history is not None:
            state, _ = pretrain(state)

        def body(s, c):
            n_active = jnp.minimum(cfg.chunk_steps, cfg.total_steps - c * cfg.chunk_steps)
            return chunk(s, env_params, n_active)

        state, logs = jax.lax.scan(body, state, jnp.arange(cfg.n_chunks))
        flat = jax.tree_util.tree_map(
            lambda x: x.reshape(-1, *x.shape[2:])[: cfg.total_steps], logs
        )
        return state, flat

    return Trainer(init=init, pretrain=pretrain, chunk=chunk, train=train, config=cfg)
