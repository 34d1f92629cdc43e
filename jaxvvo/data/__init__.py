"""Load and PV profiles, their EnbPI forecasts and intervals, and the case series built from
them (:class:`CaseSeries`, :func:`build_case_series`; :func:`user_profiles` for the user's
own files; :func:`synthetic_series` for tests)."""

from jaxvvo.data.build import (
    DEFAULT_LOAD_SCALE,
    DEFAULT_MIX,
    TRAIN_FORECASTS,
    assign_classes,
    assign_profiles,
    assign_pv,
    build_case_series,
    build_series,
    case_loads,
    default_cache_dir,
    series_intervals,
    total_load_intervals,
)
from jaxvvo.data.case_series import CaseSeries, Split
from jaxvvo.data.cleaning import clean_frame
from jaxvvo.data.construction import (
    DEFAULT_LOADS,
    DIVERSITY_SOURCES,
    LOAD_CONSTRUCTIONS,
    LOAD_NORMALIZATIONS,
    LOAD_PRESETS,
    LoadConstruction,
    aggregate_profiles,
    coincident_factor,
    customer_counts,
    load_construction,
)
from jaxvvo.data.profiles import DataError, Profiles, resample_mean
from jaxvvo.data.readers import is_lcl, read_csv, read_lcl, read_table
from jaxvvo.data.simbench import DEFAULT_GRID, profile_kind, read_simbench, simbench_grids
from jaxvvo.data.synthetic import synthetic_series
from jaxvvo.data.user import to_half_hours, user_profiles

__all__ = [
    "DEFAULT_GRID",
    "DEFAULT_LOADS",
    "DEFAULT_LOAD_SCALE",
    "DEFAULT_MIX",
    "DIVERSITY_SOURCES",
    "LOAD_CONSTRUCTIONS",
    "LOAD_NORMALIZATIONS",
    "LOAD_PRESETS",
    "TRAIN_FORECASTS",
    "CaseSeries",
    "DataError",
    "LoadConstruction",
    "Profiles",
    "Split",
    "aggregate_profiles",
    "assign_classes",
    "assign_profiles",
    "assign_pv",
    "build_case_series",
    "build_series",
    "case_loads",
    "clean_frame",
    "coincident_factor",
    "customer_counts",
    "default_cache_dir",
    "is_lcl",
    "load_construction",
    "profile_kind",
    "read_csv",
    "read_lcl",
    "read_simbench",
    "read_table",
    "resample_mean",
    "series_intervals",
    "simbench_grids",
    "synthetic_series",
    "to_half_hours",
    "total_load_intervals",
    "user_profiles",
]
