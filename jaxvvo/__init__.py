"""jaxvvo: robust deep reinforcement learning for Volt-VAR optimisation, in JAX."""

from jaxvvo.cases import (
    CASES,
    CapacitorUnit,
    FeederCounts,
    PVUnit,
    RegulatorGroup,
    TapRange,
    VVOCase,
    get_case,
)
from jaxvvo.feeders import Feeder, FeederNotFoundError, resolve_feeder

__version__ = "0.1.0"

__all__ = [
    "CASES",
    "CapacitorUnit",
    "Feeder",
    "FeederCounts",
    "FeederNotFoundError",
    "PVUnit",
    "RegulatorGroup",
    "TapRange",
    "VVOCase",
    "__version__",
    "get_case",
    "resolve_feeder",
]
