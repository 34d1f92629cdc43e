"""Profiles: named time series on one regular UTC time axis, checked or explicitly repaired.

A :class:`Profiles` is what every reader returns (:mod:`jaxvvo.data.simbench`,
:mod:`jaxvvo.data.readers`) and what the scenario builder consumes: ``values[T, K]`` float64 on
``time[T]`` (``datetime64[ns]``, UTC, strictly regular), one name and one *kind* per column
(``household``, ``commercial``, ``agricultural``, ``load``, ``pv``, ...). Parsed text becomes
one through :func:`jaxvvo.data.cleaning.clean_frame`, where bad data is caught or repaired;
:func:`resample_mean` averages a finer series into a coarser step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = ["DataError", "Profiles", "resample_mean"]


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
