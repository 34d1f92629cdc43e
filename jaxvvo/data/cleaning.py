"""From parsed text to :class:`~jaxvvo.data.Profiles`: :func:`clean_frame`, where bad data is
caught.

Every problem names the file, the column and the file line (1-based, the header is line 1):

* unparseable timestamps or values, missing values (NaN / empty / ``Null``),
* timestamps that repeat or go backwards, gaps (missing rows) and irregular steps,
* negative values in ``load`` or ``pv`` kinds.

With ``repair=False`` (the default) the first problem raises :class:`~jaxvvo.data.DataError`.
With ``repair=True`` each problem class is fixed in a documented way and logged (logger
``jaxvvo.data``, level WARNING) and listed in ``Profiles.repairs``: repeated timestamps are
averaged, rows are sorted by time, rows with an unparseable timestamp are dropped, missing or
unparseable values and gaps of up to ``max_gap`` steps are linearly interpolated in time
(nearest value at the ends), negative loads and PV are set to 0. Longer gaps and irregular steps
are errors even when repairing: no interpolation could be trusted there.

:func:`clean_frame` runs one function per step: parse, sort by time, average repeats, fill
gaps, interpolate missing values, zero negatives; each takes the rows so far and returns them.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pandas as pd

from jaxvvo.data.profiles import DataError, Profiles

__all__ = ["NONNEGATIVE_KINDS", "clean_frame"]

log = logging.getLogger("jaxvvo.data")

#: Kinds whose values are physically >= 0 (demand, PV output).
NONNEGATIVE_KINDS = frozenset({"load", "household", "commercial", "agricultural", "pv"})
_MISSING_TEXT = frozenset({"", "nan", "null", "na", "n/a", "none", "-"})


def _where(source: str, column: str | None, line: int | None) -> str:
    parts = [source or "<data>"]
    if column is not None:
        parts.append(f"column {column!r}")
    if line is not None:
        parts.append(f"line {line}")
    return ", ".join(parts)


def _repair(repairs: list[str], message: str) -> None:
    log.warning("repair: %s", message)
    repairs.append(message)


def _parse_times(text: pd.Series, lines: np.ndarray, *, source, column, tz, time_format):
    raw = text.astype(str).str.strip()
    parsed = pd.to_datetime(raw, format=time_format, errors="coerce", utc=False)
    if parsed.dtype == object:  # mixed offsets: let pandas bring them to UTC
        parsed = pd.to_datetime(raw, format=time_format, errors="coerce", utc=True)
    bad = parsed.isna().to_numpy()
    idx = pd.DatetimeIndex(parsed)
    if idx.tz is None and tz is not None:
        try:
            idx = idx.tz_localize(tz, ambiguous="infer", nonexistent="raise")
        except Exception as err:  # pandas raises several types for DST trouble
            raise DataError(
                f"{_where(source, column, None)}: cannot place the local times in {tz}: {err}"
            ) from err
    if idx.tz is not None:
        idx = idx.tz_convert("UTC").tz_localize(None)
    return idx.to_numpy(dtype="datetime64[ns]"), bad


def _parse_values(text: pd.Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(values, missing, unparseable) of a text column."""
    if pd.api.types.is_numeric_dtype(text):
        v = text.to_numpy(dtype=float)
        return v, np.isnan(v), np.zeros(v.shape, bool)
    s = text.astype(str).str.strip()
    v = pd.to_numeric(s, errors="coerce").to_numpy(dtype=float)
    missing_text = s.str.lower().isin(_MISSING_TEXT).to_numpy() | text.isna().to_numpy()
    unparseable = np.isnan(v) & ~missing_text
    return v, np.isnan(v) & ~unparseable, unparseable


class _Rows(NamedTuple):
    """The table between the cleaning steps: ``times`` [n] ``datetime64[ns]``, the file
    ``lines`` [n] of the rows (-1: a row a repair inserted), ``values`` [n, K] and their
    ``missing`` [n, K] mask."""

    times: np.ndarray
    lines: np.ndarray
    values: np.ndarray
    missing: np.ndarray


