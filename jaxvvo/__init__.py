"""jaxvvo: robust deep reinforcement learning for Volt-VAR optimisation, in JAX.

The domain, one subpackage a layer, each importing only those before it:

- :mod:`jaxvvo.grid`: feeders, the VVO cases, the OpenDSS backend, the surrogate's adapters;
- :mod:`jaxvvo.data`: load and PV profiles, forecasts and EnbPI intervals (the case series);
- :mod:`jaxvvo.env`: the VVO environment, its OpenDSS twin, the historical dataset;
- :mod:`jaxvvo.metrics`: the paper's metrics (loss, VVR Eq. 22, voltage extremes);
- :mod:`jaxvvo.micp`: the MICP (DistFlow) baseline.

Below them lie the libraries :mod:`powerflow` and :mod:`conformal`; above them :mod:`agents`
and the command line, :mod:`jaxvvo.cli`, which this package does not import.
"""

from jaxvvo.grid import (
    CASES,
    CapacitorUnit,
    Feeder,
    FeederCounts,
    FeederNotFoundError,
    PVUnit,
    RegulatorGroup,
    TapRange,
    VVOCase,
    get_case,
    resolve_feeder,
)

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
