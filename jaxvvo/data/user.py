"""The user's own load and PV series as the :class:`~jaxvvo.data.profiles.Profiles` a case
series is built from (:func:`user_profiles`).

* **Loads** (``load_path``): a plain CSV (:func:`jaxvvo.data.readers.read_csv`: a timestamp
  column, found by name or given as ``time_column``, and one column per customer or load
  series, kind ``load``) or a London smart-meter file (:func:`jaxvvo.data.readers.read_lcl`,
  detected by :func:`~jaxvvo.data.readers.is_lcl`: one column per household, kind
  ``household``). Values in any unit: the scenario builder normalises each series (to mean 1
  or peak 1, :func:`jaxvvo.data.build_series`) and scales it by its load's snapshot.
* **PV** (``pv_path``): a plain CSV, one column per PV series, each divided by its maximum
  (per unit of the series' peak, used as per unit of installed capacity). Without it, the PV
  series are SimBench's ``PV1..PV8`` (:func:`jaxvvo.data.read_simbench`) placed on the loads'
  time axis by UTC time of year (the half-hour's offset from 1 January 00:00 UTC of its year,
  modulo SimBench's 366 days).
* **Step.** Every series is brought to 30 minutes (:func:`to_half_hours`): a finer one is
  averaged (:func:`~jaxvvo.data.profiles.resample_mean`), a coarser one whose step is a multiple
  of 30 minutes holds each sample over its half-hours (the mean power of the interval).
* **Period.** Loads and user PV keep the period both cover.

Bad data raises :class:`~jaxvvo.data.profiles.DataError` naming the file, column and line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from jaxvvo.data.profiles import DataError, Profiles, resample_mean
from jaxvvo.data.readers import is_lcl, read_csv, read_lcl
from jaxvvo.data.simbench import PV, read_simbench

__all__ = ["to_half_hours", "user_profiles"]

_HALF_HOUR = np.timedelta64(30, "m").astype("timedelta64[ns]")


def to_half_hours(profiles: Profiles) -> Profiles:
    """``profiles`` at a 30-minute step (see the module docstring)."""
    step = profiles.step.astype("timedelta64[ns]")
    if profiles.time.shape[0] < 2:
        raise DataError(f"{profiles.source}: fewer than two samples")
    if step <= _HALF_HOUR:
        return resample_mean(profiles, "30min")
    if step % _HALF_HOUR != np.timedelta64(0):
        raise DataError(
            f"{profiles.source}: a {pd.Timedelta(step)} step is not a multiple of 30 min"
        )
    per = int(step // _HALF_HOUR)
    n = profiles.time.shape[0] * per
    return Profiles(
        time=profiles.time[0] + np.arange(n) * _HALF_HOUR,
        values=np.repeat(profiles.values, per, axis=0),
        names=profiles.names,
        kinds=profiles.kinds,
        source=profiles.source,
        repairs=profiles.repairs,
    )


def _per_unit_of_max(profiles: Profiles) -> Profiles:
    peak = profiles.values.max(axis=0)
    for name, m in zip(profiles.names, peak, strict=True):
        if not m > 0:
            raise DataError(f"{profiles.source}: PV column {name!r} has maximum {m:g}, not > 0")
    return Profiles(
        time=profiles.time,
        values=profiles.values / peak,
        names=profiles.names,
        kinds=profiles.kinds,
        source=profiles.source,
        repairs=profiles.repairs,
    )


def _simbench_pv_on(time: np.ndarray) -> Profiles:
    sb = read_simbench(names=list(PV))
    year0 = np.datetime64("2016-01-01T00:00", "ns")
    # SimBench's rows are German local time: its UTC axis starts an hour before 2016 begins
    k0 = int(np.searchsorted(sb.time, year0))
    values = np.roll(sb.values, -k0, axis=0)
    years = time.astype("datetime64[Y]").astype("datetime64[ns]")
    rows = ((time - years) // _HALF_HOUR).astype(np.int64) % values.shape[0]
    return Profiles(
        time=time,
        values=values[rows],
        names=sb.names,
        kinds=sb.kinds,
        source=f"{sb.source} (by UTC time of year)",
    )


def _common(a: Profiles, b: Profiles) -> tuple[Profiles, Profiles]:
    t0, t1 = max(a.time[0], b.time[0]), min(a.time[-1], b.time[-1])
    if t1 <= t0:
        raise DataError(
            f"{a.source} ({a.time[0]}..{a.time[-1]}) and {b.source} "
            f"({b.time[0]}..{b.time[-1]}) share no period"
        )

    def cut(p: Profiles) -> Profiles:
        i, j = np.searchsorted(p.time, t0), np.searchsorted(p.time, t1) + 1
        return Profiles(p.time[i:j], p.values[i:j], p.names, p.kinds, p.source, p.repairs)

    return cut(a), cut(b)


def user_profiles(
    load_path: str | Path, pv_path: str | Path | None = None, *, time_column: str | None = None
) -> Profiles:
    """Loads from ``load_path`` and PV from ``pv_path`` (default SimBench's), 30 minutes.

    Args:
      load_path: plain CSV or LCL file of load series (see the module docstring).
      pv_path: plain CSV of PV series; ``None`` takes SimBench's PV profiles.
      time_column: the timestamp column of the plain CSV files (default: found by name).

    Returns:
      :class:`Profiles` ``[T, K_load + K_pv]``: the load columns (kind ``load``, or
      ``household`` for LCL) in their unit, then the PV columns (kind ``pv``) per unit.
    """
    if is_lcl(load_path):
        loads = read_lcl(load_path)
    else:
        loads = read_csv(load_path, time_column=time_column, kinds="load")
    loads = to_half_hours(loads)
    if pv_path is None:
        pv = _simbench_pv_on(loads.time)
    else:
        if is_lcl(pv_path):
            raise DataError(f"{pv_path}: a smart-meter (LCL) file is not a PV series")
        pv = _per_unit_of_max(to_half_hours(read_csv(pv_path, time_column=time_column, kinds="pv")))
        loads, pv = _common(loads, pv)
    clash = sorted(set(loads.names) & set(pv.names))
    if clash:
        raise DataError(f"{loads.source} and {pv.source} both have column(s) {clash}")
    return Profiles(
        time=loads.time,
        values=np.concatenate([loads.values, pv.values], axis=1),
        names=loads.names + pv.names,
        kinds=loads.kinds + pv.kinds,
        source=f"{loads.source} + {pv.source}",
        repairs=loads.repairs + pv.repairs,
    )
