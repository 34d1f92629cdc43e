"""Profiles: named time series on one regular UTC time axis, checked or explicitly repaired.

A :class:`Profiles` is what every reader returns (:mod:`jaxvvo.data.simbench`,
:mod:`jaxvvo.data.readers`) and what the scenario builder consumes: ``values[T, K]`` float64 on
``time[T]`` (``datetime64[ns]``, UTC, strictly regular), one name and one *kind* per column
(``household``, ``commercial``, ``agricultural``, ``load``, ``pv``, ...).

:func:`clean_frame` turns parsed text columns into such a table and is where bad data is caught.
Every problem names the file, the column and the file line (1-based, the header is line 1):

* unparseable timestamps or values, missing values (NaN / empty / ``Null``),
* timestamps that repeat or go backwards, gaps (missing rows) and irregular steps,
* negative values in ``load`` or ``pv`` kinds.

With ``repair=False`` (the default) the first problem raises :class:`DataError`. With
``repair=True`` each problem class is fixed in a documented way and logged (logger
``jaxvvo.data``, level WARNING) and listed in :attr:`Profiles.repairs`: repeated timestamps are
averaged, rows are sorted by time, rows with an unparseable timestamp are dropped, missing or
unparseable values and gaps of up to ``max_gap`` steps are linearly interpolated in time
(nearest value at the ends), negative loads and PV are set to 0. Longer gaps and irregular steps
are errors even when repairing: no interpolation could be trusted there.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = [
    "NONNEGATIVE_KINDS",
    "DataError",
    "Profiles",
    "clean_frame",
    "resample_mean",
]

log = logging.getLogger("jaxvvo.data")

#: Kinds whose values are physically >= 0 (demand, PV output).
NONNEGATIVE_KINDS = frozenset({"load", "household", "commercial", "agricultural", "pv"})
_MISSING_TEXT = frozenset({"", "nan", "null", "na", "n/a", "none", "-"})


class DataError(ValueError):
    """Bad input data; the message names the file, column and line."""


@dataclass(frozen=True)
class Profiles:
    """Named series on a regular UTC time axis.

    Attributes:
      time: [T] ``datetime64[ns]`` UTC timestamps, strictly regular.
      values: [T, K] float64.
      names: K column names; kinds: K kinds.
      source: where the data came from (file or package path).
      repairs: human-readable log of the repairs applied.
    """

    time: np.ndarray
    values: np.ndarray
    names: tuple[str, ...]
    kinds: tuple[str, ...]
    source: str = ""
    repairs: tuple[str, ...] = ()

    def __post_init__(self):
        t, k = self.values.shape
        if self.time.shape != (t,) or len(self.names) != k or len(self.kinds) != k:
            raise ValueError(
                f"inconsistent Profiles: time {self.time.shape}, values {self.values.shape}, "
                f"{len(self.names)} names, {len(self.kinds)} kinds"
            )

    @property
    def step(self) -> np.timedelta64:
        """Sampling step."""
        return self.time[1] - self.time[0] if self.time.shape[0] > 1 else np.timedelta64(0)

    @property
    def steps_per_day(self) -> int:
        return round(np.timedelta64(1, "D") / self.step)

    @property
    def step_of_week(self) -> np.ndarray:
        """[T] index of each sample within its (UTC, Monday-based) week."""
        week0 = np.datetime64("1970-01-05T00:00", "ns")  # a Monday
        k = (self.time - week0) // self.step
        return (k % (7 * self.steps_per_day)).astype(np.int64)

    def column(self, name: str) -> np.ndarray:
        """[T] values of one column."""
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise KeyError(
                f"{self.source}: no column {name!r}; columns are {', '.join(self.names[:20])}"
                + (" ..." if len(self.names) > 20 else "")
            ) from None

    def select(self, names: Sequence[str] | None = None, kinds: Sequence[str] | None = None):
        """The columns with the given names and/or kinds, in this table's order."""
        keep = [
            i
            for i, (n, k) in enumerate(zip(self.names, self.kinds, strict=True))
            if (names is None or n in names) and (kinds is None or k in kinds)
        ]
        return Profiles(
            time=self.time,
            values=self.values[:, keep],
            names=tuple(self.names[i] for i in keep),
            kinds=tuple(self.kinds[i] for i in keep),
            source=self.source,
            repairs=self.repairs,
        )

    def to_frame(self) -> pd.DataFrame:
        return pd.DataFrame(
            self.values, index=pd.DatetimeIndex(self.time, name="time"), columns=list(self.names)
        )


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
    if time_column not in frame.columns:
        raise DataError(
            f"{source}: no time column {time_column!r}; columns are {list(frame.columns)}"
        )
    for c in columns:
        if c not in frame.columns:
            raise DataError(f"{source}: no column {c!r}; columns are {list(frame.columns)}")
    if not columns:
        raise DataError(f"{source}: no value columns")
    lines = np.arange(len(frame)) + 2 if lines is None else np.asarray(lines)
    kind_of = {c: kinds for c in columns} if isinstance(kinds, str) else dict(kinds)
    repairs: list[str] = []

    times, bad_t = _parse_times(
        frame[time_column],
        lines,
        source=source,
        column=time_column,
        tz=tz,
        time_format=time_format,
    )
    if bad_t.any():
        i = int(np.flatnonzero(bad_t)[0])
        text = frame[time_column].iloc[i]
        msg = f"{_where(source, time_column, lines[i])}: cannot parse timestamp {text!r}"
        if not repair:
            raise DataError(msg)
        _repair(repairs, f"{msg}; dropped {int(bad_t.sum())} row(s) with bad timestamps")
    keep = ~bad_t
    times, lines = times[keep], lines[keep]
    values = np.empty((times.shape[0], len(columns)))
    missing = np.zeros(values.shape, bool)
    for j, c in enumerate(columns):
        v, miss, unparse = _parse_values(frame[c][keep])
        if unparse.any():
            i = int(np.flatnonzero(unparse)[0])
            text = frame[c][keep].iloc[i]
            msg = f"{_where(source, c, lines[i])}: cannot parse value {text!r}"
            if not repair:
                raise DataError(msg)
            _repair(repairs, f"{msg}; {int(unparse.sum())} unparseable value(s) treated as missing")
        values[:, j] = v
        missing[:, j] = miss | unparse
    if times.shape[0] < 2:
        raise DataError(f"{source}: fewer than two timestamps")

    # Order: strictly increasing timestamps.
    d = np.diff(times)
    if (d < np.timedelta64(0)).any():
        i = int(np.flatnonzero(d < np.timedelta64(0))[0]) + 1
        msg = (
            f"{_where(source, time_column, lines[i])}: timestamp {times[i]} goes back "
            f"from {times[i - 1]} (line {lines[i - 1]})"
        )
        if not repair:
            raise DataError(msg)
        order = np.argsort(times, kind="stable")
        times, lines, values, missing = times[order], lines[order], values[order], missing[order]
        _repair(repairs, f"{msg}; rows sorted by time")
        d = np.diff(times)
    if (d == np.timedelta64(0)).any():
        i = int(np.flatnonzero(d == np.timedelta64(0))[0]) + 1
        msg = (
            f"{_where(source, time_column, lines[i])}: timestamp {times[i]} repeats "
            f"line {lines[i - 1]}"
        )
        if not repair:
            raise DataError(msg)
        uniq, inv = np.unique(times, return_inverse=True)
        summed = np.zeros((uniq.shape[0], values.shape[1]))
        count = np.zeros_like(summed)
        np.add.at(summed, inv, np.where(missing, 0.0, values))
        np.add.at(count, inv, (~missing).astype(float))
        first_line = np.full(uniq.shape[0], -1)
        first_line[inv[::-1]] = lines[::-1]
        _repair(repairs, f"{msg}; {times.shape[0] - uniq.shape[0]} repeated row(s) averaged")
        times, lines = uniq, first_line
        missing = count == 0
        values = np.where(missing, np.nan, summed / np.maximum(count, 1))
        d = np.diff(times)

    # Regular step, gaps.
    step = pd.Series(d).mode().iloc[0].to_numpy() if d.size else np.timedelta64(0)
    if step <= np.timedelta64(0):
        raise DataError(f"{source}: cannot infer a time step")
    ratio = d / step
    irregular = np.abs(ratio - np.round(ratio)) > 1e-9
    if irregular.any():
        i = int(np.flatnonzero(irregular)[0]) + 1
        raise DataError(
            f"{_where(source, time_column, lines[i])}: timestamp {times[i]} is off the regular "
            f"{pd.Timedelta(step)} grid (previous {times[i - 1]})"
        )
    gaps = np.round(ratio).astype(int) - 1
    if (gaps > 0).any():
        i = int(np.flatnonzero(gaps > 0)[0])
        msg = (
            f"{_where(source, time_column, lines[i + 1])}: {gaps[i]} missing step(s) of "
            f"{pd.Timedelta(step)} between {times[i]} and {times[i + 1]}"
        )
        if not repair:
            raise DataError(msg)
        if gaps.max() > max_gap:
            j = int(np.argmax(gaps))
            raise DataError(
                f"{_where(source, time_column, lines[j + 1])}: gap of {gaps[j]} steps after "
                f"{times[j]} is longer than max_gap={max_gap}; not interpolating it"
            )
        grid = times[0] + step * np.arange(round((times[-1] - times[0]) / step) + 1)
        pos = np.round((times - times[0]) / step).astype(int)
        full = np.full((grid.shape[0], values.shape[1]), np.nan)
        full_missing = np.ones(full.shape, bool)
        full[pos], full_missing[pos] = values, missing
        full_lines = np.full(grid.shape[0], -1)
        full_lines[pos] = lines
        _repair(repairs, f"{msg}; {int(gaps.sum())} missing row(s) inserted for interpolation")
        times, values, missing, lines = grid, full, full_missing, full_lines

    # Missing values.
    for j, c in enumerate(columns):
        miss = missing[:, j]
        if not miss.any():
            continue
        i = int(np.flatnonzero(miss)[0])
        line = lines[i] if lines[i] >= 0 else None
        msg = f"{_where(source, c, line)}: missing value at {times[i]}"
        if not repair:
            raise DataError(msg)
        if miss.all():
            raise DataError(f"{_where(source, c, None)}: every value is missing")
        run = _longest_run(miss)
        if run > max_gap:
            raise DataError(
                f"{_where(source, c, None)}: {run} consecutive missing values (more than "
                f"max_gap={max_gap}); not interpolating them"
            )
        x = (times - times[0]) / step
        values[miss, j] = np.interp(x[miss], x[~miss], values[~miss, j])
        _repair(repairs, f"{msg}; {int(miss.sum())} missing value(s) linearly interpolated")

    # Physical sign.
    for j, c in enumerate(columns):
        kind = kind_of.get(c, "load")
        neg = values[:, j] < 0
        if kind in NONNEGATIVE_KINDS and neg.any():
            i = int(np.flatnonzero(neg)[0])
            line = lines[i] if lines[i] >= 0 else None
            msg = f"{_where(source, c, line)}: negative {kind} value {values[i, j]:g} at {times[i]}"
            if not repair:
                raise DataError(msg)
            values[neg, j] = 0.0
            _repair(repairs, f"{msg}; {int(neg.sum())} negative value(s) set to 0")

    return Profiles(
        time=times.astype("datetime64[ns]"),
        values=values,
        names=tuple(columns),
        kinds=tuple(kind_of.get(c, "load") for c in columns),
        source=source,
        repairs=tuple(repairs),
    )