@dataclass(frozen=True)
class _Cleaning:
    """What every cleaning step needs: where the data comes from and what to do on a problem
    (raise, or repair and record the repair in ``repairs``)."""

    source: str
    time_column: str
    columns: Sequence[str]
    repair: bool
    max_gap: int
    repairs: list[str]

    def problem(self, message: str, repaired: str) -> None:
        """Raise ``message``, or, when repairing, log it with what the repair did."""
        if not self.repair:
            raise DataError(message)
        _repair(self.repairs, f"{message}; {repaired}")


def clean_frame(
    frame: pd.DataFrame,
    *,
    time_column: str,
    columns: Sequence[str],
    kinds: Mapping[str, str] | str = "load",
    source: str = "",
    lines: np.ndarray | None = None,
    tz: str | None = None,
    time_format: str | None = None,
    repair: bool = False,
    max_gap: int = 4,
) -> Profiles:
    """Checked (or repaired) :class:`Profiles` from a frame of text or numbers.

    The steps, in order: parse the timestamps and values, put the rows in time order, average
    repeated timestamps, check the regular step and fill short gaps, interpolate missing
    values, then check the sign of physically non-negative kinds.

    Args:
      frame: one row per timestamp.
      time_column: the timestamp column; tz-aware text is converted to UTC, naive text is
        taken as UTC unless ``tz`` names its zone (then DST gaps and repeats are resolved
        with ``ambiguous="infer"``).
      columns: the value columns to keep.
      kinds: one kind for all columns or a mapping column -> kind.
      source: file name for messages.
      lines: [rows] file line of each row (default: row index + 2, a one-line header).
      repair: fix problems (logged) instead of raising.
      max_gap: longest run of missing steps that ``repair`` interpolates.

    Raises:
      DataError: naming the file, column and line of the first problem.
    """
    _check_columns(frame, time_column, columns, source)
    kind_of = {c: kinds for c in columns} if isinstance(kinds, str) else dict(kinds)
    cleaning = _Cleaning(
        source=source,
        time_column=time_column,
        columns=columns,
        repair=repair,
        max_gap=max_gap,
        repairs=[],
    )
    file_lines = np.arange(len(frame)) + 2 if lines is None else np.asarray(lines)
    rows = _parse(cleaning, frame, file_lines, tz=tz, time_format=time_format)
    rows = _sort_by_time(cleaning, rows)
    rows = _average_repeats(cleaning, rows)
    rows, step = _fill_gaps(cleaning, rows)
    rows = _interpolate_missing(cleaning, rows, step)
    rows = _zero_negatives(cleaning, rows, kind_of)
    return Profiles(
        time=rows.times.astype("datetime64[ns]"),
        values=rows.values,
        names=tuple(columns),
        kinds=tuple(kind_of.get(c, "load") for c in columns),
        source=source,
        repairs=tuple(cleaning.repairs),
    )


def _check_columns(frame: pd.DataFrame, time_column: str, columns: Sequence[str], source: str):
    if time_column not in frame.columns:
        raise DataError(
            f"{source}: no time column {time_column!r}; columns are {list(frame.columns)}"
        )
    for c in columns:
        if c not in frame.columns:
            raise DataError(f"{source}: no column {c!r}; columns are {list(frame.columns)}")
    if not columns:
        raise DataError(f"{source}: no value columns")


