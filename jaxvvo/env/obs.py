"""The VVO state (paper Section III.B.2, Eq. 15) as a normalised observation vector.

The paper's state is ``s_t = [p_{t-1}, p_hat_t, q_{t-1}, q_hat_t, Tap_{t-1}, t]``: nodal active and
reactive power injections at the load and PV buses (actual values of the previous half-hour,
forecasts of the coming one), the regulator taps and capacitor states in force, and the time. The
robust variant (``s_adv``, Eq. 15) appends the EnbPI bounds of the forecasts.

Layout of ``obs`` (``B`` injection buses: the load buses in :attr:`OpenDSSCase.loads` order of
first appearance, then the PV buses that carry no load; ``R`` regulator groups, ``C`` capacitor
units), every block normalised as stated:

==========================  =====  ==========================================================
block                       size   value
==========================  =====  ==========================================================
``p_prev``                  B      actual net P injection at t-1 (PV minus load), / ``scale``
``p_hat``                   B      observed net P injection at t (forecast, or actual offline)
``q_prev``                  B      actual net Q at t-1 (inverter kvar applied minus load kvar)
``q_hat``                   B      observed Q at t: minus the load kvar (inverter Q is the action)
``taps``                    R      taps in force, ``(tap - 16) / 16`` in [-1, 1]
``caps``                    C      capacitor states in force, ``2 c - 1`` in {-1, 1}
``time``                    4      sin, cos of the time of day and of the time of week at t
``p_lo, p_hi``              B, B   (robust only) bounds of the net P injection at t
``q_lo, q_hi``              B, B   (robust only) bounds of the net Q injection at t
``v_prev``                  3      (``voltages`` only) the t-1 solution's lowest and highest
                                   monitored voltage, ``(v - 1) / 0.05``, and the share of
                                   monitored phases outside the limits
==========================  =====  ==========================================================

``scale[B]`` is a bus's rating: the sum over its loads of the snapshot ``|S| = |P + jQ|`` of the
feeder plus the sum of its inverters' kVA. It depends on the case only (not on any data split),
so train and test observations share it; with load profiles normalised to the snapshot, the
injection blocks lie mostly in [-1.5, 1.5]. Bounds of the net injection combine the component
bounds: ``p_lo = pv_lo - load_hi``, ``p_hi = pv_hi - load_lo``, ``q_lo = -kvar_hi``,
``q_hi = -kvar_lo``. Offline training may observe actual values in place of forecasts (the
paper's AMI/SCADA assumption); the bounds stay the EnbPI ones, around the forecasts.

``v_prev`` is not in the paper's state: it is what SCADA measures of the last half-hour, the
feedback the feeder's own regulator controllers act on. At the start of an episode there is no
last solution, and it reads ``(0, 0, 0)`` (every voltage nominal).

:class:`EnvSeries` holds everything the observation and the physics read per half-hour, already
aggregated to buses where only the observation needs it; build it with :func:`build_series`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxvvo.env.uncertainty import UncertaintySet, series_field, uncertainty_set

__all__ = [
    "NOMINAL_V_PREV",
    "EnvSeries",
    "ForecastBox",
    "ObsLayout",
    "build_series",
    "make_layout",
    "observe",
    "time_features",
]

#: The voltage summary ``(v_min, v_max, share violated)`` before any solution: all nominal.
NOMINAL_V_PREV = (1.0, 1.0, 0.0)


class ForecastBox(NamedTuple):
    """Indices into ``obs`` of the forecast entries and of their lower and upper conformal
    bounds, each ``[2B]`` int32 (numpy, static): ``obs[value[i]]`` lies in the interval
    ``[obs[lo[i]], obs[hi[i]]]`` when the forecast is inside its own bounds."""

    value: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


@dataclass(frozen=True, eq=False)
class ObsLayout:
    """Static structure of the observation (hashed by identity, closed over by jitted code).

    Attributes:
      buses: [B] injection bus names.
      load_bus: [L] int bus index of every load element.
      pv_bus: [G] int bus index of every PV unit.
      n_regulators, n_capacitors, tap_positions: action sizes.
      robust: whether the EnbPI bounds are appended (Eq. 15).
      voltages: whether the last solution's voltage summary is appended (``v_prev``).
    """

    buses: tuple[str, ...]
    load_bus: np.ndarray
    pv_bus: np.ndarray
    n_regulators: int
    n_capacitors: int
    tap_positions: int = 33
    robust: bool = False
    voltages: bool = False

    @property
    def n_bus(self) -> int:
        return len(self.buses)

    def slices(self) -> dict[str, slice]:
        """Name -> slice of every block of ``obs``, in order."""
        b, sizes = self.n_bus, []
        sizes += [("p_prev", b), ("p_hat", b), ("q_prev", b), ("q_hat", b)]
        sizes += [("taps", self.n_regulators), ("caps", self.n_capacitors), ("time", 4)]
        if self.robust:
            sizes += [("p_lo", b), ("p_hi", b), ("q_lo", b), ("q_hi", b)]
        if self.voltages:
            sizes += [("v_prev", 3)]
        out, start = {}, 0
        for name, n in sizes:
            out[name] = slice(start, start + n)
            start += n
        return out

    def forecast_box(self) -> ForecastBox:
        """Where the forecast blocks (``p_hat``, ``q_hat``) and their bounds sit in ``obs``.

        Raises:
          ValueError: the layout is not robust (no bounds in the observation).
        """
        if not self.robust:
            raise ValueError("the observation holds no conformal bounds (make_env(robust=True))")
        sl = self.slices()
        idx = lambda *names: np.concatenate(  # noqa: E731
            [np.arange(sl[n].start, sl[n].stop) for n in names]
        ).astype(np.int32)
        return ForecastBox(idx("p_hat", "q_hat"), idx("p_lo", "q_lo"), idx("p_hi", "q_hi"))

    @property
    def obs_dim(self) -> int:
        return (
            4 * self.n_bus
            + self.n_regulators
            + self.n_capacitors
            + 4
            + 4 * self.n_bus * int(self.robust)
            + 3 * int(self.voltages)
        )


def make_layout(engine, *, robust: bool = False, voltages: bool = False) -> ObsLayout:
    """The observation layout of a compiled case (:class:`~jaxvvo.grid.opendss.OpenDSSCase`)."""
    case = engine.case
    buses: list[str] = []
    for bus in list(engine.load_buses) + [pv.bus.lower() for pv in case.pvs]:
        if bus not in buses:
            buses.append(bus)
    index = {b: i for i, b in enumerate(buses)}
    return ObsLayout(
        buses=tuple(buses),
        load_bus=np.array([index[b] for b in engine.load_buses], dtype=np.int32),
        pv_bus=np.array([index[pv.bus.lower()] for pv in case.pvs], dtype=np.int32),
        n_regulators=len(case.regulators),
        n_capacitors=len(case.capacitors),
        tap_positions=case.taps.positions,
        robust=robust,
        voltages=voltages,
    )


class EnvSeries(NamedTuple):
    """Per-half-hour data of one split, as the environment reads it (a pytree of arrays).

    Rows ``0..T-1`` are consecutive half-hours; row 0 may be the half-hour before the split (so
    that the split's first half-hour has a ``t - 1``). Powers in kW / kvar.

    Attributes:
      load_kw, load_kvar: [T, L] actual loads (the physics).
      pv_kw: [T, G] actual PV output (the physics, and the inverter headroom).
      p_bus: [T, B] actual net P injection per bus (PV minus load).
      q_bus: [T, B] actual net Q injection per bus without inverters (minus load kvar).
      p_obs, q_obs: [T, B] the observed injections at t (forecasts, or actual values offline).
      bounds: [T, 4, B] (robust) or [T, 0, B]: ``p_lo, p_hi, q_lo, q_hi`` at t.
      time: [T, 4] sin/cos of the time of day and week.
      taps_prev: [T, R] int32 taps in force when an episode starts at row t.
      caps_prev: [T, C] int32 capacitor states in force when an episode starts at row t.
      starts: [D] int32 rows where episodes may start (first half-hour of a day, with a row
        before it and a full episode after it); only the first ``n_starts`` count.
      n_starts: int32 number of valid entries of ``starts``.
      scale: [B] per-bus normalisation (kVA).
      uncertainty: the physics adversary's boxes ([T, 2 L + G],
        :class:`~jaxvvo.env.uncertainty.UncertaintySet`), only where the environment has an
        adversary; ``None`` otherwise.
    """

    load_kw: jax.Array
    load_kvar: jax.Array
    pv_kw: jax.Array
    p_bus: jax.Array
    q_bus: jax.Array
    p_obs: jax.Array
    q_obs: jax.Array
    bounds: jax.Array
    time: jax.Array
    taps_prev: jax.Array
    caps_prev: jax.Array
    starts: jax.Array
    n_starts: jax.Array
    scale: jax.Array
    uncertainty: UncertaintySet | None = None


def time_features(time) -> np.ndarray:
    """[T, 4] ``sin, cos`` of the time of day and of the time of week (weeks start Monday 00:00).

    Args:
      time: [T] ``datetime64`` or anything :class:`pandas.DatetimeIndex` takes; time-zone aware
        times count in their local wall-clock time.
    """
    seconds = _wall_seconds(time)
    day = 86400
    of_day = (seconds % day) / day
    # 1970-01-01 was a Thursday: shift by three days so that phase 0 is Monday 00:00.
    of_week = ((seconds + 3 * day) % (7 * day)) / (7 * day)
    angles = 2 * np.pi * np.stack([of_day, of_week], axis=-1)
    return np.stack(
        [np.sin(angles[:, 0]), np.cos(angles[:, 0]), np.sin(angles[:, 1]), np.cos(angles[:, 1])],
        axis=-1,
    )


def _index(time):
    return time if isinstance(time, pd.DatetimeIndex) else pd.DatetimeIndex(time)


def _wall_seconds(time) -> np.ndarray:
    index = _index(time)
    if index.tz is not None:
        index = index.tz_localize(None)
    return index.to_numpy(dtype="datetime64[s]").astype(np.int64)


def _to_bus(values: np.ndarray, index: np.ndarray, n_bus: int) -> np.ndarray:
    out = np.zeros((values.shape[0], n_bus))
    np.add.at(out.T, index, values.T)
    return out


def build_series(
    layout: ObsLayout,
    engine,
    data,
    rows: tuple[int, int],
    *,
    episode_length: int,
    observe: str = "forecast",
    taps_prev=None,
    caps_prev=None,
    dtype=None,
    need_starts: bool = True,
    uncertainty: float | None = None,
) -> EnvSeries:
    """Cut rows ``[a, b)`` of a case's time series into an :class:`EnvSeries`.

    Args:
      layout: from :func:`make_layout`.
      engine: the compiled case (snapshot loads and PV ratings give ``scale``).
      data: a ``CaseSeries`` (or anything with its fields: ``time[T]``, ``load_kw[T, L]``,
        ``load_kvar``, ``pv_kw[T, G]`` and, for forecasts and bounds, ``load_kw_hat``,
        ``load_kvar_hat``, ``pv_kw_hat``, ``*_lo``, ``*_hi``).
      rows: the split's half-open row range in ``data``; the row before it is included when
        there is one.
      episode_length: steps per episode (fixes which rows can start one).
      observe: ``"forecast"`` (online testing) or ``"actual"`` (offline training).
      taps_prev, caps_prev: [T_data, R] / [T_data, C] settings in force *before* each row of
        ``data`` (e.g. the historical controller's settings of the previous half-hour); default:
        the case's compiled settings everywhere.
      dtype: float dtype of the arrays (default: JAX's default float).
      need_starts: raise where no episode can start in the rows (off for pre-training data,
        which never resets).
      uncertainty: the budget ``shrink`` of the uncertainty set to carry
        (:func:`~jaxvvo.env.uncertainty.uncertainty_set`); ``None``: no set.
    """
    where = f"case {engine.case.name!r}"
    if observe not in ("forecast", "actual"):
        raise ValueError(f"observe must be 'forecast' or 'actual', not {observe!r}")
    a, b = int(rows[0]), int(rows[1])
    total = len(np.asarray(data.time))
    if not 0 <= a < b <= total:
        raise ValueError(f"{where}: rows [{a}, {b}) outside the series of {total} half-hours")
    lo = max(a - 1, 0)
    sel = slice(lo, b)
    load_kw, load_kvar, pv_kw = (
        series_field(data, k, where)[sel] for k in ("load_kw", "load_kvar", "pv_kw")
    )
    L, G = len(layout.load_bus), len(layout.pv_bus)
    for name, arr, n in (("load_kw", load_kw, L), ("load_kvar", load_kvar, L), ("pv_kw", pv_kw, G)):
        if arr.shape[1:] != (n,):
            raise ValueError(f"{where}: series field {name!r} has {arr.shape[1:]}, expected ({n},)")
    nb = layout.n_bus
    p_bus = _to_bus(pv_kw, layout.pv_bus, nb) - _to_bus(load_kw, layout.load_bus, nb)
    q_bus = -_to_bus(load_kvar, layout.load_bus, nb)
    if observe == "forecast":
        names = ("load_kw", "load_kvar", "pv_kw")
        hat = {k: series_field(data, f"{k}_hat", where)[sel] for k in names}
        p_obs = _to_bus(hat["pv_kw"], layout.pv_bus, nb) - _to_bus(
            hat["load_kw"], layout.load_bus, nb
        )
        q_obs = -_to_bus(hat["load_kvar"], layout.load_bus, nb)
    else:
        p_obs, q_obs = p_bus, q_bus
    n = b - lo
    if layout.robust:
        bd = {
            f"{k}_{s}": series_field(data, f"{k}_{s}", where)[sel]
            for k in ("load_kw", "load_kvar", "pv_kw")
            for s in ("lo", "hi")
        }
        bounds = np.stack(
            [
                _to_bus(bd["pv_kw_lo"], layout.pv_bus, nb)
                - _to_bus(bd["load_kw_hi"], layout.load_bus, nb),
                _to_bus(bd["pv_kw_hi"], layout.pv_bus, nb)
                - _to_bus(bd["load_kw_lo"], layout.load_bus, nb),
                -_to_bus(bd["load_kvar_hi"], layout.load_bus, nb),
                -_to_bus(bd["load_kvar_lo"], layout.load_bus, nb),
            ],
            axis=1,
        )
    else:
        bounds = np.zeros((n, 0, nb))
    time = _index(data.time)[sel]
    feats = time_features(time)
    r, c = layout.n_regulators, layout.n_capacitors
    if taps_prev is None:
        taps_prev = np.broadcast_to(engine.default_scenario().taps, (total, r))
    if caps_prev is None:
        caps_prev = np.broadcast_to(engine.default_scenario().caps, (total, c))
    taps_prev = np.asarray(taps_prev, dtype=np.int32)[sel]
    caps_prev = np.asarray(caps_prev, dtype=np.int32)[sel]
    if taps_prev.shape != (n, r) or caps_prev.shape != (n, c):
        raise ValueError(f"{where}: taps_prev/caps_prev must be [T, {r}] / [T, {c}]")

    seconds = _wall_seconds(time)
    midnight = seconds % 86400 == 0
    local = np.arange(n)
    ok = midnight & (local >= 1) & (local + episode_length <= n - 1)
    starts = local[ok].astype(np.int32)
    if starts.size == 0 and need_starts:
        raise ValueError(
            f"{where}: rows [{a}, {b}) hold no full day of {episode_length} half-hours "
            "starting at midnight with a half-hour before it and one after it"
        )

    kva = np.array([pv.kva_rated for pv in engine.case.pvs], dtype=float)
    s0 = np.hypot(engine.load_kw0, engine.load_kvar0)
    scale = _to_bus(s0[None], layout.load_bus, nb)[0] + _to_bus(kva[None], layout.pv_bus, nb)[0]
    scale = np.where(scale > 0, scale, 1.0)

    f = dtype or jnp.result_type(float)
    arr = lambda x: jnp.asarray(x, dtype=f)  # noqa: E731
    return EnvSeries(
        load_kw=arr(load_kw),
        load_kvar=arr(load_kvar),
        pv_kw=arr(pv_kw),
        p_bus=arr(p_bus),
        q_bus=arr(q_bus),
        p_obs=arr(p_obs),
        q_obs=arr(q_obs),
        bounds=arr(bounds),
        time=arr(feats),
        taps_prev=jnp.asarray(taps_prev, jnp.int32),
        caps_prev=jnp.asarray(caps_prev, jnp.int32),
        starts=jnp.asarray(starts if starts.size else np.ones(1), jnp.int32),
        n_starts=jnp.asarray(starts.size, jnp.int32),
        scale=arr(scale),
        uncertainty=(
            None
            if uncertainty is None
            else uncertainty_set(data, sel, shrink=uncertainty, dtype=f, where=where)
        ),
    )


def observe(
    layout: ObsLayout, series: EnvSeries, t, taps_prev, caps_prev, pv_kvar_prev, dtype,
    v_prev=None,
):  # fmt: skip
    """The observation before controlling row ``t`` (unbatched).

    Args:
      t: int32 row of the half-hour about to be controlled (``t >= 1``).
      taps_prev, caps_prev: [R], [C] settings in force (applied at t-1).
      pv_kvar_prev: [G] inverter kvar applied at t-1.
      dtype: output float dtype.
      v_prev: [3] the t-1 solution's ``(v_min, v_max, share violated)`` (pu, pu, fraction),
        read where ``layout.voltages``; ``None``: no solution yet (every voltage nominal).
    """
    scale = series.scale
    q_inv = jax.ops.segment_sum(pv_kvar_prev, jnp.asarray(layout.pv_bus), layout.n_bus)
    half = (layout.tap_positions - 1) / 2
    parts = [
        series.p_bus[t - 1] / scale,
        series.p_obs[t] / scale,
        (series.q_bus[t - 1] + q_inv.astype(scale.dtype)) / scale,
        series.q_obs[t] / scale,
        (jnp.asarray(taps_prev, scale.dtype) - half) / half,
        2.0 * jnp.asarray(caps_prev, scale.dtype) - 1.0,
        series.time[t],
    ]
    if layout.robust:
        parts.append((series.bounds[t] / scale[None, :]).reshape(-1))
    if layout.voltages:
        v = jnp.asarray(NOMINAL_V_PREV if v_prev is None else v_prev, scale.dtype)
        parts.append(jnp.stack([(v[0] - 1.0) / 0.05, (v[1] - 1.0) / 0.05, v[2]]))
    return jnp.concatenate(parts).astype(dtype)
