"""What every agent shares: the transition record and the ``Agent`` named tuple of functions.

An agent is built by a factory ``make_<algo>(spec, obs_dim, config) -> Agent`` and used through
three pure functions over an explicit state pytree:

- ``init(key) -> state``
- ``act(key, state, obs[obs_dim], *, step=0, explore=True) -> VVOAction``: one decision for one
  observation (vmap it for many); ``step`` is the number of environment interactions so far, for
  exploration schedules (DQN's epsilon); ``explore`` is static (False: the deterministic policy).
- ``update(key, state, batch: Transition[B], *, actor_objective="q") -> (state, metrics)``: one
  gradient step on a minibatch; ``metrics`` is a dict of scalars (losses, mean Q). An actor
  follows ``actor_objective`` (static, one of :data:`ACTOR_OBJECTIVES`): ``"q"`` its algorithm's
  own loss through the critic, ``"bc"`` behaviour cloning of the batch's actions (pre-training
  on the historical controllers' transitions), ``"none"`` no change (critic-only pre-training);
  an agent without an actor ignores it.
- ``q(state, obs, action) -> Q``: the learned action value of an executed action (DDPG's critic,
  SAC's smaller twin, DQN's mean over device heads), for inspection and the known-value tests.

Actions are stored as the :class:`~agents.spaces.VVOAction` the environment executed, so one replay
buffer and one historical dataset serve every algorithm; each agent encodes them for its critic.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import chex
import jax

from agents.spaces import VVOAction

__all__ = ["ACTOR_OBJECTIVES", "Agent", "Transition", "check_actor_objective", "check_batch"]

#: What an actor's update can follow (``update``'s ``actor_objective``).
ACTOR_OBJECTIVES: tuple[str, ...] = ("q", "bc", "none")


def check_actor_objective(name: str) -> str:
    """``name`` if it is one of :data:`ACTOR_OBJECTIVES`; a ValueError naming them otherwise."""
    if name not in ACTOR_OBJECTIVES:
        raise ValueError(f"actor objective {name!r}: choose one of {', '.join(ACTOR_OBJECTIVES)}")
    return name


class Transition(NamedTuple):
    """One step ``(s, a, r, s', done)``; leaves gain a leading ``[B]`` or ``[T]`` axis in batches.

    ``done`` is True where the episode *terminated* at ``s'`` (no bootstrap from it); a time-limit
    truncation is not ``done`` and ``next_obs`` is then the true last observation.
    """

    obs: jax.Array
    action: VVOAction
    reward: jax.Array
    next_obs: jax.Array
    done: jax.Array


class Agent(NamedTuple):
    """The pure functions of one algorithm (see the module docstring for their signatures)."""

    init: Callable[[jax.Array], Any]
    act: Callable[..., VVOAction]
    update: Callable[[jax.Array, Any, Transition], tuple[Any, dict]]
    q: Callable[[Any, jax.Array, VVOAction], jax.Array]


def check_batch(batch: Transition, obs_dim: int) -> None:
    """Shape checks of a minibatch for ``update`` (static: at trace time, free under ``jit``):
    ``obs`` and ``next_obs`` ``[B, obs_dim]``, ``reward`` and ``done`` ``[B]``, the action's
    leaves ``[B, ...]``."""
    chex.assert_rank([batch.obs, batch.next_obs], 2)
    chex.assert_axis_dimension(batch.obs, -1, obs_dim)
    chex.assert_equal_shape([batch.obs, batch.next_obs])
    chex.assert_rank([batch.reward, batch.done], 1)
    chex.assert_equal_shape_prefix([batch.obs, batch.reward, batch.done, *batch.action], 1)
