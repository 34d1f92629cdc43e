"""The hybrid VVO action (paper Section III.B.3) and the maps between it and an actor's outputs.

One decision per half-hour is a :class:`VVOAction` pytree:

* ``taps[R]`` int32 in ``0..tap_positions-1``: one tap position per regulator group, ratio
  ``1 + (tap - 16) * 0.00625`` (:class:`~jaxvvo.grid.cases.TapRange`); or, where the spec has a
  ``tap_step`` ``k > 0``, a *tap command* in ``0..2k``: move by ``command - k`` positions from the
  taps in force, clipped to the range (:func:`resolve_action`);
* ``caps[C]`` int32 in ``{0, 1}``: one on/off state per capacitor unit; or, where the spec has
  ``cap_commands``, a command in ``{0, 1, 2}``: off, keep the state in force, on;
* ``q[G]`` float in ``[-1, 1]``: each smart inverter's reactive power as a fraction of what it has
  left at the half-hour's actual PV output, ``sqrt(s^2 - p^2)`` (Eq. 5). The environment turns it
  into kvar with :func:`inverter_kvar`, so Eq. (5) holds for every action.

Actors see the action in *unit form*: ``discrete01[R + C]`` in ``[0, 1]`` (the DDPG actor's
sigmoid heads, regulators first) and ``continuous[G]`` in ``[-1, 1]`` (tanh heads).
:func:`action_from_unit` maps unit form to an action (``tap = round(32 x)``, or
``round(2k x)`` for commands, ``cap = x > 0.5``)
and :func:`action_to_unit` maps back, exactly on the tap grid (for historical actions in
pre-training). For libraries that want one symmetric flat box (Stable-Baselines3 warns on any
other), :func:`action_from_box` and :func:`action_to_box` use ``x[R + C + G]`` in ``[-1, 1]``,
the discrete part read as ``(x + 1) / 2``.

All functions are unbatched, pure and jittable; ``jax.vmap`` them for batches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "ActionSpec",
    "VVOAction",
    "action_from_box",
    "action_from_unit",
    "action_to_box",
    "action_to_unit",
    "cap_commands",
    "clip_action",
    "inverter_kvar",
    "resolve_action",
    "tap_commands",
]


@dataclass(frozen=True)
class ActionSpec:
    """Static sizes of the hybrid action: R regulator groups, C capacitor units, G inverters.

    ``tap_step``: 0, the action sets each regulator's tap position (the paper's action); ``k >
    0``, it commands a move of at most ``k`` positions from the taps in force (what a regulator's
    own controller does), so holding the settings is one action and a policy cannot jump to
    the end of the range in one half-hour. ``cap_commands``: each capacitor's action is off,
    keep or on (0, 1, 2) in place of off or on, so that keeping the states is one action too.
    """

    n_regulators: int
    tap_positions: int = 33
    n_capacitors: int = 0
    n_inverters: int = 0
    tap_step: int = 0
    cap_commands: bool = False

    def __post_init__(self):
        if not 0 <= self.tap_step <= (self.tap_positions - 1) // 2:
            raise ValueError(
                f"ActionSpec: tap_step {self.tap_step} is not in 0..{(self.tap_positions - 1) // 2}"
            )

    @classmethod
    def from_case(cls, case, *, tap_step: int = 0, cap_commands: bool = False) -> ActionSpec:
        """The action sizes of a :class:`~jaxvvo.grid.cases.VVOCase` (its device order is the
        action's order)."""
        return cls(
            n_regulators=len(case.regulators),
            tap_positions=case.taps.positions,
            n_capacitors=len(case.capacitors),
            n_inverters=len(case.pvs),
            tap_step=int(tap_step),
            cap_commands=bool(cap_commands),
        )

    @property
    def tap_choices(self) -> int:
        """Options of one regulator's action: ``tap_positions`` (33), or ``2 k + 1`` commands."""
        return 2 * self.tap_step + 1 if self.tap_step else self.tap_positions

    @property
    def n_discrete(self) -> int:
        """R + C: the devices with sigmoid heads in the DDPG actor."""
        return self.n_regulators + self.n_capacitors

    @property
    def n_devices(self) -> int:
        """R + C + G: the length of the flat box form."""
        return self.n_discrete + self.n_inverters

    @property
    def discrete_sizes(self) -> tuple[int, ...]:
        """Options per discrete device, regulators first: ``(33,) * R + (2,) * C`` (``2 k + 1``
        per regulator with a ``tap_step``)."""
        return (self.tap_choices,) * self.n_regulators + (self.cap_choices,) * self.n_capacitors

    @property
    def cap_choices(self) -> int:
        """Options of one capacitor's action: 2 (off, on), or 3 commands (off, keep, on)."""
        return 3 if self.cap_commands else 2

    @property
    def neutral_tap(self) -> int:
        """The middle position (ratio 1.0 on the default range): 16."""
        return (self.tap_positions - 1) // 2


class VVOAction(NamedTuple):
    """One decision: ``taps[R]`` int32 in 0..32 (tap commands in 0..2k where the spec has a
    ``tap_step``), ``caps[C]`` int32 0/1, ``q[G]`` in [-1, 1]."""

    taps: jax.Array
    caps: jax.Array
    q: jax.Array


def action_from_unit(spec: ActionSpec, discrete01: jax.Array, continuous: jax.Array) -> VVOAction:
    """Actor heads to a :class:`VVOAction`.

    Args:
      discrete01: [R + C] in [0, 1] (clipped), regulators first: ``tap = round(32 x)`` (a
        command ``round(2k x)`` with a ``tap_step``), ``cap = x > 0.5``.
      continuous: [G] inverter fractions, clipped to [-1, 1].
    """
    top = spec.tap_choices - 1
    x = jnp.clip(discrete01, 0.0, 1.0)
    taps = jnp.clip(jnp.round(top * x[: spec.n_regulators]), 0, top).astype(jnp.int32)
    top_c = spec.cap_choices - 1
    caps = jnp.clip(jnp.round(top_c * x[spec.n_regulators :]), 0, top_c).astype(jnp.int32)
    return VVOAction(taps=taps, caps=caps, q=jnp.clip(continuous, -1.0, 1.0))


def action_to_unit(spec: ActionSpec, action: VVOAction) -> tuple[jax.Array, jax.Array]:
    """A :class:`VVOAction` to ``(discrete01[R + C], continuous[G])``, exact on the tap grid:
    ``action_from_unit(spec, *action_to_unit(spec, a)) == a`` for every valid ``a``."""
    q = jnp.asarray(action.q)
    dtype = q.dtype if jnp.issubdtype(q.dtype, jnp.floating) else jnp.float32
    taps = jnp.asarray(action.taps).astype(dtype) / (spec.tap_choices - 1)
    caps = jnp.asarray(action.caps).astype(dtype) / (spec.cap_choices - 1)
    return jnp.concatenate([taps, caps], axis=-1), q.astype(dtype)


def action_from_box(spec: ActionSpec, x: jax.Array) -> VVOAction:
    """A flat ``x[R + C + G]`` in ``[-1, 1]`` (taps, caps, q) to a :class:`VVOAction`."""
    x = jnp.asarray(x)
    if x.shape != (spec.n_devices,):
        raise ValueError(f"flat action has shape {x.shape}, expected ({spec.n_devices},)")
    return action_from_unit(spec, (x[: spec.n_discrete] + 1.0) / 2.0, x[spec.n_discrete :])


def action_to_box(spec: ActionSpec, action: VVOAction) -> jax.Array:
    """A :class:`VVOAction` to the flat ``[-1, 1]`` box form (inverse of :func:`action_from_box`
    on the tap grid)."""
    discrete01, continuous = action_to_unit(spec, action)
    return jnp.concatenate([2.0 * discrete01 - 1.0, continuous], axis=-1)


def clip_action(spec: ActionSpec, action: VVOAction) -> VVOAction:
    """Any action forced into the valid set: taps (or tap commands) rounded and clipped to the
    range, caps to 0/1 (anything positive is on), ``q`` to [-1, 1]."""
    top = spec.tap_choices - 1
    taps = jnp.asarray(action.taps)
    if jnp.issubdtype(taps.dtype, jnp.floating):
        taps = jnp.round(taps)
    caps = jnp.asarray(action.caps)
    if spec.cap_commands:
        caps = jnp.clip(jnp.round(caps), 0, 2)
    else:
        caps = caps > (0.5 if jnp.issubdtype(caps.dtype, jnp.floating) else 0)
    return VVOAction(
        taps=jnp.clip(taps, 0, top).astype(jnp.int32),
        caps=caps.astype(jnp.int32),
        q=jnp.clip(jnp.asarray(action.q), -1.0, 1.0),
    )


def resolve_action(
    spec: ActionSpec, taps_now: jax.Array, action: VVOAction, caps_now: jax.Array | None = None
) -> VVOAction:
    """The settings an action puts in force: :func:`clip_action`, then, with a ``tap_step``
    ``k``, the commands applied to ``taps_now[R]`` (``clip(taps_now + command - k, 0, 32)``),
    and with ``cap_commands`` the capacitor commands to ``caps_now[C]`` (1 keeps it). What the
    environment applies; without either it is :func:`clip_action`."""
    action = clip_action(spec, action)
    if spec.tap_step:
        moved = jnp.asarray(taps_now, jnp.int32) + action.taps - spec.tap_step
        action = action._replace(taps=jnp.clip(moved, 0, spec.tap_positions - 1))
    if spec.cap_commands:
        caps = jnp.where(action.caps == 1, jnp.asarray(caps_now, jnp.int32), action.caps // 2)
        action = action._replace(caps=caps)
    return action


def tap_commands(spec: ActionSpec, taps_now: jax.Array, taps: jax.Array) -> jax.Array:
    """The tap commands that move ``taps_now[..., R]`` toward ``taps[..., R]`` (int32 in
    ``0..2k``; a move longer than ``k`` is cut to ``k``), e.g. to store historical actions in
    command form; the identity on ``taps`` without a ``tap_step``."""
    taps = jnp.asarray(taps, jnp.int32)
    if not spec.tap_step:
        return taps
    k = spec.tap_step
    return jnp.clip(taps - jnp.asarray(taps_now, jnp.int32), -k, k) + k


def cap_commands(spec: ActionSpec, caps_now: jax.Array, caps: jax.Array) -> jax.Array:
    """The capacitor commands that put ``caps[..., C]`` in force from ``caps_now`` (1 where
    they are equal, else 0 or 2); the identity on ``caps`` without ``cap_commands``."""
    caps = jnp.asarray(caps, jnp.int32)
    if not spec.cap_commands:
        return caps
    return jnp.where(caps == jnp.asarray(caps_now, jnp.int32), 1, 2 * caps)


def inverter_kvar(q: jax.Array, pv_kw: jax.Array, kva_rated: jax.Array) -> jax.Array:
    """Inverter reactive power (kvar, > 0 injects) from the action's fractions (Eq. 5).

    ``kvar = clip(q, -1, 1) * sqrt(max(s^2 - p^2, 0))`` with ``s`` the inverter rating and ``p``
    the half-hour's actual PV output, so ``|kvar| <= sqrt(s^2 - p^2)`` always holds (and the
    inverter has no Q left when ``p >= s``).

    Args:
      q: [G] fractions; pv_kw: [G] actual PV output (kW); kva_rated: [G] ratings (kVA).
    """
    headroom = jnp.sqrt(jnp.maximum(kva_rated**2 - pv_kw**2, 0.0))
    return jnp.clip(q, -1.0, 1.0) * headroom
