"""Diagnostics of a trained learner: its critic against the true reward, its units, its behaviour.

Three measurements, each a pure, jittable function of one case (unbatched core) with a vmapped
form over states:

- **Critic against the truth** (:func:`tap_sweep`, :func:`critic_tap_sweep`,
  :func:`sweep_summary`): at an environment state, every tap position ``0..K-1`` of one regulator
  (every tap command, ``K = 2k + 1``, where the actions are commands; the other devices at the
  policy's deterministic action) is scored twice, by the agent's ``q(state, obs, action)`` and
  by the environment's own ``step`` (the true one-step reward, the power flow vmapped over the
  ``K`` actions). ``Q`` is a discounted return and the reward a single
  step, so their *levels* differ by design; what is compared is their ranking over the taps
  (Spearman), their argmax and the reward lost by trusting the critic's argmax (regret).
- **Actor units** (:func:`actor_network`, :func:`unit_activity`, :func:`head_saturation`): the
  actor's MLP rebuilt from the agent config and applied with ``capture_intermediates``: dead hidden
  units (a relu unit never positive, a tanh unit saturated past 0.99 with one sign, on every
  state), the pre-activation sizes, and saturated output heads.
- **Behaviour** (:func:`policy_behaviour`): from a per-step record (``agents.rollout``'s arrays,
  or ``jaxvvo evaluate``'s ``eval_test.npz`` of one seed): setting changes per day, inverter-Q
  saturation, each device's standard deviation, and whether the policy acts on the state.

:func:`sweep_states` runs the deterministic policy along a split and keeps every ``every``-th
environment state, the states the other measurements are taken at.
``benchmarks/learner_diagnostics.py`` runs all of them on a folder of ``jaxvvo train``.
Shapes: ``S`` states, ``K`` tap positions, ``T`` steps, ``R`` regulators, ``C`` capacitors,
``G`` inverters, ``H`` output heads, ``L`` hidden layers.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from agents.base import Agent
from agents.config import base_algorithm
from agents.networks import MLP, Branches
from agents.spaces import ActionSpec, VVOAction

__all__ = [
    "TapSweep",
    "actor_network",
    "actor_params",
    "critic_tap_sweep",
    "head_saturation",
    "policy_behaviour",
    "rank",
    "spearman",
    "sweep_states",
    "sweep_summary",
    "tap_sweep",
    "unit_activity",
]

#: A squashed output (sigmoid, tanh, a categorical's largest probability) this close to its
#: bound is saturated: its gradient is below about 1 % of its largest.
SATURATION = 0.99


class TapSweep(NamedTuple):
    """One regulator's taps scored by the critic and by the environment (leaves ``[S, ...]``
    when batched).

    Attributes:
      q: [K] the agent's ``Q(s, a_k)`` with tap ``k`` on the regulator (a discounted return).
      reward: [K] the environment's one-step reward of ``a_k`` (the true power flow).
      converged: [K] bool, the power flow of ``a_k`` converged (``True`` where ``info`` has no
        ``converged``, as in the probe environments).
      policy_tap: int32, the regulator's tap in the policy's deterministic action.
    """

    q: jax.Array
    reward: jax.Array
    converged: jax.Array
    policy_tap: jax.Array


def _with_tap(spec: ActionSpec, base: VVOAction, regulator) -> VVOAction:
    """``[K]`` actions: ``base`` with every tap position on ``regulator``."""
    k = spec.tap_choices
    taps = jnp.broadcast_to(base.taps, (k, spec.n_regulators))
    taps = taps.at[:, regulator].set(jnp.arange(k, dtype=taps.dtype))
    return VVOAction(
        taps=taps,
        caps=jnp.broadcast_to(base.caps, (k, *base.caps.shape)),
        q=jnp.broadcast_to(base.q, (k, *base.q.shape)),
    )


def tap_sweep(
    env, env_params, agent: Agent, agent_state, obs, env_state, regulator, key
) -> TapSweep:
    """Critic and true reward over every tap of ``regulator`` at one state (unbatched).

    Args:
      env: the environment (``action_spec``, ``step``); ``env_params`` its parameters.
      agent, agent_state: the learner and one seed's state (no seed axis).
      obs: [obs_dim] the observation the agent sees at ``env_state``.
      env_state: the environment's state (``step`` is called at it once per tap).
      regulator: int index of the regulator to sweep (may be traced).
      key: PRNG key for ``act`` and ``step`` (the policy is deterministic; the key only feeds a
        reset the step does not take).

    ``Q`` is the learned discounted return and ``reward`` one step of it: compare their orderings
    over the taps (:func:`sweep_summary`), not their levels.
    """
    spec = env.action_spec
    base = agent.act(key, agent_state, obs, explore=False)
    actions = _with_tap(spec, base, regulator)
    q = jax.vmap(agent.q, in_axes=(None, None, 0))(agent_state, obs, actions)

    def step(action):
        _, _, reward, _, _, info = env.step(key, env_state, action, env_params)
        return reward, jnp.asarray(info.get("converged", True), bool)

    reward, converged = jax.vmap(step)(actions)
    return TapSweep(q=q, reward=reward, converged=converged, policy_tap=base.taps[regulator])


def critic_tap_sweep(
    env, env_params, agent: Agent, agent_state, obs, env_states, *, regulator, key
) -> TapSweep:
    """:func:`tap_sweep` at ``S`` states: ``obs[S, obs_dim]``, ``env_states`` with leaves
    ``[S, ...]``; returns a :class:`TapSweep` of ``q[S, K]``, ``reward[S, K]``, ``converged[S, K]``
    and ``policy_tap[S]``. Runs ``S * K`` power flows at once: chunk the states on a large feeder.
    """
    keys = jax.random.split(key, obs.shape[0])
    return jax.vmap(tap_sweep, in_axes=(None, None, None, None, 0, 0, None, 0))(
        env, env_params, agent, agent_state, obs, env_states, regulator, keys
    )


def rank(x: jax.Array) -> jax.Array:
    """``[K]`` 0-based ranks of ``x[K]`` (smallest 0), ties at their average rank."""
    less = jnp.sum(x[None, :] < x[:, None], axis=1)
    equal = jnp.sum(x[None, :] == x[:, None], axis=1)
    return less + (equal - 1) / 2.0


def spearman(a: jax.Array, b: jax.Array) -> jax.Array:
    """Spearman's rank correlation of ``a[K]`` and ``b[K]`` (the Pearson correlation of their
    tie-averaged ranks); 0 where either is constant (no ordering to agree with)."""
    ra, rb = rank(a), rank(b)
    ra, rb = ra - jnp.mean(ra), rb - jnp.mean(rb)
    den = jnp.sqrt(jnp.sum(ra * ra) * jnp.sum(rb * rb))
    return jnp.where(den > 0, jnp.sum(ra * rb) / jnp.where(den > 0, den, 1.0), 0.0)


def sweep_summary(sweep: TapSweep) -> dict:
    """Per-state summaries of a :class:`TapSweep` (leaves ``[..., K]``), each ``[...]``:

    - ``spearman``: rank correlation of ``Q`` and the true reward over the taps (1: the critic
      orders the taps as the feeder does; 0 also where ``Q`` does not depend on the tap);
    - ``hit``: argmax ``Q`` is the true best tap; ``hit1``: within one tap of it;
    - ``regret``: true reward at the true best tap minus that at argmax ``Q`` (>= 0, reward units);
    - ``policy_regret``: the same at the policy's own tap;
    - ``q_spread``, ``reward_spread``: max minus min over the taps (how much each says the tap
      matters; their ratio is no error, Q being a return).
    """
    q, r = sweep.q, sweep.reward
    best = jnp.argmax(r, axis=-1)
    pick = jnp.argmax(q, axis=-1)
    r_best = jnp.max(r, axis=-1)
    at = lambda i: jnp.take_along_axis(r, i[..., None], axis=-1)[..., 0]  # noqa: E731
    corr = jnp.vectorize(spearman, signature="(k),(k)->()")(q, r)
    return {
        "spearman": corr,
        "hit": pick == best,
        "hit1": jnp.abs(pick - best) <= 1,
        "regret": r_best - at(pick),
        "policy_regret": r_best - at(sweep.policy_tap.astype(pick.dtype)),
        "q_spread": jnp.max(q, axis=-1) - jnp.min(q, axis=-1),
        "reward_spread": r_best - jnp.min(r, axis=-1),
    }


def actor_params(agent_state) -> Any:
    """The actor's (policy network's) parameters of an agent state: ``DDPGState.actor``,
    ``SACState.actor``, or ``DQNState.params`` (DQN's Q network is its policy)."""
    for name in ("actor", "params"):
        if hasattr(agent_state, name):
            return getattr(agent_state, name)
    raise ValueError(f"{type(agent_state).__name__} has neither .actor nor .params")


def actor_network(config, params) -> MLP:
    """The flax :class:`~agents.networks.MLP` of an actor: ``config.hidden`` layers with
    ``config.hidden_activations``, the output width read from ``params`` (its last Dense
    kernel), so any head layout (DDPG ``R + C + G``, SAC ``33 R + 2 C + 2 G``, DQN's branches)
    rebuilds. The output initialiser is irrelevant here (the network is only applied)."""
    layers = params["params"]
    n = len(config.hidden)
    if f"Dense_{n}" not in layers or f"Dense_{n + 1}" in layers:
        raise ValueError(
            f"the actor parameters have layers {sorted(layers)}, not the {n} hidden layers "
            f"and one output of the config (hidden {tuple(config.hidden)})"
        )
    out = int(layers[f"Dense_{n}"]["kernel"].shape[-1])
    return MLP(
        tuple(config.hidden), tuple(config.hidden_activations), out, param_dtype=config.param_dtype
    )


def unit_activity(network: MLP, params, obs: jax.Array) -> dict:
    """The network's units on ``obs[S, obs_dim]``, from its captured pre-activations.

    Returns:
      ``outputs`` [S, out] (the raw output layer), ``dead`` [L] the share of each hidden layer's
      units that are dead on every state: pre-activation never positive for relu, elu and gelu
      (output 0, or its negative tail, everywhere: no gradient passes through it); for tanh,
      ``|tanh(z)| > 0.99`` with one sign at every state. ``preact_abs`` [L + 1]: mean
      ``|pre-activation|`` per layer, output layer last (large values mean saturating
      squashes downstream).
    """
    outputs, state = network.apply(
        params, obs, capture_intermediates=True, mutable=["intermediates"]
    )
    inter = state["intermediates"]
    dead, preact = [], []
    for i, name in enumerate(network.activations):
        z = inter[f"Dense_{i}"]["__call__"][0]
        if name == "tanh":
            high = jnp.all(jnp.tanh(z) > SATURATION, axis=0)
            low = jnp.all(jnp.tanh(z) < -SATURATION, axis=0)
            off = high | low
        else:
            off = jnp.all(z <= 0, axis=0)
        dead.append(jnp.mean(off.astype(z.dtype)))
        preact.append(jnp.mean(jnp.abs(z)))
    preact.append(jnp.mean(jnp.abs(outputs)))
    return {"outputs": outputs, "dead": jnp.stack(dead), "preact_abs": jnp.stack(preact)}


def head_saturation(algo: str, spec: ActionSpec, outputs: jax.Array) -> jax.Array:
    """``[S, H]`` bool: which output heads are saturated at each state (``algo`` static).

    ``ddpg``/``robust_ddpg``: the ``R + C`` sigmoid heads below 0.01 or above 0.99 and the ``G``
    tanh heads past 0.99 in size (``H = R + C + G``). ``sac``: a categorical whose largest
    probability exceeds 0.99 (one per regulator and capacitor) and the inverter's ``tanh(mean)``
    past 0.99 (``H = R + C + G``). ``dqn``: its heads are Q values, not squashed: ``H = 0``.
    """
    n_disc, n_inv = spec.n_discrete, spec.n_inverters
    algo = base_algorithm(algo)
    if algo in ("ddpg", "robust_ddpg"):
        disc = jax.nn.sigmoid(outputs[..., :n_disc])
        cont = jnp.tanh(outputs[..., n_disc : n_disc + n_inv])
        disc_sat = (disc < 1 - SATURATION) | (disc > SATURATION)
        return jnp.concatenate([disc_sat, jnp.abs(cont) > SATURATION], axis=-1)
    if algo == "sac":
        heads = Branches(spec.discrete_sizes)
        probs = jax.nn.softmax(heads.pad(outputs[..., : heads.total]), axis=-1)
        mean = outputs[..., heads.total : heads.total + n_inv]
        sat = [jnp.max(probs, axis=-1) > SATURATION, jnp.abs(jnp.tanh(mean)) > SATURATION]
        return jnp.concatenate(sat, axis=-1)
    return jnp.zeros((*outputs.shape[:-1], 0), bool)  # dqn


def policy_behaviour(
    taps: jax.Array,
    caps: jax.Array,
    q: jax.Array,
    *,
    steps_per_day: int = 48,
    pinned_tol: float = 1e-6,
) -> dict:
    """How a policy behaved over ``T`` consecutive steps (``taps[T, R]``, ``caps[T, C]``,
    ``q[T, G]``: one seed's record, in order, without resets).

    Returns, per device: ``tap_changes_per_day`` [R] (steps where the tap changed, per day of
    ``steps_per_day`` steps), ``cap_switches_per_day`` [C], ``q_saturated`` [G] (share of steps
    with ``|q| > 0.99``), ``taps_std`` [R], ``caps_std`` [C], ``q_std`` [G] (over the steps),
    ``q_pinned`` [G] (``q`` spans at most ``pinned_tol``); and scalars ``discrete_changes_per_day``
    (all regulators' and capacitors' changes together), ``cap_switch_rate`` (share of step and
    capacitor pairs that switch) and ``acts_on_state``: the discrete settings change at least
    once a day on average (``discrete_changes_per_day >= 1``) and no inverter's ``q`` is pinned.
    """
    days = taps.shape[0] / steps_per_day

    def changes(x):
        return jnp.sum(x[1:] != x[:-1], axis=0).astype(float)

    tap_changes, cap_changes = changes(taps), changes(caps)
    q = jnp.asarray(q)
    span = jnp.max(q, axis=0) - jnp.min(q, axis=0) if q.shape[1] else jnp.zeros((0,), q.dtype)
    pinned = span <= pinned_tol
    per_day = (jnp.sum(tap_changes) + jnp.sum(cap_changes)) / days
    n_cap_steps = max((taps.shape[0] - 1) * caps.shape[1], 1)
    return {
        "tap_changes_per_day": tap_changes / days,
        "cap_switches_per_day": cap_changes / days,
        "q_saturated": jnp.mean((jnp.abs(q) > SATURATION).astype(float), axis=0),
        "taps_std": jnp.std(jnp.asarray(taps).astype(float), axis=0),
        "caps_std": jnp.std(jnp.asarray(caps).astype(float), axis=0),
        "q_std": jnp.std(q, axis=0),
        "q_pinned": pinned,
        "discrete_changes_per_day": per_day,
        "cap_switch_rate": jnp.sum(cap_changes) / n_cap_steps,
        "acts_on_state": (per_day >= 1) & ~jnp.any(pinned),
    }


def sweep_states(
    env, env_params, agent: Agent, agent_state, key, init, *, n_states: int, every: int
):
    """Run the deterministic policy ``n_states * every`` steps (static) from ``init = (obs,
    env_state)`` and keep the state before every ``every``-th step.

    Returns ``(obs[S, obs_dim], env_states (leaves [S, ...]), record)`` with ``record`` the
    per-step ``taps[T, R]``, ``caps[T, C]``, ``q[T, G]`` and ``reward[T]`` (``T = S * every``):
    the steps :func:`agents.rollout` takes with the same ``key`` and ``init``.
    """

    def step(carry, k):
        obs, state = carry
        k_act, k_env = jax.random.split(k)  # as agents.rollout splits, so the steps are its own
        action = agent.act(k_act, agent_state, obs, explore=False)
        next_obs, state, reward, _, _, _ = env.step(k_env, state, action, env_params)
        return (next_obs, state), {"taps": action.taps, "caps": action.caps, "q": action.q,
                                   "reward": reward}  # fmt: skip

    def block(carry, keys):
        obs, state = carry
        carry, record = jax.lax.scan(step, carry, keys)
        return carry, (obs, state, record)

    keys = jax.random.split(jax.random.split(key)[1], n_states * every)
    keys = keys.reshape(n_states, every, *keys.shape[1:])
    _, (obs, states, record) = jax.lax.scan(block, init, keys)
    record = jax.tree_util.tree_map(lambda x: x.reshape(n_states * every, *x.shape[2:]), record)
    return obs, states, record
