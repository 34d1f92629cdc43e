"""The VVO reward, Eq. (11) of the paper, and the voltage summary it is computed from.

``r_t = -scale * (C_p * P_loss,t + C_v * n_violations,t + C_u * switchings,t)`` with

* ``P_loss,t``: the feeder's active power loss in MW (``p_loss_kw / 1000``), multiplied by
  ``loss_hours`` (default 1.0, see below);
* ``n_violations,t``: the number of monitored phase voltages (every node but the source bus,
  :attr:`jaxvvo.grid.opendss.OpenDSSCase.monitored`) outside ``[v_min, v_max] = [0.95, 1.05]`` pu:
  the paper's sum over nodes of the indicators, each node counted per phase;
* ``switchings,t``: ``sum |Tap_{t-1} - Tap_t|`` over the regulator tap positions (a move of three
  positions counts three) plus ``sum |cap_{t-1} - cap_t|`` over capacitor units: the paper's
  ``Tap`` is "the list of status of voltage regulators and capacitor bank";
* ``scale``: Table II's reward scale 5, multiplying the reward (as in SAC, where the reward scale
  of 5 comes from).

**Costs.** Section IV.A says "the active power loss cost C_p, voltage violation C_v, and
switching cost C_u are set as 20.0 $/MWh, 0.1 $/switching, and 1.0 $/p.u., respectively". The
units sit with the right concepts but the values are listed out of order against the names; we
read the units: ``C_p = 20 $/MWh``, ``C_u = 0.1 $ per switching``, ``C_v = 1.0 $`` per phase
voltage outside the limits (Eq. 11 counts indicators, so "per p.u." can only mean per violating
per-unit voltage, not per p.u. of deviation).

**MW or MWh.** Eq. (11) applies C_p to ``P_loss,t``, a power, and the paper reports losses in MW
(Tables IV-V), so by default C_p multiplies MW: the loss term is the cost rate in $/h at the
half-hour's operating point, keeping the paper's balance between loss and violations. Pass
``loss_hours=0.5`` to price the energy lost in the half-hour instead (MWh).

**Failed power flows.** A step whose power flow did not converge (or returned non-finite values)
counts every monitored phase voltage as violated and no loss (nothing is NaN); the switching
term is unchanged. ``info['converged']`` flags it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxvvo.metrics import violation_counts

__all__ = ["Costs", "RewardTerms", "VoltageSummary", "make_costs", "reward_terms", "summarize"]


class Costs(NamedTuple):
    """Reward weights, a pytree of scalars (vmappable, e.g. over cost sweeps).

    Attributes:
      c_p: loss cost ($/MWh; times MW times ``loss_hours``).
      c_v: cost per phase-voltage violation ($).
      c_u: cost per switching ($ per tap position moved or capacitor switched).
      scale: reward scale (Table II: 5), multiplies the reward.
      loss_hours: hours the loss is priced over (1.0: C_p times MW, Eq. 11 as written).
      v_min, v_max: voltage limits (pu).
    """

    c_p: jax.Array
    c_v: jax.Array
    c_u: jax.Array
    scale: jax.Array
    loss_hours: jax.Array
    v_min: jax.Array
    v_max: jax.Array


def make_costs(
    *,
    c_p: float = 20.0,
    c_v: float = 1.0,
    c_u: float = 0.1,
    scale: float = 5.0,
    loss_hours: float = 1.0,
    v_min: float = 0.95,
    v_max: float = 1.05,
    dtype=None,
) -> Costs:
    """The paper's costs (Section IV.A, Table II) as arrays; keyword-only overrides."""
    values = (c_p, c_v, c_u, scale, loss_hours, v_min, v_max)
    return Costs(*(jnp.asarray(v, dtype=dtype or jnp.result_type(float)) for v in values))


