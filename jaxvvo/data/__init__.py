"""Load and PV profiles and the scenario builder (issue 6)."""

from jaxvvo.data.profiles import DataError, Profiles, clean_frame, resample_mean
from jaxvvo.data.simbench import DEFAULT_GRID, read_simbench, simbench_grids

__all__ = [
    "DEFAULT_GRID",
    "DataError",
    "Profiles",
    "clean_frame",
    "read_simbench",
    "resample_mean",
    "simbench_grids",
]
