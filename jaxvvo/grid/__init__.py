"""The grid: feeders, the VVO cases, the OpenDSS reference backend and the surrogate's adapters.

- :mod:`.feeders`: where a feeder's ``.dss`` files are (``JAXVVO_FEEDERS``, the built-in table).
- :mod:`.ieee13`: the built-in IEEE 13-node feeder, as a table of its published figures.
- :mod:`.cases`: the paper's VVO cases as data (regulator groups, capacitors, PV units).
- :mod:`.scenario`: :class:`Scenario`, one operating point (the input of both power flows).
- :mod:`.opendss`: :class:`OpenDSSCase`, a case compiled in its own OpenDSS context.
- :mod:`.surrogate`: a compiled case and its scenarios as :mod:`powerflow` arrays.
- :mod:`.crosscheck`: the surrogate against OpenDSS on random scenarios.
"""

from jaxvvo.grid.cases import (
    CASES,
    CapacitorUnit,
    FeederCounts,
    PVUnit,
    RegulatorGroup,
    TapRange,
    VVOCase,
    get_case,
)
from jaxvvo.grid.feeders import FEEDERS_ENV, Feeder, FeederNotFoundError, resolve_feeder
from jaxvvo.grid.scenario import Scenario

#: Names whose modules load OpenDSS or JAX, imported on first use (PEP 562) so that
#: ``import jaxvvo`` and ``jaxvvo --help`` load neither.
_LAZY = {
    "ControlledResult": "jaxvvo.grid.opendss",
    "FeederCompileError": "jaxvvo.grid.opendss",
    "OpenDSSCase": "jaxvvo.grid.opendss",
    "OpenDSSResult": "jaxvvo.grid.opendss",
    "list_devices": "jaxvvo.grid.opendss",
    "powerflow_inputs": "jaxvvo.grid.surrogate",
    "powerflow_network": "jaxvvo.grid.surrogate",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'jaxvvo.grid' has no attribute {name!r}")


__all__ = [
    "CASES",
    "FEEDERS_ENV",
    "CapacitorUnit",
    "ControlledResult",
    "Feeder",
    "FeederCompileError",
    "FeederCounts",
    "FeederNotFoundError",
    "OpenDSSCase",
    "OpenDSSResult",
    "PVUnit",
    "RegulatorGroup",
    "Scenario",
    "TapRange",
    "VVOCase",
    "get_case",
    "list_devices",
    "powerflow_inputs",
    "powerflow_network",
    "resolve_feeder",
]
