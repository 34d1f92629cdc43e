"""The hybrid VVO action and its unit-interval form, as fixed in DESIGN.md.

Temporary home: these four names belong to :mod:`jaxvvo.env` (issue 4) and move there when the
environment lands; the agents then import them from ``jaxvvo.env`` and this module re-exports
them. Until then they are kept exactly to the contract:

- ``ActionSpec(n_regulators=R, tap_positions=33, n_capacitors=C, n_inverters=G)``, static.
- ``VVOAction(taps[R] int32 in 0..32, caps[C] int32 in {0, 1}, q[G] float in [-1, 1])``; ``q`` is
  the fraction of each inverter's available reactive capability ``sqrt(s^2 - p^2)``.
- ``action_from_unit(spec, discrete01[R + C], continuous[G])``: sigmoid heads to taps
  (``round(32 x)``) and capacitors (``x > 0.5``), tanh heads to ``q`` (clipped to [-1, 1]).
- ``action_to_unit(spec, action) -> (discrete01[R + C], continuous[G])``: the inverse on the grid
  (``tap / 32``, ``cap`` as 0.0/1.0, ``q``), used to feed historical actions to the critics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["ActionSpec", "VVOAction", "action_from_unit", "action_to_unit"]


@dataclass(frozen=True)
class ActionSpec:
    """Static sizes of the hybrid action: R regulator groups, C capacitors, G inverters."""

    n_regulators: int
    tap_positions: int = 33
    n_capacitors: int = 0
    n_inverters: int = 0

    @property
    def n_discrete(self) -> int:
        """R + C: the devices with sigmoid heads in the DDPG actor."""
        return self.n_regulators + self.n_capacitors

    @property
    def n_devices(self) -> int:
        """R + C + G."""
        return self.n_discrete + self.n_inverters

    @property
    def discrete_sizes(self) -> tuple[int, ...]:
        """Options per discrete device, regulators first: ``(33,) * R + (2,) * C``."""
        return (self.tap_positions,) * self.n_regulators + (2,) * self.n_capacitors


class VVOAction(NamedTuple):
    """One decision: ``taps[R]`` int32 in 0..32, ``caps[C]`` int32 0/1, ``q[G]`` in [-1, 1]."""

    taps: jax.Array
    caps: jax.Array
    q: jax.Array


def action_from_unit(spec: ActionSpec, discrete01: jax.Array, continuous: jax.Array) -> VVOAction:
    """Actor heads to a :class:`VVOAction`: ``discrete01[R + C]`` in [0, 1], ``continuous[G]``."""
    top = spec.tap_positions - 1
    x = jnp.clip(discrete01, 0.0, 1.0)
    taps = jnp.clip(jnp.round(top * x[: spec.n_regulators]), 0, top).astype(jnp.int32)
    caps = (x[spec.n_regulators :] > 0.5).astype(jnp.int32)
    return VVOAction(taps=taps, caps=caps, q=jnp.clip(continuous, -1.0, 1.0))


def action_to_unit(spec: ActionSpec, action: VVOAction) -> tuple[jax.Array, jax.Array]:
    """A :class:`VVOAction` to ``(discrete01[R + C], continuous[G])``, exact on the tap grid."""
    q = jnp.asarray(action.q)
    dtype = q.dtype if jnp.issubdtype(q.dtype, jnp.floating) else jnp.float32
    taps = jnp.asarray(action.taps).astype(dtype) / (spec.tap_positions - 1)
    caps = jnp.asarray(action.caps).astype(dtype)
    return jnp.concatenate([taps, caps], axis=-1), q.astype(dtype)
