"""One VVO environment step as pure functions around the physics call.

A step is ``pre_physics -> physics -> transition -> auto_reset``:

* :func:`pre_physics`: action and state to the half-hour's :class:`~jaxvvo.grid.opendss.Scenario`
  (actual loads and PV of row ``t``, taps and capacitors of the action, inverter kvar from the
  action's fractions clipped to ``|q| <= sqrt(s^2 - p^2)`` at the actual PV, Eq. 5);
* the physics: any solver of a ``Scenario`` giving a :class:`PhysicsResult` (the JAX power flow in
  :class:`jaxvvo.env.VVOEnv`, OpenDSS in :class:`jaxvvo.env.twin.OpenDSSVVOEnv`);
* :func:`transition`: reward (Eq. 11, :mod:`jaxvvo.env.reward`), ``info``, the next state and the
  observation it gives (``final_obs``), truncation at the episode length;
* :func:`auto_reset`: where the episode ended, a fresh start at a random day of the split.

The surrogate and the OpenDSS twin run exactly these functions; only the physics differs. The
observation needs no physics, so a reset needs no power flow; the state carries the last
step's node voltages only as the next solve's starting point (a warm start, zeros at the start
of an episode: from no load).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxvvo.env.obs import NOMINAL_V_PREV, EnvSeries, ObsLayout, observe
from jaxvvo.env.reward import Costs, VoltageSummary, reward_terms, summarize
from jaxvvo.env.spaces import ActionSpec, VVOAction, inverter_kvar, resolve_action
from jaxvvo.grid.opendss import Scenario

__all__ = [
    "EnvParams",
    "EnvState",
    "EnvStatic",
    "PhysicsResult",
    "auto_reset",
    "observation",
    "pre_physics",
    "reset_state",
    "transition",
    "transition_from_summary",
    "voltage_summary",
]


class PhysicsResult(NamedTuple):
    """What the environment needs from a power-flow solve of one scenario.

    Attributes:
      vpu: [N] voltage magnitudes (pu), the case's node order.
      p_loss_kw: active power loss (kW).
      converged: bool.
      iterations: int32 solver iterations.
      residual: the solver's final mismatch (0 where it reports none).
      voltages: [N] complex node voltages (V), the case's node order, which the next step's
        solve starts from; ``None`` where the physics needs no start (OpenDSS keeps its own).
    """

    vpu: jax.Array
    p_loss_kw: jax.Array
    converged: jax.Array
    iterations: jax.Array
    residual: jax.Array
    voltages: jax.Array | None = None


class EnvParams(NamedTuple):
    """Numeric parameters of the environment (a pytree; vmap over it for several splits, cost
    settings or perturbed networks of one shape).

    Attributes:
      series: the split's data (:class:`~jaxvvo.env.obs.EnvSeries`).
      costs: reward weights and voltage limits (:class:`~jaxvvo.env.reward.Costs`).
      pv_kva: [G] inverter ratings (kVA).
      network: the physics' numeric parameters (the power-flow network; ``None`` for OpenDSS).
    """

    series: EnvSeries
    costs: Costs
    pv_kva: jax.Array
    network: Any = None


class EnvState(NamedTuple):
    """Where an episode is.

    Attributes:
      t: int32 row of ``series`` of the half-hour to control next.
      step: int32 steps taken in the episode.
      taps: [R] int32 taps in force (set at t-1).
      caps: [C] int32 capacitor states in force.
      pv_kvar: [G] inverter kvar applied at t-1 (0 at the start of an episode).
      voltages: [N] complex node voltages (V) of the solve at t-1, where the next solve starts
        (zeros at the start of an episode: the solve starts from no load); ``None`` in states
        built without physics.
      v_prev: [3] the t-1 solution's ``(v_min, v_max, share of monitored phases violated)``
        (:data:`~jaxvvo.env.obs.NOMINAL_V_PREV` at the start of an episode), observed where the
        layout has ``voltages``; ``None``: nominal.
    """

    t: jax.Array
    step: jax.Array
    taps: jax.Array
    caps: jax.Array
    pv_kvar: jax.Array
    voltages: jax.Array | None = None
    v_prev: jax.Array | None = None


@dataclass(frozen=True, eq=False)
class EnvStatic:
    """Static structure shared by the surrogate and the twin.

    Attributes:
      spec: the action sizes.
      layout: the observation layout.
      monitored: [N] bool, the phase voltages that count (numpy, static).
      episode_length: steps per episode (default one day, 48 half-hours).
      terminate_on_failure: end the episode (``terminated``) where the power flow failed;
        otherwise the failure is only penalised and flagged.
      obs_dtype: dtype of observations and rewards.
      info_voltages: put every node's voltage magnitude (``vpu``, [N] pu) in ``info``, for
        online testing (Figs. 10, Table III); off in training, where it would only cost memory.
    """

    spec: ActionSpec
    layout: ObsLayout
    monitored: np.ndarray
    episode_length: int = 48
    terminate_on_failure: bool = False
    obs_dtype: Any = jnp.float32
    info_voltages: bool = False

    @property
    def obs_dim(self) -> int:
        return self.layout.obs_dim


def pre_physics(
    static: EnvStatic, params: EnvParams, state: EnvState, action: VVOAction
) -> Scenario:
    """The scenario the physics solves for ``action`` at row ``state.t`` (actual data).

    The action is first made valid and resolved against the taps in force
    (:func:`~jaxvvo.env.spaces.resolve_action`); the inverter kvar is
    ``q * sqrt(max(s^2 - p^2, 0))`` at the actual PV output ``p`` of the half-hour.
    """
    action = resolve_action(static.spec, state.taps, action, state.caps)
    s = params.series
    pv_kw = s.pv_kw[state.t]
    return Scenario(
        load_kw=s.load_kw[state.t],
        load_kvar=s.load_kvar[state.t],
        pv_kw=pv_kw,
        pv_kvar=inverter_kvar(action.q.astype(pv_kw.dtype), pv_kw, params.pv_kva),
        taps=action.taps,
        caps=action.caps,
    )


def observation(static: EnvStatic, params: EnvParams, state: EnvState):
    """The observation of ``state`` (:func:`jaxvvo.env.obs.observe`)."""
    return observe(
        static.layout,
        params.series,
        state.t,
        state.taps,
        state.caps,
        state.pv_kvar,
        static.obs_dtype,
        state.v_prev,
    )


def transition_from_summary(
    static: EnvStatic,
    params: EnvParams,
    state: EnvState,
    scenario: Scenario,
    summary: VoltageSummary,
    iterations=0,
    residual=0.0,
    voltages=None,
):
    """Reward, ``info`` and next state of a step whose physics is already reduced to a
    :class:`~jaxvvo.env.reward.VoltageSummary` (no reset); ``voltages`` [N] the solve's node
    voltages, carried to the next state where the state carries them.

    Returns:
      ``(final_obs, next_state, reward, terminated, truncated, info)``: ``final_obs`` is the
      observation of ``next_state``; ``info`` holds scalars plus ``final_obs``.
    """
    terms = reward_terms(
        params.costs, summary, state.taps, scenario.taps, state.caps, scenario.caps
    )
    next_state = EnvState(
        t=state.t + 1,
        step=state.step + 1,
        taps=jnp.asarray(scenario.taps, jnp.int32),
        caps=jnp.asarray(scenario.caps, jnp.int32),
        pv_kvar=jnp.asarray(scenario.pv_kvar, state.pv_kvar.dtype),
        voltages=(
            state.voltages
            if voltages is None or state.voltages is None
            else jnp.asarray(voltages, state.voltages.dtype)
        ),
        v_prev=voltage_summary(static, summary, state.pv_kvar.dtype),
    )
    final_obs = observation(static, params, next_state)
    truncated = next_state.step >= static.episode_length
    terminated = jnp.logical_and(static.terminate_on_failure, ~summary.ok)
    reward = terms.reward.astype(static.obs_dtype)
    info = {
        "reward": reward,
        "loss_cost": terms.loss_cost,
        "violation_cost": terms.violation_cost,
        "switching_cost": terms.switching_cost,
        "switchings": terms.switchings,
        "p_loss_kw": summary.p_loss_kw,
        "v_min": summary.v_min,
        "v_max": summary.v_max,
        "v_mean": summary.v_mean,
        "n_violations": summary.n_violations,
        "converged": summary.ok,
        "pf_iterations": jnp.asarray(iterations, jnp.int32),
        "pf_residual": jnp.nan_to_num(jnp.asarray(residual), nan=jnp.inf),
        "t": state.t,
        "final_obs": final_obs,
    }
    return final_obs, next_state, reward, terminated, truncated, info


def transition(
    static: EnvStatic,
    params: EnvParams,
    state: EnvState,
    scenario: Scenario,
    physics: PhysicsResult,
):
    """:func:`transition_from_summary` of a full :class:`PhysicsResult` (no reset)."""
    summary = summarize(
        physics.vpu,
        physics.p_loss_kw,
        physics.converged,
        static.monitored,
        params.costs.v_min,
        params.costs.v_max,
    )
    out = transition_from_summary(
        static,
        params,
        state,
        scenario,
        summary,
        physics.iterations,
        physics.residual,
        physics.voltages,
    )
    if static.info_voltages:
        out[5]["vpu"] = physics.vpu
    return out


def voltage_summary(static: EnvStatic, summary: VoltageSummary, dtype) -> jax.Array:
    """``[3]`` ``(v_min, v_max, share of monitored phases violated)`` of one solution (a failed
    one reads ``(0, 0, 1)``), the next state's ``v_prev``."""
    n_mon = max(int(np.sum(static.monitored)), 1)
    share = jnp.asarray(summary.n_violations, dtype) / n_mon
    return jnp.stack([jnp.asarray(summary.v_min, dtype), jnp.asarray(summary.v_max, dtype), share])


