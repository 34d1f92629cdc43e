"""The VVO environment, functional and vmappable (gymnax-style, no gymnax dependency).

One step is one half-hour: apply the action (:class:`VVOAction`: taps, capacitor states and
inverter Q fractions), solve the power flow with the actual loads and PV of that half-hour,
compute the reward (Eq. 11, :mod:`jaxvvo.env.reward`), move to the next half-hour. Episodes last
``episode_length`` steps (default one day, 48) and start at random days of the chosen split;
``step`` resets by itself where an episode ended (the returned ``obs`` is then the new episode's
first, ``info['final_obs']`` the one the step reached).

    >>> engine = OpenDSSCase("ieee13")
    >>> env = make_env(engine)                                  # static, hashable
    >>> net = powerflow_network(engine)                         # the surrogate's network
    >>> params = make_params(env, engine, case_series, split="train", observe="actual",
    ...                      network=net)
    >>> obs, state = env.reset(key, params)
    >>> obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)
    >>> jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, states, actions, params)

``reset(key, params) -> (obs, state)`` and ``step(key, state, action, params)`` are pure and
jittable, and vmap over keys, states and actions and over :class:`EnvParams`. The observation
(layout and normalisation) is documented in :mod:`jaxvvo.env.obs`; the action in
:mod:`jaxvvo.env.spaces`; the step's pieces in :mod:`jaxvvo.env.core`, shared with the OpenDSS
twin :class:`jaxvvo.env.twin.OpenDSSVVOEnv`.

``info``: ``reward``, ``loss_cost``, ``violation_cost``, ``switching_cost`` ($, before the
reward scale), ``switchings``, ``p_loss_kw``, ``v_min``, ``v_max``, ``v_mean`` (monitored phase
voltages, pu), ``n_violations``, ``converged`` (power-flow status), ``pf_iterations``,
``pf_residual``, ``t`` (the row controlled), ``final_obs``, and ``vpu`` ([N] node voltages,
pu) where the environment was made with ``info_voltages=True``.

With a physics adversary (``make_env(..., adversary="corners"|"pgd")``,
:mod:`jaxvvo.env.adversary`) the reward's violation term is taken at the worst of the actual
injections and the adversary's inside the half-hour's uncertainty set (same taps, capacitors and
Q fractions); the loss and switching terms stay the actual ones. ``info`` keeps the actual
step's terms and metrics (``violation_cost``, ``n_violations``, ...) and adds
``adv_n_violations`` (the adversary's worst count), ``adv_violation_cost`` (the violation term
the reward used, $), ``adv_objective`` (its soft-max objective, pu) and ``adv_failed`` (its
solves that did not converge); ``reward`` is the adversarial one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import chex
import jax.numpy as jnp
import numpy as np

import powerflow
from jaxvvo.env.adversary import ADVERSARIES, Adversary, Decision, make_adversary
from jaxvvo.env.core import (
    EnvParams,
    EnvState,
    EnvStatic,
    PhysicsResult,
    auto_reset,
    observation,
    pre_physics,
    reset_state,
    transition,
)
from jaxvvo.env.obs import EnvSeries, build_series, make_layout
from jaxvvo.env.reward import Costs, VoltageSummary, make_costs, reward_terms
from jaxvvo.env.spaces import ActionSpec, VVOAction
from jaxvvo.env.uncertainty import set_row
from jaxvvo.grid.surrogate import powerflow_network

__all__ = [
    "SURROGATE_TOL_FLOAT32",
    "VVOEnv",
    "make_env",
    "make_params",
    "split_rows",
    "surrogate_physics",
]

Physics = Callable[[Any, Any], PhysicsResult]

_NO_NETWORK = (
    "the environment's physics needs its network: make_params(..., network=net), with "
    "net = jaxvvo.grid.powerflow_network(engine) for the JAX power flow (or the network "
    "surrogate_physics(engine) returns)"
)


@dataclass(frozen=True, eq=False)
class VVOEnv(EnvStatic):
    """The functional VVO environment of one case (static; hashed by identity).

    Attributes (beyond :class:`~jaxvvo.env.core.EnvStatic`):
      physics: ``physics(network, scenario) -> PhysicsResult``, jittable and vmappable; the
        network is ``params.network`` (given to :func:`make_params`). :func:`make_env` puts the
        JAX power flow here.
      warm_start: call ``physics(network, scenario, v0)`` with ``v0`` the state's voltages
        (the previous half-hour's solution; zeros at the start of an episode), and carry the
        result's ``voltages`` to the next state.
      adversary: ``"none"``, ``"corners"`` or ``"pgd"`` (:mod:`jaxvvo.env.adversary`).
      adversary_steps: the pgd attack's ascent steps ``K``.
      adversary_shrink: the uncertainty set's budget rho (:mod:`jaxvvo.env.uncertainty`),
        which :func:`make_params` applies.
      attacks: the adversary's functions (:func:`~jaxvvo.env.adversary.make_adversary`).
    """

    physics: Physics | None = None
    warm_start: bool = False
    adversary: str = "none"
    adversary_steps: int = 5
    adversary_shrink: float = 1.0
    attacks: Adversary | None = None

    @property
    def action_spec(self) -> ActionSpec:
        return self.spec

    def reset(self, key, params: EnvParams):
        """``(obs[obs_dim], state)`` of a fresh episode at a random day of the split."""
        state = reset_state(self, key, params)
        return observation(self, params, state), state

    def step(self, key, state: EnvState, action: VVOAction, params: EnvParams):
        """``(obs, state, reward, terminated, truncated, info)``, resetting where it ended."""
        if self.physics is None:
            raise ValueError("this VVOEnv has no physics (make_env(..., physics=...))")
        if params.network is None:
            raise ValueError(_NO_NETWORK)
        scenario = pre_physics(self, params, state, action)
        if self.warm_start:
            result = self.physics(params.network, scenario, state.voltages)
        else:
            result = self.physics(params.network, scenario)
        final_obs, next_state, reward, terminated, truncated, info = transition(
            self, params, state, scenario, result
        )
        if self.adversary != "none":
            reward, info = self._adversarial(params, state, action, scenario, result, info)
        obs, state = auto_reset(
            self, key, params, next_state, final_obs, jnp.logical_or(terminated, truncated)
        )
        return obs, state, reward, terminated, truncated, info

    def _adversarial(self, params: EnvParams, state, action, scenario, result, info):
        """The reward with its violation term at the worst of the actual and the adversary's
        injections, and ``info`` with the adversary's entries."""
        uset = params.series.uncertainty
        if uset is None:
            raise ValueError(
                f"make_env(..., adversary={self.adversary!r}) needs the uncertainty set in the "
                "series: build its params with make_params(env, ...)"
            )
        costs = params.costs
        decision = Decision(scenario.taps, scenario.caps, jnp.clip(action.q, -1.0, 1.0),
                            params.pv_kva)  # fmt: skip
        v0 = result.voltages
        if v0 is not None:  # warm-start the attack from the actual solution where it exists
            v0 = jnp.where(result.converged, v0, jnp.zeros_like(v0))
        adv = self.attacks.attack(
            params.network, decision, set_row(uset, state.t), (costs.v_min, costs.v_max), v0,
            kind=self.adversary, steps=self.adversary_steps,
        )  # fmt: skip
        # Eq. (11) of the actual step's summary with the worst violation count in it
        summary = VoltageSummary(
            p_loss_kw=info["p_loss_kw"],
            n_violations=jnp.maximum(info["n_violations"], adv.n_violations),
            v_min=info["v_min"],
            v_max=info["v_max"],
            v_mean=info["v_mean"],
            ok=info["converged"],
        )
        terms = reward_terms(costs, summary, state.taps, scenario.taps, state.caps, scenario.caps)
        reward = terms.reward.astype(self.obs_dtype)
        info = dict(info)
        info.update(
            reward=reward,
            adv_n_violations=adv.n_violations,
            adv_violation_cost=terms.violation_cost,
            adv_objective=adv.objective,
            adv_failed=adv.n_failed,
        )
        return reward, info


def surrogate_physics(engine, *, tol: float | None = None) -> tuple[Physics, Any]:
    """The JAX power flow of a compiled case: ``(physics, network)``.

    ``physics(network, scenario, v0=None)`` solves one :class:`~jaxvvo.grid.opendss.Scenario`
    with :func:`powerflow.solve` (tap ratios from the case's
    :class:`~jaxvvo.grid.cases.TapRange`), from the node voltages ``v0`` where given (a warm
    start: the environment passes the previous half-hour's, zeros at an episode's start),
    trying :data:`powerflow.PLAIN_FIRST` plain sweeps before Anderson mixing on every kernel
    (the solver's default does so only on the dense one): on the 13-node feeder they converge
    in 6-8 iterations at the environment's tolerance and cost less per iteration, which makes
    the vmapped environment 1.2-1.3x faster; where they do not converge (heavy load on large
    feeders) the mixed iteration runs from scratch.

    Args:
      tol: the solver's convergence tolerance (``max |dV| / Vbase``, pu); ``None``: the
        solver's float64 default (:data:`powerflow.DEFAULT_TOL`, 1e-10) for float64
        scenarios and :data:`SURROGATE_TOL_FLOAT32` for float32 ones.
    """
    return _surrogate(engine.case.taps, tol), powerflow_network(engine)


def _surrogate(taps, tol) -> Physics:
    def physics(net, scenario, v0=None) -> PhysicsResult:
        dtype = jnp.asarray(scenario.load_kw).dtype
        injections = powerflow.Injections(
            load_kw=scenario.load_kw,
            load_kvar=scenario.load_kvar,
            pv_kw=scenario.pv_kw,
            pv_kvar=scenario.pv_kvar,
        )
        controls = powerflow.Controls(
            tap_ratio=taps.ratio_min + jnp.asarray(scenario.taps, dtype) * taps.step,
            cap_on=jnp.asarray(scenario.caps, dtype),
        )
        if tol is not None:
            solve_tol = tol
        elif jnp.dtype(dtype) == jnp.float64:
            solve_tol = powerflow.DEFAULT_TOL["float64"]
        else:
            solve_tol = SURROGATE_TOL_FLOAT32
        r = powerflow.solve(
            net, injections, controls, tol=solve_tol, plain_first=powerflow.PLAIN_FIRST, v0=v0
        )
        return PhysicsResult(
            vpu=r.vpu,
            p_loss_kw=r.p_loss_kw,
            converged=r.converged,
            iterations=r.iterations,
            residual=r.residual,
            voltages=r.voltages,
        )

    return physics


#: The surrogate's convergence tolerance for float32 scenarios (``max |dV| / Vbase``, pu), ten
#: times the solver's float32 default (:data:`powerflow.DEFAULT_TOL`): the agents train on
#: float32 steps whose rewards and voltage-limit tests (0.05 pu from nominal) resolve far
#: coarser than 1e-5 pu, and every vmapped step saves the iterations the tighter test costs.
SURROGATE_TOL_FLOAT32 = 1e-5


def make_env(
    engine,
    *,
    robust: bool = False,
    episode_length: int = 48,
    physics: Physics | str | None = "surrogate",
    terminate_on_failure: bool = False,
    obs_dtype=jnp.float32,
    pf_tol: float | None = None,
    info_voltages: bool = False,
    warm_start: bool = False,
    tap_step: int = 0,
    cap_commands: bool = False,
    observe_voltages: bool = False,
    adversary: str = "none",
    adversary_steps: int = 5,
    adversary_shrink: float = 1.0,
) -> VVOEnv:
    """The environment of a compiled case (:class:`~jaxvvo.grid.opendss.OpenDSSCase`).

    Args:
      robust: append the EnbPI bounds to the observation (the paper's ``s_adv``, Eq. 15).
      episode_length: half-hours per episode.
      physics: ``"surrogate"`` (the JAX power flow, whose network
        :func:`jaxvvo.grid.powerflow_network` builds: hand it to :func:`make_params`), a callable
        ``physics(network, scenario) -> PhysicsResult``, or ``None`` (no physics: for the
        OpenDSS twin, which brings its own).
      terminate_on_failure: end the episode where the power flow fails (it is always penalised).
      obs_dtype: dtype of observations and rewards (float32 for the agents).
      pf_tol: the surrogate's convergence tolerance (see :func:`surrogate_physics`).
      info_voltages: ``info["vpu"]``, every node's voltage (pu), beside the scalars.
      warm_start: start each solve from the previous half-hour's voltages (see
        :class:`VVOEnv`; a given callable then takes ``(network, scenario, v0)``). Off by
        default: it saves a fifth of the iterations, but its float32 results differ from the
        cold start's within the solver's tolerance, which training amplifies.
      tap_step: 0, actions set tap positions (the paper's); ``k > 0``, actions are tap commands
        that move each regulator by at most ``k`` positions (:class:`ActionSpec`).
      cap_commands: each capacitor's action is off, keep or on (:class:`ActionSpec`).
      observe_voltages: append the last solution's lowest and highest monitored voltage and
        share of phases violated to the observation (``v_prev``, :mod:`jaxvvo.env.obs`); not
        in the paper's state.
      adversary: ``"none"`` (the paper's environment), ``"corners"`` or ``"pgd"``: the
        reward's violation term at the worst of the actual injections and an adversary's
        inside the uncertainty set (:mod:`jaxvvo.env.adversary`); needs a physics
        differentiable in the injections (the surrogate's, or a callable taking ``v0``).
      adversary_steps: ``K``, the pgd attack's ascent steps.
      adversary_shrink: the uncertainty set's budget rho in (0, 1]
        (:mod:`jaxvvo.env.uncertainty`).
    """
    if episode_length < 1:
        raise ValueError(f"episode_length must be >= 1, got {episode_length}")
    if adversary not in ADVERSARIES:
        raise ValueError(f"adversary must be one of {ADVERSARIES}, not {adversary!r}")
    if not 0.0 < float(adversary_shrink) <= 1.0:
        raise ValueError(f"adversary_shrink must be in (0, 1], got {adversary_shrink}")
    if int(adversary_steps) < 1:
        raise ValueError(f"adversary_steps must be >= 1, got {adversary_steps}")
    takes_v0 = physics == "surrogate" or bool(warm_start)
    if physics == "surrogate":
        physics = _surrogate(engine.case.taps, pf_tol)
    attacks = None
    if adversary != "none":
        if physics is None:
            raise ValueError(f"adversary={adversary!r} needs the environment's own physics")
        attacks = make_adversary(
            physics, engine.monitored, n_loads=len(engine.loads), warm=takes_v0
        )
    return VVOEnv(
        spec=ActionSpec.from_case(engine.case, tap_step=tap_step, cap_commands=cap_commands),
        layout=make_layout(engine, robust=robust, voltages=observe_voltages),
        monitored=np.asarray(engine.monitored, dtype=bool),
        episode_length=episode_length,
        terminate_on_failure=terminate_on_failure,
        obs_dtype=obs_dtype,
        info_voltages=info_voltages,
        physics=physics,
        warm_start=bool(warm_start) and physics is not None,
        adversary=adversary,
        adversary_steps=int(adversary_steps),
        adversary_shrink=float(adversary_shrink),
        attacks=attacks,
    )


def split_rows(data, split) -> tuple[int, int]:
    """The half-open row range of ``split`` in a case series.

    ``split`` is a name looked up on the series' :class:`~jaxvvo.data.Split` (``"history"``,
    ``"train"``, ``"test"``), ``"all"`` (every row), or a ``(start, stop)`` pair, ``range`` or
    ``slice``.
    """
    total = len(np.asarray(data.time))
    if isinstance(split, str):
        if split == "all":
            return 0, total
        parts = data.split
        if split not in parts._fields:
            raise ValueError(f"the series has no split {split!r} (it has {list(parts._fields)})")
        split = getattr(parts, split)
    if isinstance(split, slice):
        split = range(*split.indices(total))
    if isinstance(split, range):
        return int(split.start), int(split.stop)
    start, stop = split
    return int(start), int(stop)


def make_params(
    env: VVOEnv,
    engine,
    data,
    *,
    split="train",
    observe: str = "forecast",
    costs: Costs | None = None,
    taps_prev=None,
    caps_prev=None,
    network=None,
    dtype=None,
    need_starts: bool = True,
) -> EnvParams:
    """The numeric parameters of ``env`` on one split of a case series.

    Args:
      data: the case's ``CaseSeries`` (:mod:`jaxvvo.data`), or anything with its fields.
      split: see :func:`split_rows`.
      observe: ``"forecast"`` (online testing) or ``"actual"`` (offline training).
      costs: reward weights (default: the paper's, :func:`~jaxvvo.env.reward.make_costs`, with the
        case's voltage limits).
      taps_prev, caps_prev: [T, R] / [T, C] settings in force before each row of ``data``, where
        episodes starting there begin (e.g. the historical dataset's previous half-hour,
        :func:`jaxvvo.env.history.settings_before`); default the case's compiled settings.
      network: the physics' numeric parameters, ``env.physics``'s first argument: required
        where ``env`` has physics (the surrogate's: :func:`jaxvvo.grid.powerflow_network` of
        ``engine``, built once by the caller and shared by every split), ``None`` without.
      dtype: float dtype of the series (default JAX's default float).
      need_starts: raise where no episode can start in the split (see
        :func:`~jaxvvo.env.obs.build_series`).

    Where ``env`` has an adversary, the series carries the split's uncertainty set (budget
    ``env.adversary_shrink``; ``data`` then needs its ``*_hat``, ``*_lo`` and ``*_hi`` fields).
    """
    if network is None and env.physics is not None:
        raise ValueError(_NO_NETWORK)
    series = build_series(
        env.layout,
        engine,
        data,
        split_rows(data, split),
        episode_length=env.episode_length,
        observe=observe,
        taps_prev=taps_prev,
        caps_prev=caps_prev,
        dtype=dtype,
        need_starts=need_starts,
        uncertainty=None if env.adversary == "none" else env.adversary_shrink,
    )
    case = engine.case
    if costs is None:
        costs = make_costs(v_min=case.v_min, v_max=case.v_max, dtype=dtype)
    kva = jnp.asarray([pv.kva_rated for pv in case.pvs], dtype=series.pv_kw.dtype)
    _check_series(env, series, kva)
    return EnvParams(series=series, costs=costs, pv_kva=kva, network=network)


def _check_series(env: VVOEnv, s: EnvSeries, pv_kva) -> None:
    """The series' shapes against the environment's sizes: [T] rows of L loads, G inverters,
    B buses, R taps, C capacitors; int32 settings and starts."""
    lay = env.layout
    n_load, n_pv, n_bus = len(lay.load_bus), len(lay.pv_bus), lay.n_bus
    chex.assert_shape([s.load_kw, s.load_kvar], (None, n_load))
    chex.assert_shape(s.pv_kw, (None, n_pv))
    chex.assert_shape([s.p_bus, s.q_bus, s.p_obs, s.q_obs], (None, n_bus))
    chex.assert_shape(s.bounds, (None, 4 if lay.robust else 0, n_bus))
    chex.assert_shape(s.time, (None, 4))
    chex.assert_shape(s.taps_prev, (None, env.spec.n_regulators))
    chex.assert_shape(s.caps_prev, (None, env.spec.n_capacitors))
    rows = [s.load_kw, s.load_kvar, s.pv_kw, s.p_bus, s.q_bus, s.p_obs, s.q_obs, s.bounds]
    chex.assert_equal_shape_prefix([*rows, s.time, s.taps_prev, s.caps_prev], 1)
    chex.assert_type([s.taps_prev, s.caps_prev, s.starts, s.n_starts], jnp.int32)
    chex.assert_shape([s.scale], (n_bus,))
    chex.assert_shape(pv_kva, (n_pv,))
    if s.uncertainty is not None:
        u = s.uncertainty
        chex.assert_shape([u.lo, u.hi, u.hat], (s.load_kw.shape[0], 2 * n_load + n_pv))
