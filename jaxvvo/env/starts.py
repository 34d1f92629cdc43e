"""Where training episodes start: the settings in force at an episode's first half-hour.

An episode starting at row ``t`` of a split begins with ``taps_prev[t]`` and ``caps_prev[t]``
in force (:func:`jaxvvo.env.make_params`). :func:`start_settings` builds those arrays for every
row of a case series in one of three ways (:data:`EPISODE_STARTS`):

- ``compiled``: the case's compiled settings everywhere (``None, None``: ``make_params``'s
  default). Every episode then starts from the same taps and capacitors, whatever the load.
- ``history``: for each row, the settings the historical controllers settled on at the same
  half-hour of the day on a day of the history drawn at random (seeded). Episodes start where a
  utility's feeder would be at that time, and from varied settings, so the learner sees the
  consequences of settings it would not pick itself.
- ``random``: taps uniform over the whole range and capacitor states uniform, per row (seeded).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["EPISODE_STARTS", "start_settings"]

#: The kinds of episode start :func:`start_settings` builds.
EPISODE_STARTS: tuple[str, ...] = ("history", "compiled", "random")


def _slot(time) -> np.ndarray:
    """Minute of the day of every timestamp: ``[T]`` int."""
    index = pd.DatetimeIndex(np.asarray(time))
    return np.asarray(index.hour * 60 + index.minute)


def start_settings(kind: str, engine, data, frame: pd.DataFrame | None = None, *, seed: int = 0):
    """``(taps_prev[T, R], caps_prev[T, C])`` int32 for every row of the case series ``data``
    (``None, None`` for ``compiled``).

    Args:
      kind: one of :data:`EPISODE_STARTS`.
      engine: the case (:class:`~jaxvvo.grid.opendss.OpenDSSCase`): device names, tap range.
      data: the case series (its ``time``).
      frame: the historical dataset (:func:`~jaxvvo.env.history.historical_dataset`; columns
        ``row``, ``tap.<group>``, ``cap.<unit>``), needed for ``history``.
      seed: the draw of history days (``history``) or of settings (``random``).

    Raises:
      ValueError: for an unknown ``kind``, or ``history`` without a dataset or where the dataset
        has no row at some half-hour of the day that the series has.
    """
    if kind not in EPISODE_STARTS:
        raise ValueError(f"episode starts {kind!r}: choose one of {', '.join(EPISODE_STARTS)}")
    if kind == "compiled":
        return None, None
    case = engine.case
    total = len(np.asarray(data.time))
    n_reg, n_cap = len(case.regulators), len(case.capacitors)
    rng = np.random.default_rng(seed)
    if kind == "random":
        taps = rng.integers(0, case.taps.positions, (total, n_reg))
        caps = rng.integers(0, 2, (total, n_cap))
        return taps.astype(np.int32), caps.astype(np.int32)
    if frame is None:
        raise ValueError("episode starts 'history' need the historical dataset")
    where = f"dataset of {case.name!r}"
    tap_cols = [f"tap.{g.name}" for g in case.regulators]
    cap_cols = [f"cap.{u.name}" for u in case.capacitors]
    missing = [c for c in tap_cols + cap_cols + ["row"] if c not in frame.columns]
    if missing:
        raise ValueError(f"{where}: no column {missing[0]!r}")
    rows = frame["row"].to_numpy()
    hist_taps = frame[tap_cols].to_numpy(np.int32).reshape(len(frame), n_reg)
    hist_caps = frame[cap_cols].to_numpy(np.int32).reshape(len(frame), n_cap)
    slot_all = _slot(data.time)
    hist_slot = slot_all[rows]
    taps = np.empty((total, n_reg), np.int32)
    caps = np.empty((total, n_cap), np.int32)
    for s in np.unique(slot_all):
        pool = np.flatnonzero(hist_slot == s)
        target = np.flatnonzero(slot_all == s)
        if pool.size == 0:
            raise ValueError(f"{where}: no half-hour at minute {int(s)} of the day")
        pick = pool[rng.integers(0, pool.size, target.size)]
        taps[target], caps[target] = hist_taps[pick], hist_caps[pick]
    return taps, caps