def reset_state(static: EnvStatic, key, params: EnvParams, start=None) -> EnvState:
    """A fresh episode at a random valid start row of the split (or at row ``start``); its
    voltages zero (the first solve starts from no load), complex of the series' dtype, and its
    voltage summary nominal."""
    s = params.series
    if start is None:
        k = jax.random.randint(key, (), 0, s.n_starts)
        t = s.starts[k]
    else:
        t = jnp.asarray(start, jnp.int32)
    return EnvState(
        t=t,
        step=jnp.zeros((), jnp.int32),
        taps=s.taps_prev[t],
        caps=s.caps_prev[t],
        pv_kvar=jnp.zeros(s.pv_kw.shape[1:], s.pv_kw.dtype),
        voltages=jnp.zeros(
            static.monitored.shape,
            jnp.complex128 if s.pv_kw.dtype == jnp.float64 else jnp.complex64,
        ),
        v_prev=jnp.asarray(NOMINAL_V_PREV, s.pv_kw.dtype),
    )


def auto_reset(static: EnvStatic, key, params: EnvParams, next_state, final_obs, done):
    """``(obs, state)``: ``(final_obs, next_state)``, or a fresh episode where ``done``.

    Unbatched, the reset branch runs only where the episode ended (``lax.cond``); under
    ``vmap`` both branches run and one is selected, which costs one observation build and no
    power flow.
    """

    def fresh(_):
        state = reset_state(static, key, params)
        return observation(static, params, state), state

    return jax.lax.cond(done, fresh, lambda _: (final_obs, next_state), None)
