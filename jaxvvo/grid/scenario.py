"""One operating point of a VVO case: the input of both power flows (OpenDSS and the surrogate).

A plain named tuple of arrays, with no OpenDSS behind it, so that the pure JAX environment can
build one inside ``jit`` and the OpenDSS backend can solve the same thing.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Scenario"]


class Scenario(NamedTuple):
    """One operating point of a case. Leading batch dimensions are allowed for the surrogate;
    :class:`OpenDSSCase` takes one scenario at a time.

    Attributes:
      load_kw, load_kvar: [L] per load element, in :attr:`OpenDSSCase.loads` order (kW, kvar).
      pv_kw, pv_kvar: [G] per PV unit, in the case's order (kW, kvar; kvar > 0 injects).
      taps: [R] int tap position per regulator group, ``0..positions-1``.
      caps: [C] capacitor unit states, 1 on, 0 off.
    """

    load_kw: np.ndarray
    load_kvar: np.ndarray
    pv_kw: np.ndarray
    pv_kvar: np.ndarray
    taps: np.ndarray
    caps: np.ndarray