def _parse(cleaning: _Cleaning, frame, file_lines, *, tz, time_format) -> _Rows:
    """Timestamps and values; rows with an unparseable timestamp dropped, unparseable values
    missing (when repairing)."""
    source, time_column = cleaning.source, cleaning.time_column
    times, bad_time = _parse_times(
        frame[time_column],
        file_lines,
        source=source,
        column=time_column,
        tz=tz,
        time_format=time_format,
    )
    if bad_time.any():
        first = int(np.flatnonzero(bad_time)[0])
        text = frame[time_column].iloc[first]
        cleaning.problem(
            f"{_where(source, time_column, file_lines[first])}: cannot parse timestamp {text!r}",
            f"dropped {int(bad_time.sum())} row(s) with bad timestamps",
        )
    keep = ~bad_time
    times, file_lines = times[keep], file_lines[keep]
    values = np.empty((times.shape[0], len(cleaning.columns)))
    missing = np.zeros(values.shape, bool)
    for j, c in enumerate(cleaning.columns):
        column_values, column_missing, unparseable = _parse_values(frame[c][keep])
        if unparseable.any():
            first = int(np.flatnonzero(unparseable)[0])
            text = frame[c][keep].iloc[first]
            cleaning.problem(
                f"{_where(source, c, file_lines[first])}: cannot parse value {text!r}",
                f"{int(unparseable.sum())} unparseable value(s) treated as missing",
            )
        values[:, j] = column_values
        missing[:, j] = column_missing | unparseable
    if times.shape[0] < 2:
        raise DataError(f"{source}: fewer than two timestamps")
    return _Rows(times, file_lines, values, missing)


def _sort_by_time(cleaning: _Cleaning, rows: _Rows) -> _Rows:
    """Rows in time order (a timestamp going back is a problem)."""
    times, lines = rows.times, rows.lines
    back = np.diff(times) < np.timedelta64(0)
    if not back.any():
        return rows
    first = int(np.flatnonzero(back)[0]) + 1
    cleaning.problem(
        f"{_where(cleaning.source, cleaning.time_column, lines[first])}: timestamp "
        f"{times[first]} goes back from {times[first - 1]} (line {lines[first - 1]})",
        "rows sorted by time",
    )
    order = np.argsort(times, kind="stable")
    return _Rows(*(field[order] for field in rows))


def _average_repeats(cleaning: _Cleaning, rows: _Rows) -> _Rows:
    """One row per timestamp: the rows of a repeated one averaged (over their values that are
    not missing), at the first of their lines."""
    times, lines, values, missing = rows
    repeats = np.diff(times) == np.timedelta64(0)
    if not repeats.any():
        return rows
    first = int(np.flatnonzero(repeats)[0]) + 1
    unique_times, row_of = np.unique(times, return_inverse=True)
    cleaning.problem(
        f"{_where(cleaning.source, cleaning.time_column, lines[first])}: timestamp "
        f"{times[first]} repeats line {lines[first - 1]}",
        f"{times.shape[0] - unique_times.shape[0]} repeated row(s) averaged",
    )
    summed = np.zeros((unique_times.shape[0], values.shape[1]))
    count = np.zeros_like(summed)
    np.add.at(summed, row_of, np.where(missing, 0.0, values))
    np.add.at(count, row_of, (~missing).astype(float))
    first_line = np.full(unique_times.shape[0], -1)
    first_line[row_of[::-1]] = lines[::-1]
    none_left = count == 0
    averaged = np.where(none_left, np.nan, summed / np.maximum(count, 1))
    return _Rows(unique_times, first_line, averaged, none_left)


