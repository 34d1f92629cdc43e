"""Online testing: a trained agent's deterministic policy run through an environment split.

:func:`rollout` is pure and jittable: ``n_steps`` decisions with ``explore=False`` (the DDPG actor
``mu(s)``, SAC's modes and ``tanh(mean)``, DQN's greedy heads), the environment auto-resetting
as it does in training. It returns the per-step record (actions, rewards, the scalar ``info``
entries and the array entries asked for, such as the node voltages) as arrays ``[T, ...]``,
unreduced: the metrics table (loss mean/std, VVR Eq. 22,
voltage extremes) is :mod:`jaxvvo.metrics`'s job. :func:`decision_time_ms` measures the paper's
"executive time" (Table VI): milliseconds per decision of the jitted policy on one observation.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from agents.base import Agent
from agents.spaces import resolve_action
from agents.train import scalar_info

__all__ = ["decision_time_ms", "rollout"]


def rollout(
    env,
    env_params,
    agent: Agent,
    agent_state,
    key: jax.Array,
    n_steps: int,
    *,
    info_keys: Sequence[str] = (),
    explore: bool = False,
    init=None,
):
    """Run the policy for ``n_steps`` (static) from a reset; returns a dict of ``[T, ...]`` arrays.

    Entries: ``obs`` (the observation acted on), ``taps``, ``caps``, ``q`` (the action; ``taps``
    and ``caps`` the settings it put in force where the actions are commands),
    ``reward``, ``terminated``, ``truncated`` and ``info/<name>`` for every scalar entry of
    ``info`` (:func:`agents.train.scalar_info`) and for each name in ``info_keys``: the array
    entries to keep as well, such as ``"vpu"`` (node voltages) of an environment made with
    ``info_voltages=True``. ``init``: ``(obs, env_state)`` to start from instead of ``env.reset``
    (e.g. the first row of a test split, to sweep it in order).
    """
    k_reset, k_run = jax.random.split(key)
    obs, env_state = env.reset(k_reset, env_params) if init is None else init
    spec = env.action_spec

    def body(carry, k):
        obs, env_state, t = carry
        k_act, k_env = jax.random.split(k)
        action = agent.act(k_act, agent_state, obs, step=t, explore=explore)
        taps_now = getattr(env_state, "taps", None)
        caps_now = getattr(env_state, "caps", None)
        next_obs, env_state, reward, terminated, truncated, info = env.step(
            k_env, env_state, action, env_params
        )
        missing = [k for k in info_keys if k not in info]
        if missing:
            raise KeyError(f"rollout: info has no {missing}; it has {sorted(info)}")
        kept = {**scalar_info(info), **{k: info[k] for k in info_keys}}
        if spec.tap_step or spec.cap_commands:  # the settings put in force, not the commands
            action = resolve_action(spec, taps_now, action, caps_now)
        record = {
            "obs": obs,
            "taps": action.taps,
            "caps": action.caps,
            "q": action.q,
            "reward": reward,
            "terminated": terminated,
            "truncated": truncated,
            **{f"info/{k}": v for k, v in kept.items()},
        }
        return (next_obs, env_state, t + 1), record

    _, record = jax.lax.scan(body, (obs, env_state, jnp.int32(0)), jax.random.split(k_run, n_steps))
    return record


def decision_time_ms(agent: Agent, agent_state, obs: jax.Array, *, repeats: int = 200) -> float:
    """Median wall-clock milliseconds of one jitted deterministic decision on ``obs[obs_dim]``.

    Compilation is excluded; each call is timed to completion (``block_until_ready``), which is
    what a controller issuing one decision per half-hour pays.
    """
    act = jax.jit(lambda s, o: agent.act(jax.random.PRNGKey(0), s, o, explore=False))
    jax.block_until_ready(act(agent_state, obs))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(act(agent_state, obs))
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)
