"""The hybrid VVO action, as the environment defines it (:mod:`jaxvvo.env.spaces`).

The agents speak the environment's action types: ``ActionSpec`` (static sizes),
``VVOAction(taps[R] int32, caps[C] int32, q[G] in [-1, 1])`` and the unit-form maps
``action_from_unit(spec, discrete01[R + C], continuous[G])`` (sigmoid and tanh heads to an
action: ``tap = round(32 x)``, ``cap = x > 0.5``) and ``action_to_unit`` (back, exact on the tap
grid); ``resolve_action(spec, taps_now, action)``, the settings an action puts in force where
the actions are tap commands (``spec.tap_step > 0``). They are re-exported here so that
``agents`` reads as one package.
"""

from jaxvvo.env.spaces import (
    ActionSpec,
    VVOAction,
    action_from_unit,
    action_to_unit,
    resolve_action,
)

__all__ = ["ActionSpec", "VVOAction", "action_from_unit", "action_to_unit", "resolve_action"]