def _fill_gaps(cleaning: _Cleaning, rows: _Rows) -> tuple[_Rows, np.timedelta64]:
    """The regular step (the most common one) and the rows on its full grid: irregular
    timestamps are errors, gaps of up to ``max_gap`` steps get missing rows (when repairing)."""
    times, lines = rows.times, rows.lines
    source, time_column = cleaning.source, cleaning.time_column
    deltas = np.diff(times)
    step = pd.Series(deltas).mode().iloc[0].to_numpy() if deltas.size else np.timedelta64(0)
    if step <= np.timedelta64(0):
        raise DataError(f"{source}: cannot infer a time step")
    ratio = deltas / step
    irregular = np.abs(ratio - np.round(ratio)) > 1e-9
    if irregular.any():
        first = int(np.flatnonzero(irregular)[0]) + 1
        raise DataError(
            f"{_where(source, time_column, lines[first])}: timestamp {times[first]} is off the "
            f"regular {pd.Timedelta(step)} grid (previous {times[first - 1]})"
        )
    gaps = np.round(ratio).astype(int) - 1
    if not (gaps > 0).any():
        return rows, step
    first = int(np.flatnonzero(gaps > 0)[0])
    message = (
        f"{_where(source, time_column, lines[first + 1])}: {gaps[first]} missing step(s) of "
        f"{pd.Timedelta(step)} between {times[first]} and {times[first + 1]}"
    )
    if not cleaning.repair:
        raise DataError(message)
    if gaps.max() > cleaning.max_gap:
        longest = int(np.argmax(gaps))
        raise DataError(
            f"{_where(source, time_column, lines[longest + 1])}: gap of {gaps[longest]} steps "
            f"after {times[longest]} is longer than max_gap={cleaning.max_gap}; not "
            "interpolating it"
        )
    grid = times[0] + step * np.arange(round((times[-1] - times[0]) / step) + 1)
    position = np.round((times - times[0]) / step).astype(int)
    values = np.full((grid.shape[0], rows.values.shape[1]), np.nan)
    missing = np.ones(values.shape, bool)
    values[position], missing[position] = rows.values, rows.missing
    grid_lines = np.full(grid.shape[0], -1)
    grid_lines[position] = lines
    cleaning.problem(message, f"{int(gaps.sum())} missing row(s) inserted for interpolation")
    return _Rows(grid, grid_lines, values, missing), step


def _interpolate_missing(cleaning: _Cleaning, rows: _Rows, step) -> _Rows:
    """Missing values linearly interpolated in time (nearest value at the ends), runs of up
    to ``max_gap`` (when repairing)."""
    times, lines, values, missing = rows
    for j, c in enumerate(cleaning.columns):
        column_missing = missing[:, j]
        if not column_missing.any():
            continue
        first = int(np.flatnonzero(column_missing)[0])
        line = lines[first] if lines[first] >= 0 else None
        message = f"{_where(cleaning.source, c, line)}: missing value at {times[first]}"
        if not cleaning.repair:
            raise DataError(message)
        if column_missing.all():
            raise DataError(f"{_where(cleaning.source, c, None)}: every value is missing")
        run = _longest_run(column_missing)
        if run > cleaning.max_gap:
            raise DataError(
                f"{_where(cleaning.source, c, None)}: {run} consecutive missing values (more "
                f"than max_gap={cleaning.max_gap}); not interpolating them"
            )
        x = (times - times[0]) / step
        values[column_missing, j] = np.interp(
            x[column_missing], x[~column_missing], values[~column_missing, j]
        )
        _repair(
            cleaning.repairs,
            f"{message}; {int(column_missing.sum())} missing value(s) linearly interpolated",
        )
    return rows


def _zero_negatives(cleaning: _Cleaning, rows: _Rows, kind_of: Mapping[str, str]) -> _Rows:
    """Negative values of the physically non-negative kinds set to 0 (when repairing)."""
    times, lines, values, _ = rows
    for j, c in enumerate(cleaning.columns):
        kind = kind_of.get(c, "load")
        negative = values[:, j] < 0
        if kind in NONNEGATIVE_KINDS and negative.any():
            first = int(np.flatnonzero(negative)[0])
            line = lines[first] if lines[first] >= 0 else None
            cleaning.problem(
                f"{_where(cleaning.source, c, line)}: negative {kind} value "
                f"{values[first, j]:g} at {times[first]}",
                f"{int(negative.sum())} negative value(s) set to 0",
            )
            values[negative, j] = 0.0
    return rows


def _longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best