class VoltageSummary(NamedTuple):
    """What the reward and ``info`` need from a power-flow solution (scalars).

    Attributes:
      p_loss_kw: active power loss (kW), 0 where the solve failed.
      n_violations: int32 monitored phase voltages outside the limits (all of them where the
        solve failed).
      v_min, v_max, v_mean: over the monitored phase voltages (pu), 0 where the solve failed.
      ok: the solve converged and gave finite numbers.
    """

    p_loss_kw: jax.Array
    n_violations: jax.Array
    v_min: jax.Array
    v_max: jax.Array
    v_mean: jax.Array
    ok: jax.Array


def summarize(vpu, p_loss_kw, converged, monitored, v_min, v_max) -> VoltageSummary:
    """Reduce one solution to a :class:`VoltageSummary`.

    Args:
      vpu: [N] voltage magnitudes (pu), node order of the case.
      p_loss_kw: scalar loss (kW).
      converged: scalar bool from the solver.
      monitored: [N] bool (static numpy or array): the phase voltages that count.
      v_min, v_max: limits (pu).
    """
    vpu = jnp.asarray(vpu)
    monitored = jnp.asarray(monitored, dtype=bool)
    ok = jnp.asarray(converged, dtype=bool) & jnp.isfinite(p_loss_kw)
    ok = ok & jnp.all(jnp.where(monitored, jnp.isfinite(vpu), True))
    v = jnp.where(monitored & jnp.isfinite(vpu), vpu, 1.0)
    n_mon = jnp.sum(monitored)
    counted = violation_counts(v, monitored, v_min=v_min, v_max=v_max)
    n_viol = jnp.where(ok, counted, n_mon).astype(jnp.int32)
    zero = jnp.zeros((), v.dtype)
    v_lo = jnp.min(jnp.where(monitored, v, jnp.inf))
    v_hi = jnp.max(jnp.where(monitored, v, -jnp.inf))
    v_mean = jnp.sum(jnp.where(monitored, v, 0.0)) / jnp.maximum(n_mon, 1)
    return VoltageSummary(
        p_loss_kw=jnp.where(ok, p_loss_kw, zero).astype(v.dtype),
        n_violations=n_viol,
        v_min=jnp.where(ok, v_lo, zero),
        v_max=jnp.where(ok, v_hi, zero),
        v_mean=jnp.where(ok, v_mean, zero),
        ok=ok,
    )


class RewardTerms(NamedTuple):
    """Eq. (11) term by term, before the reward scale; costs in $, ``reward`` scaled.

    Attributes:
      loss_cost: ``C_p * loss_hours * p_loss_kw / 1000``.
      violation_cost: ``C_v * n_violations``.
      switching_cost: ``C_u * switchings``.
      switchings: ``sum |dtap| + sum |dcap|`` (int32).
      reward: ``-scale * (loss_cost + violation_cost + switching_cost)``.
    """

    loss_cost: jax.Array
    violation_cost: jax.Array
    switching_cost: jax.Array
    switchings: jax.Array
    reward: jax.Array


def reward_terms(
    costs: Costs, summary: VoltageSummary, taps_prev, taps, caps_prev, caps
) -> RewardTerms:
    """Eq. (11) for one step.

    Args:
      costs: the weights.
      summary: the step's :class:`VoltageSummary`.
      taps_prev, taps: [R] int positions in force before and after the action.
      caps_prev, caps: [C] int states before and after.
    """
    moved = jnp.sum(jnp.abs(jnp.asarray(taps, jnp.int32) - jnp.asarray(taps_prev, jnp.int32)))
    switched = jnp.sum(jnp.abs(jnp.asarray(caps, jnp.int32) - jnp.asarray(caps_prev, jnp.int32)))
    switchings = (moved + switched).astype(jnp.int32)
    loss_cost = costs.c_p * costs.loss_hours * summary.p_loss_kw / 1000.0
    violation_cost = costs.c_v * summary.n_violations
    switching_cost = costs.c_u * switchings
    reward = -costs.scale * (loss_cost + violation_cost + switching_cost)
    return RewardTerms(
        loss_cost=loss_cost,
        violation_cost=violation_cost,
        switching_cost=switching_cost,
        switchings=switchings,
        reward=reward,
    )