def _longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best


def resample_mean(profiles: Profiles, step: str | np.timedelta64 = "30min") -> Profiles:
    """Average a finer regular series into ``step`` bins aligned to the clock (UTC).

    Each bin is the mean over the samples inside it (mean power over the bin); incomplete
    bins at either end are dropped. A series already at ``step`` is returned as it is; a
    coarser one, or one whose step does not divide ``step``, is an error.
    """
    target = pd.Timedelta(step).to_timedelta64().astype("timedelta64[ns]")
    have = profiles.step.astype("timedelta64[ns]")
    if have == target:
        return profiles
    if have > target or target % have != np.timedelta64(0):
        raise DataError(
            f"{profiles.source}: cannot average {pd.Timedelta(have)} samples into "
            f"{pd.Timedelta(target)} bins"
        )
    per = int(target // have)
    offset = int(((profiles.time[0] - np.datetime64(0, "ns")) % target) // have)
    first = (per - offset) % per
    n_bins = (profiles.time.shape[0] - first) // per
    if n_bins < 1:
        raise DataError(f"{profiles.source}: too short to average into {pd.Timedelta(target)}")
    sl = slice(first, first + n_bins * per)
    values = profiles.values[sl].reshape(n_bins, per, -1).mean(axis=1)
    return Profiles(
        time=profiles.time[sl][::per],
        values=values,
        names=profiles.names,
        kinds=profiles.kinds,
        source=profiles.source,
        repairs=profiles.repairs,
    )
