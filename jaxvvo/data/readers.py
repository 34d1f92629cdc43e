"""Readers for user data: a plain CSV of timestamps and series, and the London smart-meter
(Low Carbon London, LCL) half-hourly layout the paper used.

* **Plain CSV** (:func:`read_csv`): one timestamp column and one column per series; the
  separator (``,``, ``;``, tab) is sniffed from the header line; the time column defaults to
  the first column named like ``time``/``timestamp``/``datetime``/``date``, else the first
  column.
* **LCL** (:func:`read_lcl`): long format, one row per household and half-hour, header
  ``LCLid, stdorToU, DateTime, KWH/hh (per half hour)`` (the last name is matched by its
  ``KWH/hh`` prefix, the released files carry a trailing space); ``Null`` marks a missing
  reading. Each household becomes a column of kind ``household`` in kW (kWh per half-hour
  times 2), checked on its own (file lines in messages are the household's rows); the table
  spans the period every selected household covers (households joined and left the trial at
  different dates).

Both check the data as :func:`jaxvvo.data.cleaning.clean_frame` documents: bad data raises
:class:`~jaxvvo.data.profiles.DataError` naming file, column and line, or, with
``repair=True``, is repaired and logged.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from jaxvvo.data.cleaning import clean_frame
from jaxvvo.data.profiles import DataError, Profiles, resample_mean

__all__ = ["is_lcl", "read_csv", "read_lcl", "read_table"]

_TIME_NAMES = ("time", "timestamp", "datetime", "date", "date_time", "time_utc", "utc")


def _header(path: Path) -> tuple[str, list[str]]:
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    with path.open(newline="", encoding="utf-8-sig") as f:
        line = f.readline()
    if not line.strip():
        raise DataError(f"{path}: empty file (no header line)")
    counts = {sep: line.count(sep) for sep in (",", ";", "\t")}
    sep = max(counts, key=counts.get)
    if counts[sep] == 0:
        raise DataError(f"{path}: header has a single column; need a time column and a series")
    names = next(csv.reader([line], delimiter=sep))
    return sep, [n.strip() for n in names]


def is_lcl(path: str | Path) -> bool:
    """Whether a CSV file has the LCL smart-meter header."""
    _, names = _header(Path(path))
    return "LCLid" in names and "DateTime" in names and any(n.startswith("KWH/hh") for n in names)


def read_csv(
    path: str | Path,
    *,
    time_column: str | None = None,
    columns: Sequence[str] | None = None,
    kinds: Mapping[str, str] | str = "load",
    tz: str | None = None,
    time_format: str | None = None,
    repair: bool = False,
    max_gap: int = 4,
    step: str | None = None,
) -> Profiles:
    """A plain CSV of timestamps and series.

    Args:
      path: the file.
      time_column: the timestamp column (default: guessed, see the module docstring).
      columns: series to read (default: every other column).
      kinds: kind of every column, or a mapping column -> kind (``load`` and ``pv`` values
        must be >= 0).
      tz: time zone of naive timestamps (default: taken as UTC).
      time_format: ``strftime`` format of the timestamps (default: inferred).
      repair: repair bad data (logged) instead of raising.
      max_gap: longest run of missing steps ``repair`` interpolates.
      step: average into this step (e.g. ``"30min"``); default keeps the file's step.
    """
    path = Path(path)
    sep, names = _header(path)
    if time_column is None:
        lowered = [n.lower() for n in names]
        time_column = next((names[lowered.index(t)] for t in _TIME_NAMES if t in lowered), names[0])
    if time_column not in names:
        raise DataError(f"{path}: no time column {time_column!r}; columns are {names}")
    if columns is None:
        columns = [n for n in names if n != time_column]
    columns = list(columns)
    for c in columns:
        if c not in names:
            raise DataError(f"{path}: no column {c!r}; columns are {names}")
    try:
        frame = pd.read_csv(
            path,
            sep=sep,
            usecols=[time_column, *columns],
            dtype=str,
            keep_default_na=False,
            skipinitialspace=True,
            encoding="utf-8-sig",
        )
    except (pd.errors.ParserError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: cannot read as CSV: {err}") from err
    frame.columns = [c.strip() for c in frame.columns]
    out = clean_frame(
        frame,
        time_column=time_column,
        columns=columns,
        kinds=kinds,
        source=str(path),
        tz=tz,
        time_format=time_format,
        repair=repair,
        max_gap=max_gap,
    )
    return out if step is None else resample_mean(out, step)


def read_lcl(
    path: str | Path,
    *,
    households: Sequence[str] | None = None,
    tariff: str | None = None,
    tz: str | None = None,
    repair: bool = False,
    max_gap: int = 4,
    chunksize: int = 1_000_000,
) -> Profiles:
    """Households of a London smart-meter (LCL) file, in kW at 30 minutes.

    Args:
      path: an LCL CSV file (one of the released blocks, or the full file).
      households: ``LCLid`` values to keep (default: all in the file).
      tariff: keep only ``Std`` or ``ToU`` households (the ``stdorToU`` column).
      tz: time zone of the naive ``DateTime`` values (default: taken as UTC).
      repair, max_gap: see :func:`jaxvvo.data.cleaning.clean_frame`.
      chunksize: rows read at a time (the full file has 167 million rows).
    """
    path = Path(path)
    sep, names = _header(path)
    value_col = next((n for n in names if n.startswith("KWH/hh")), None)
    for need, have in (
        ("LCLid", "LCLid" in names),
        ("DateTime", "DateTime" in names),
        ("KWH/hh (per half hour)", value_col is not None),
    ):
        if not have:
            raise DataError(f"{path}: not an LCL file, no column {need!r}; columns are {names}")
    use = ["LCLid", "DateTime", value_col] + (["stdorToU"] if "stdorToU" in names else [])
    keep = None if households is None else set(households)
    parts, start_line = [], 2
    reader = pd.read_csv(
        path,
        sep=sep,
        dtype=str,
        keep_default_na=False,
        chunksize=chunksize,
        skipinitialspace=True,
        encoding="utf-8-sig",
    )
    for chunk in reader:
        chunk.columns = [c.strip() for c in chunk.columns]
        chunk = chunk[[c.strip() for c in use]]
        chunk.insert(0, "_line", np.arange(start_line, start_line + len(chunk)))
        start_line += len(chunk)
        mask = np.ones(len(chunk), bool)
        if keep is not None:
            mask &= chunk["LCLid"].isin(keep).to_numpy()
        if tariff is not None:
            if "stdorToU" not in chunk.columns:
                raise DataError(f"{path}: no stdorToU column to select tariff {tariff!r}")
            mask &= (chunk["stdorToU"].str.strip() == tariff).to_numpy()
        parts.append(chunk[mask])
    data = pd.concat(parts) if parts else pd.DataFrame(columns=["_line", *use])
    ids = list(dict.fromkeys(data["LCLid"]))
    if keep is not None:
        missing = [h for h in households if h not in set(ids)]
        if missing:
            raise DataError(f"{path}: no rows for household(s) {missing[:10]}")
    if not ids:
        raise DataError(
            f"{path}: no household rows" + (f" with tariff {tariff!r}" if tariff else "")
        )
    tables = []
    for hid in ids:
        rows = data[data["LCLid"] == hid]
        p = clean_frame(
            rows.rename(columns={value_col.strip(): hid}),
            time_column="DateTime",
            columns=[hid],
            kinds="household",
            source=f"{path} (LCLid {hid})",
            lines=rows["_line"].to_numpy(),
            tz=tz,
            time_format="ISO8601",
            repair=repair,
            max_gap=max_gap,
        )
        if p.step != np.timedelta64(30, "m"):
            raise DataError(
                f"{path}: household {hid} has a {pd.Timedelta(p.step)} step, not 30 min"
            )
        tables.append(p)
    t0 = max(p.time[0] for p in tables)
    t1 = min(p.time[-1] for p in tables)
    if t1 <= t0:
        raise DataError(f"{path}: the selected households share no common period")
    grid = np.arange(t0, t1 + np.timedelta64(30, "m"), np.timedelta64(30, "m"))
    values = np.stack(
        [
            2.0 * p.values[np.searchsorted(p.time, t0) : np.searchsorted(p.time, t1) + 1, 0]
            for p in tables
        ],
        axis=1,
    )
    return Profiles(
        time=grid.astype("datetime64[ns]"),
        values=values,
        names=tuple(ids),
        kinds=("household",) * len(ids),
        source=str(path),
        repairs=tuple(r for p in tables for r in p.repairs),
    )


def read_table(path: str | Path, **kwargs) -> Profiles:
    """:func:`read_lcl` for LCL files, else :func:`read_csv` (keyword arguments passed on;
    those the chosen reader does not take are errors)."""
    if is_lcl(path):
        return read_lcl(path, **kwargs)
    return read_csv(path, **kwargs)
