"""Probe environments with known values, on the environment interface of DESIGN.md.

Small pure-JAX environments (Andy Jones's "probe environments" idea) whose optimal values and
actions are known in closed form, so that each agent's update and the training loop can be
checked against numbers rather than curves. They follow ``jaxvvo.env``'s contract exactly: a
static, hashable object with ``obs_dim``, ``action_spec``, ``reset(key, params) -> (obs, state)``
and ``step(key, state, action, params) -> (obs, state, reward, terminated, truncated, info)`` with
auto-reset, ``info`` a dict of scalars including ``final_obs`` (the observation the step reached
before any reset) so a truncated step can bootstrap.

- :class:`ConstantReward`: one-step episodes, reward 1 whatever the action: ``Q = 1``.
- :class:`TwoStep`: two steps, reward 0 then 1, terminal: ``Q(s0) = gamma``, ``Q(s1) = 1``.
- :class:`TargetAction`: one-step episodes, random observation, reward 0 at an action that the
  observation fixes and negative elsewhere: the optimal return is 0.
- :class:`EndlessReward`: reward 1 forever, truncated every ``horizon`` steps, never terminated:
  ``Q = 1 / (1 - gamma)`` everywhere, which only holds where truncation bootstraps.

:func:`train_on_random` trains an agent off-policy on a probe's random transitions;
:func:`two_step_q` and :func:`greedy_score` read what it learned.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from agents.base import Agent, Transition
from agents.spaces import ActionSpec, VVOAction
from agents.train import offline_updates

__all__ = [
    "ConstantReward",
    "EndlessReward",
    "ProbeState",
    "TargetAction",
    "TwoStep",
    "greedy_score",
    "random_action",
    "random_transitions",
    "train_on_random",
    "two_step_q",
]


def _float():
    """The default float (float64 under ``jax_enable_x64``, else float32), read at trace time."""
    return jax.dtypes.canonicalize_dtype(jnp.float64)


class ProbeState(NamedTuple):
    """Step within the episode (int32) and the current observation."""

    t: jax.Array
    obs: jax.Array


def random_action(key: jax.Array, spec: ActionSpec) -> VVOAction:
    """A uniformly random action: every tap position (or command), capacitor state and ``q`` in
    [-1, 1]."""
    kt, kc, kq = jax.random.split(key, 3)
    return VVOAction(
        taps=jax.random.randint(kt, (spec.n_regulators,), 0, spec.tap_choices, jnp.int32),
        caps=jax.random.randint(kc, (spec.n_capacitors,), 0, spec.cap_choices, jnp.int32),
        q=jax.random.uniform(kq, (spec.n_inverters,), _float(), -1.0, 1.0),
    )


@partial(jax.jit, static_argnums=(0, 2))
def random_transitions(env, key: jax.Array, n: int, params=None):
    """``n`` transitions of ``env`` under uniformly random actions (``Transition`` leaves ``[n]``).

    ``next_obs`` is the ``final_obs`` the step reached and ``done`` its termination, the way
    :mod:`agents.train` stores them; this is the off-policy data for checking an update alone.
    """
    k_reset, k_run = jax.random.split(key)
    obs, state = env.reset(k_reset, params)

    def body(carry, k):
        obs, state = carry
        k_act, k_env = jax.random.split(k)
        action = random_action(k_act, env.action_spec)
        next_obs, state, reward, terminated, _, info = env.step(k_env, state, action, params)
        record = Transition(obs, action, reward, info["final_obs"], terminated)
        return (next_obs, state), record

    return jax.lax.scan(body, (obs, state), jax.random.split(k_run, n))[1]


_OFFLINE_UPDATES = jax.jit(offline_updates, static_argnums=(0, 4, 5))


def train_on_random(
    agent: Agent, env, n_updates: int, *, n_transitions: int = 3000, batch_size: int = 64
):
    """``agent`` from its ``init`` (key 0) after ``n_updates`` off-policy updates on minibatches
    of ``n_transitions`` random transitions of ``env`` (:func:`random_transitions`, key 1; the
    updates' key 2): returns ``(state, metrics[n_updates], data)``."""
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    data = random_transitions(env, jax.random.PRNGKey(1), n_transitions)
    state, metrics = _OFFLINE_UPDATES(
        agent, state, data, jax.random.PRNGKey(2), n_updates, batch_size
    )
    return state, metrics, data


def _info(reward, final_obs, action: VVOAction):
    return {
        "final_obs": final_obs,
        "reward": reward,
        "tap_mean": jnp.mean(action.taps.astype(reward.dtype)),
    }


#: The 13-bus case's devices: one regulator group, two capacitors, three inverters.
IEEE13_SPEC = ActionSpec(n_regulators=1, n_capacitors=2, n_inverters=3)


@dataclass(frozen=True)
class _Probe:
    action_spec: ActionSpec = IEEE13_SPEC
    obs_dim: int = 2

    def _obs(self, key, t):
        del key
        return jax.nn.one_hot(t, self.obs_dim, dtype=_float())

    def reset(self, key, params=None):
        obs = self._obs(key, jnp.int32(0))
        return obs, ProbeState(t=jnp.int32(0), obs=obs)

    def _auto_reset(self, key, next_obs, t_next, ended):
        reset_obs = self._obs(key, jnp.int32(0))
        obs = jnp.where(ended, reset_obs, next_obs)
        t = jnp.where(ended, 0, t_next).astype(jnp.int32)
        return obs, ProbeState(t=t, obs=obs)


@dataclass(frozen=True)
class ConstantReward(_Probe):
    """Every step terminates with reward 1."""

    obs_dim: int = 1

    def _obs(self, key, t):
        return jnp.ones((self.obs_dim,), _float())

    def step(self, key, state, action, params=None):
        reward = jnp.asarray(1.0, _float())
        obs, new = self._auto_reset(key, state.obs, state.t, jnp.bool_(True))
        return obs, new, reward, jnp.bool_(True), jnp.bool_(False), _info(reward, state.obs, action)


@dataclass(frozen=True)
class TwoStep(_Probe):
    """Observation one-hot of the step (2 steps); reward 0 then 1; terminal after the second."""

    def step(self, key, state, action, params=None):
        reward = (state.t == 1).astype(_float())
        terminated = state.t == 1
        next_obs = self._obs(key, jnp.minimum(state.t + 1, 1))
        obs, new = self._auto_reset(key, next_obs, state.t + 1, terminated)
        return obs, new, reward, terminated, jnp.bool_(False), _info(reward, next_obs, action)


@dataclass(frozen=True)
class EndlessReward(_Probe):
    """Reward 1 every step, observation one-hot of the step, truncated after ``horizon`` steps."""

    horizon: int = 4
    obs_dim: int = 4

    def step(self, key, state, action, params=None):
        reward = jnp.asarray(1.0, _float())
        t_next = state.t + 1
        truncated = t_next >= self.horizon
        next_obs = self._obs(key, jnp.minimum(t_next, self.obs_dim - 1))
        obs, new = self._auto_reset(key, next_obs, t_next, truncated)
        return obs, new, reward, jnp.bool_(False), truncated, _info(reward, next_obs, action)


@dataclass(frozen=True)
class TargetAction(_Probe):
    """One-step bandit: ``obs`` uniform in [-1, 1]^2 fixes the best action; its reward is 0.

    Targets: ``tap* = 16 + 12 o_0`` (rounded), capacitor ``c`` on where ``o_1 > 0`` (even ``c``)
    or ``o_1 < 0`` (odd ``c``), inverter ``g``'s ``q* = 0.8 o_0 (-1)^g``. Reward:
    ``-|tap - tap*| / 4 - 0.5 #(caps wrong) - sum (q - q*)^2``, so a random policy scores about
    -2.5 and the optimum 0.
    """

    def _obs(self, key, t):
        return jax.random.uniform(key, (self.obs_dim,), _float(), -1.0, 1.0)

    def reset(self, key, params=None):
        obs = self._obs(key, 0)
        return obs, ProbeState(t=jnp.int32(0), obs=obs)

    def optimal_action(self, obs) -> VVOAction:
        spec = self.action_spec
        tap = jnp.round(16 + 12 * obs[0]).astype(jnp.int32)
        parity = jnp.arange(spec.n_capacitors) % 2
        caps = jnp.where(parity == 0, obs[1] > 0, obs[1] < 0).astype(jnp.int32)
        sign = jnp.where(jnp.arange(spec.n_inverters) % 2 == 0, 1.0, -1.0)
        return VVOAction(
            taps=jnp.full((spec.n_regulators,), tap, jnp.int32), caps=caps, q=0.8 * obs[0] * sign
        )

    def reward(self, obs, action: VVOAction):
        best = self.optimal_action(obs)
        tap_err = jnp.sum(jnp.abs(action.taps - best.taps)).astype(_float()) / 4.0
        cap_err = 0.5 * jnp.sum(action.caps != best.caps).astype(_float())
        q_err = jnp.sum(jnp.square(action.q - best.q)).astype(_float())
        return -(tap_err + cap_err + q_err)

    def step(self, key, state, action, params=None):
        reward = self.reward(state.obs, action)
        obs, new = self._auto_reset(key, state.obs, state.t, jnp.bool_(True))
        return obs, new, reward, jnp.bool_(True), jnp.bool_(False), _info(reward, state.obs, action)


@partial(jax.jit, static_argnums=(0, 2))
def two_step_q(agent, agent_state, spec: ActionSpec, n_actions: int = 200):
    """``[2, n_actions]``: the agent's ``Q(s_t, a)`` on :class:`TwoStep`'s two states, random ``a``.

    Known values: ``gamma`` at ``t = 0`` and 1 at ``t = 1`` (plus the entropy bonus for SAC).
    """
    keys = jax.random.split(jax.random.PRNGKey(3), n_actions)
    actions = jax.vmap(lambda k: random_action(k, spec))(keys)

    def at(t):
        obs = jnp.broadcast_to(jax.nn.one_hot(t, 2, dtype=_float()), (n_actions, 2))
        return jax.vmap(agent.q, in_axes=(None, 0, 0))(agent_state, obs, actions)

    return jnp.stack([at(0), at(1)])


@partial(jax.jit, static_argnums=(0, 1, 3))
def greedy_score(env: TargetAction, agent, agent_state, n: int = 500):
    """How close the agent's deterministic action is to :class:`TargetAction`'s optimum.

    Mean over ``n`` random observations of the reward (optimum 0), the absolute tap error, the
    fraction of capacitors right and the absolute inverter-Q error.
    """
    obs = jax.random.uniform(jax.random.PRNGKey(4), (n, env.obs_dim), minval=-1.0, maxval=1.0)
    greedy = jax.vmap(lambda o: agent.act(jax.random.PRNGKey(0), agent_state, o, explore=False))(
        obs
    )
    best = jax.vmap(env.optimal_action)(obs)
    return {
        "reward": jnp.mean(jax.vmap(env.reward)(obs, greedy)),
        "tap_error": jnp.mean(jnp.abs(greedy.taps - best.taps).astype(_float())),
        "cap_accuracy": jnp.mean((greedy.caps == best.caps).astype(_float())),
        "q_error": jnp.mean(jnp.abs(greedy.q - best.q)),
    }
