"""SimBench 2016 load and generation profiles, read as CSV from the installed ``simbench``.

The ``simbench`` package (pandapower's benchmark grids, BSD licence) ships the profiles of its
complete-data grids as ``;``-separated CSV files: ``LoadProfile.csv`` (active and reactive
power per standard load profile, per unit of each profile's yearly peak: households ``H0-*``,
commercial ``G*``, agricultural ``L*``, heat pumps, EV charging, and grid-level aggregates) and
``RESProfile.csv`` (per unit of installed capacity: PV ``PV1..PV8``, wind, biomass, hydro). The
files are found through ``importlib.util.find_spec("simbench")`` without importing the package
(its import pulls in pandapower), so only its files are used.

Three complete-data grids exist, ``1-complete_data-mixed-all-{0,1,2}-sw`` (SimBench's scenarios
0 = today, 1 = 2024, 2 = 2034). Their standard profiles (``H0-*``, ``G*``, ``L*``, ``PV*``) are
identical; only the grid aggregates (``lv_*``, ``mv_*``, ``hv_*``) differ. :data:`DEFAULT_GRID`
is scenario 0, today's grid.

Time: the ``time`` column is German local time, ``dd.mm.yyyy HH:MM``, with daylight saving: on
27 March 2016 02:00-02:45 is missing and on 30 October 02:00-02:45 appears twice. The rows are
366 x 96 consecutive quarter-hours, so each label is placed in Europe/Berlin with the repeat
resolved from the row order (``ambiguous="infer"``), converted to UTC, and checked to be
strictly regular before consecutive pairs are averaged into half-hours (labels are interval
starts: the 00:00 half-hour is the mean of the 00:00 and 00:15 quarter-hours).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd

from jaxvvo.data.profiles import DataError, Profiles, resample_mean

__all__ = [
    "AGRICULTURAL",
    "COMMERCIAL",
    "DEFAULT_GRID",
    "HOUSEHOLD",
    "PV",
    "profile_kind",
    "read_simbench",
    "simbench_grids",
]

DEFAULT_GRID = "1-complete_data-mixed-all-0-sw"

#: Measured single-customer profiles of each class (SimBench's ``-A/-B/-C/-G/-L`` variants;
#: the smooth ``-H``/``-M`` variants are standardised aggregates and are left out of the pools).
HOUSEHOLD = ("H0-A", "H0-B", "H0-C", "H0-G", "H0-L")
COMMERCIAL = ("G0-A", "G1-A", "G1-B", "G1-C", "G2-A", "G3-A", "G4-A", "G4-B", "G5-A", "G6-A")
AGRICULTURAL = ("L0-A", "L1-A", "L2-A")
PV = tuple(f"PV{k}" for k in range(1, 9))

_TIME_FORMAT = "%d.%m.%Y %H:%M"
_TZ = "Europe/Berlin"


def _package_dir() -> Path:
    spec = importlib.util.find_spec("simbench")
    if spec is None or not spec.submodule_search_locations:
        raise DataError(
            "the simbench package is not installed (pip install simbench); it ships the default "
            "load and PV profiles"
        )
    return Path(next(iter(spec.submodule_search_locations)))


def simbench_grids() -> tuple[str, ...]:
    """Names of the installed SimBench grids that carry both profile files."""
    root = _package_dir() / "networks"
    return tuple(
        sorted(
            p.name
            for p in root.iterdir()
            if (p / "LoadProfile.csv").is_file() and (p / "RESProfile.csv").is_file()
        )
    )


def profile_kind(name: str) -> str:
    """Kind of a SimBench profile name: ``household``, ``commercial``, ``agricultural`` (the
    measured customer profiles of :data:`HOUSEHOLD`, :data:`COMMERCIAL`, :data:`AGRICULTURAL`),
    ``standard`` (their smooth ``-H``/``-M`` variants), ``pv``, ``aggregate`` (grid-level
    load sums ``lv_*``, ``mv_*``, ``hv_*``), ``generation`` (their generation sums, ``*_res``),
    else ``other`` (heat pumps, EV charging, wind, ...)."""
    if name in HOUSEHOLD:
        return "household"
    if name in COMMERCIAL:
        return "commercial"
    if name in AGRICULTURAL:
        return "agricultural"
    if name[:1] in "HGL" and name[1:2].isdigit() and name[-2:] in ("-H", "-M"):
        return "standard"
    if name.startswith("PV"):
        return "pv"
    if name.split("_")[0] in ("lv", "mv", "hv"):
        return "generation" if name.endswith("_res") else "aggregate"
    return "other"


def _read(path: Path, names: list[str] | None) -> tuple[pd.DataFrame, np.ndarray]:
    header = pd.read_csv(path, sep=";", nrows=0).columns
    if "time" not in header:
        raise DataError(f"{path}: no 'time' column")
    use = ["time", *(c for c in header if c != "time" and (names is None or c in names))]
    frame = pd.read_csv(path, sep=";", usecols=use)
    local = pd.to_datetime(frame["time"], format=_TIME_FORMAT, errors="coerce")
    if local.isna().any():
        i = int(np.flatnonzero(local.isna().to_numpy())[0])
        raise DataError(f"{path}, line {i + 2}: cannot parse time {frame['time'].iloc[i]!r}")
    try:
        utc = pd.DatetimeIndex(local).tz_localize(_TZ, ambiguous="infer", nonexistent="raise")
    except Exception as err:
        raise DataError(f"{path}: local times do not follow {_TZ} daylight saving: {err}") from err
    utc = utc.tz_convert("UTC").tz_localize(None).to_numpy(dtype="datetime64[ns]")
    d = np.diff(utc)
    if d.size == 0 or (d != d[0]).any():
        i = int(np.flatnonzero(d != d[0])[0]) + 1 if d.size else 0
        raise DataError(f"{path}, line {i + 2}: time steps are not regular in UTC")
    values = frame.drop(columns="time")
    bad = values.isna().to_numpy()
    if bad.any():
        i, j = (int(a[0]) for a in np.nonzero(bad))
        raise DataError(f"{path}, column {values.columns[j]!r}, line {i + 2}: missing value")
    return values, utc


def read_simbench(
    grid: str = DEFAULT_GRID,
    *,
    names: list[str] | None = None,
    step: str | None = "30min",
) -> Profiles:
    """SimBench's active-power load profiles and RES profiles of one grid.

    Load columns ``<profile>_pload`` become ``<profile>``; RES columns keep their names, except
    the grid generation aggregates (``lv_*``, ``mv_*``, ``hv_*``, named like the load
    aggregates), which become ``<name>_res``. Kinds from :func:`profile_kind`. Values: per
    unit of the profile's peak (loads) or of installed capacity (RES).

    Args:
      grid: a name from :func:`simbench_grids`.
      names: keep only these profiles (e.g. ``["H0-A", "PV3"]``); default all.
      step: average into this step (default 30 minutes); ``None`` keeps 15 minutes.
    """
    folder = _package_dir() / "networks" / grid
    if not folder.is_dir():
        raise DataError(f"no SimBench grid {grid!r}; installed: {', '.join(simbench_grids())}")
    load_cols = None if names is None else [f"{n}_pload" for n in names]
    loads, t_load = _read(folder / "LoadProfile.csv", load_cols)
    loads = loads[[c for c in loads.columns if c.endswith("_pload")]]
    loads.columns = [c[: -len("_pload")] for c in loads.columns]
    # RESProfile.csv names its grid aggregates like the load aggregates (``mv_urban`` ...);
    # they become ``<name>_res`` so they cannot shadow them.
    res_names = (
        None if names is None else [n[: -len("_res")] if n.endswith("_res") else n for n in names]
    )
    res, t_res = _read(folder / "RESProfile.csv", res_names)
    res.columns = [f"{c}_res" if c.split("_")[0] in ("lv", "mv", "hv") else c for c in res.columns]
    if not np.array_equal(t_load, t_res):
        raise DataError(f"{folder}: LoadProfile.csv and RESProfile.csv have different times")
    frame = pd.concat([loads, res], axis=1)
    if names is not None:
        missing = [n for n in names if n not in frame.columns]
        if missing:
            raise DataError(f"{folder}: no SimBench profile(s) {missing}")
        frame = frame[list(names)]
    cols = [str(c) for c in frame.columns]
    out = Profiles(
        time=t_load,
        values=frame.to_numpy(dtype=float),
        names=tuple(cols),
        kinds=tuple(profile_kind(c) for c in cols),
        source=str(folder),
    )
    return out if step is None else resample_mean(out, step)
