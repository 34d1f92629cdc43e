"""Scenario builder: profiles mapped onto a case's loads and PV units, with EnbPI intervals.

How a case gets its time series (seeded, reproducible):

* **Loads.** The load construction (:mod:`jaxvvo.data.construction`, default
  :data:`~jaxvvo.data.DEFAULT_LOADS`) gives each load element its series: under ``single``
  each element draws a customer class from ``mix`` (default 60 % household, 30 % commercial,
  10 % agricultural; classes absent from the profiles are dropped and the rest renormalised),
  then a customer series of that class: the loads of a class take the class's series in a
  seeded random order, cycling when there are more loads than series, so no series repeats
  while unused ones remain; under ``aggregate`` each element is the mean of its customers
  (their number from its kW), each element's own series. The series is normalised over the
  whole data to mean 1 or peak 1, and the load's kW and kvar are the construction's scale
  (times the coincident factor under ``coincident``) times its snapshot kW and kvar times
  that series (constant power factor, as the paper builds its loads).
* **PV.** The PV units take the PV profiles (per unit of installed capacity) in a seeded
  random order, cycling; a unit's kW is its ``kw_rated`` times its profile.
* **Split.** The time axis starts after the longest lag of the forecasting models; then
  ``history_hours`` (1000 h = 2000 half-hours) of history for pre-training, then the rest
  split chronologically ``train_frac`` (70 %) offline training / 30 % online test.
* **Forecasts and intervals.** EnbPI (:func:`conformal.enbpi_series`) is fitted once per
  distinct series on history + training; the history rows carry its LOO forecasts and
  intervals, the test rows the online ones (window updated every step). The training rows carry
  (``train_forecasts``) the online forecasts of the same model fitted on the history alone
  (``"rolling"``, the default: rolling origin, no later data seen) or the LOO ones (``"loo"``).
  A load's forecast and bounds are its series' times its scale (kvar bounds swap where a
  snapshot kvar is negative), so loads sharing a series share its EnbPI run (1177 loads of
  ``single`` cost 18 runs; of ``aggregate`` 1177, about a minute on one core). Results per
  series are cached on disk (``cache_dir``, :func:`default_cache_dir`), keyed by the series
  values, the model, the split, the seed and the compute precision (float32 and float64 fits
  differ).
"""

from __future__ import annotations

import hashlib
import os
import zlib
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from conformal import SeriesModel, enbpi_series
from conformal.defaults import load_model as default_load_model
from conformal.defaults import pv_model as default_pv_model
from jaxvvo.data.case_series import CaseSeries, Split
from jaxvvo.data.construction import (
    LoadConstruction,
    aggregate_profiles,
    coincident_factor,
    load_construction,
)
from jaxvvo.data.profiles import DataError, Profiles
from jaxvvo.data.simbench import read_simbench
from jaxvvo.grid.opendss import OpenDSSCase

__all__ = [
    "DEFAULT_LOAD_SCALE",
    "DEFAULT_MIX",
    "TRAIN_FORECASTS",
    "assign_classes",
    "assign_profiles",
    "assign_pv",
    "build_case_series",
    "build_series",
    "case_loads",
    "default_cache_dir",
    "series_intervals",
    "total_load_intervals",
]

DEFAULT_MIX: tuple[tuple[str, float], ...] = (
    ("household", 0.6),
    ("commercial", 0.3),
    ("agricultural", 0.1),
)
#: The load scale of the ``single-mean`` construction (the 13-node snapshot is heavily loaded).
DEFAULT_LOAD_SCALE = {"ieee13": 0.5, "ieee8500": 0.5, "ieee123": 1.0}
_LOAD_KINDS = ("household", "commercial", "agricultural", "load")
#: What the training rows' forecasts are (see :func:`build_series`).
TRAIN_FORECASTS = ("loo", "rolling")
_CACHE_VERSION = "case-series-1"


# ---------------------------------------------------------------------------- assignment
def _pools(profiles: Profiles) -> dict[str, list[str]]:
    pools: dict[str, list[str]] = {}
    for name, kind in zip(profiles.names, profiles.kinds, strict=True):
        pools.setdefault(kind, []).append(name)
    return pools


def _draw_classes(n_loads: int, profiles: Profiles, rng, mix):
    """``(kinds, drawn, pools)``: the classes of ``mix`` that have series (else the user's kind
    ``load``), each load's index into them drawn by weight, and the pools of every kind."""
    pools = _pools(profiles)
    classes = [(k, w) for k, w in mix if w > 0 and pools.get(k)]
    if not classes:
        classes = [(k, 1.0) for k in _LOAD_KINDS if pools.get(k)]
    if not classes:
        raise DataError(
            f"{profiles.source}: no load series (kinds {sorted(pools)}; need one of "
            f"{list(_LOAD_KINDS)})"
        )
    kinds = [k for k, _ in classes]
    weights = np.array([w for _, w in classes], dtype=float)
    drawn = rng.choice(len(kinds), size=n_loads, p=weights / weights.sum())
    return kinds, drawn, pools


def assign_profiles(
    n_loads: int,
    profiles: Profiles,
    *,
    seed: int = 0,
    mix: Sequence[tuple[str, float]] = DEFAULT_MIX,
) -> list[str]:
    """Seeded customer series for ``n_loads`` loads (see the module docstring).

    Classes of ``mix`` with no series in ``profiles`` are dropped; if none is left, every
    non-PV column of kind ``load`` (user data) is one pool.
    """
    rng = np.random.default_rng(seed)
    kinds, drawn, pools = _draw_classes(n_loads, profiles, rng, mix)
    out = [""] * n_loads
    for ci, kind in enumerate(kinds):
        members = np.flatnonzero(drawn == ci)
        pool = list(pools[kind])
        order = [pool[i] for i in rng.permutation(len(pool))]
        for j, load in enumerate(members):
            out[load] = order[j % len(order)]
    return out


def assign_classes(
    n_loads: int,
    profiles: Profiles,
    *,
    seed: int = 0,
    mix: Sequence[tuple[str, float]] = DEFAULT_MIX,
) -> list[str]:
    """Seeded customer class of each of ``n_loads`` aggregate loads, drawn from ``mix`` (classes
    with no series in ``profiles`` dropped; if none is left, the user's kind ``load``)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 3]))
    kinds, drawn, _ = _draw_classes(n_loads, profiles, rng, mix)
    return [kinds[i] for i in drawn]


def assign_pv(n_units: int, profiles: Profiles, *, seed: int = 0) -> list[str]:
    """Seeded PV profile of each of ``n_units`` units (a random order of the PV series,
    cycling)."""
    pool = _pools(profiles).get("pv", [])
    if n_units and not pool:
        raise DataError(f"{profiles.source}: no PV series (kind 'pv') for {n_units} PV units")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    order = [pool[i] for i in rng.permutation(len(pool))] if pool else []
    return [order[g % len(order)] for g in range(n_units)]


# ---------------------------------------------------------------------------- intervals
def default_cache_dir() -> Path:
    """``$JAXVVO_CACHE``, else ``$XDG_CACHE_HOME/jaxvvo``, else ``~/.cache/jaxvvo``."""
    if os.environ.get("JAXVVO_CACHE"):
        return Path(os.environ["JAXVVO_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jaxvvo"


def _compute_dtype() -> str:
    # EnbPI runs in JAX's default float (float64 only under jax_enable_x64): the two fits
    # differ (by up to ~100 kW on a 13-node load), so they must not share cache files.
    return str(jax.dtypes.canonicalize_dtype(np.float64))


def _check_normalization(value) -> str:
    if value not in ("mean", "peak"):
        raise ValueError(f"normalize must be 'mean' or 'peak', got {value!r}")
    return value


def _series_key(values: np.ndarray, sow: np.ndarray, model: SeriesModel, n_fit: int, seed: int):
    h = hashlib.sha256()
    parts = (_CACHE_VERSION, model.key, str(n_fit), str(seed), str(values.dtype), _compute_dtype())
    for part in parts:
        h.update(part.encode())
    h.update(np.ascontiguousarray(values).tobytes())
    h.update(np.ascontiguousarray(sow).tobytes())
    return h.hexdigest()[:32]


def series_intervals(
    profiles: Profiles,
    names: Sequence[str],
    model: SeriesModel,
    n_fit: int,
    *,
    seed: int = 0,
    normalize_mean: bool = False,
    normalize: str | None = None,
    cache_dir: str | Path | bool | None = None,
    progress: bool = False,
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """EnbPI of some columns: ``name -> (y, center, lower, upper)``, each [n] (``H = 1``).

    Each series gets the PRNG key ``fold_in(key(seed), crc32(name))``, so a series' result does
    not depend on which others are computed with it, and is cached on its own.

    Args:
      normalize_mean: divide each series by its mean over the whole data first (the same as
        ``normalize="mean"``).
      normalize: ``"mean"`` or ``"peak"``: divide each series by its mean or its maximum over
        the whole data first; ``None`` (default) leaves it as it is.
      cache_dir: cache folder; ``None`` uses :func:`default_cache_dir`, ``False`` disables.
    """
    if normalize is None and normalize_mean:
        normalize = "mean"
    elif normalize is not None:
        _check_normalization(normalize)
        if normalize_mean and normalize != "mean":
            raise ValueError(f"normalize_mean=True contradicts normalize={normalize!r}")
    sow = profiles.step_of_week
    use_cache = cache_dir is not False
    folder = default_cache_dir() if cache_dir in (None, True) else Path(cache_dir or ".")
    out, todo = {}, []
    for name in dict.fromkeys(names):
        y = profiles.column(name).astype(float)
        if normalize is not None:
            m = y.mean() if normalize == "mean" else y.max()
            if not m > 0:
                stat = "mean" if normalize == "mean" else "maximum"
                raise DataError(f"{profiles.source}: column {name!r} has {stat} {m:g}, not > 0")
            y = y / m
        key = _series_key(y, sow, model, n_fit, seed) if use_cache else ""
        path = folder / f"enbpi-{key}.npz"
        if use_cache and path.is_file():
            try:
                with np.load(path) as z:
                    out[name] = (y, z["center"], z["lower"], z["upper"])
                continue
            except (OSError, ValueError, KeyError):
                pass  # a broken cache file is recomputed and overwritten
        todo.append((name, y, path))
    if todo:
        base = jax.random.key(seed)
        keys = jax.numpy.stack(
            [jax.random.fold_in(base, zlib.crc32(n.encode())) for n, _, _ in todo]
        )
        ys = np.stack([y for _, y, _ in todo])
        res = _run_keys(ys, sow, n_fit, keys, model, progress)
        for i, (name, y, path) in enumerate(todo):
            c, lo, hi = res.center[i, :, 0], res.lower[i, :, 0], res.upper[i, :, 0]
            out[name] = (y, c, lo, hi)
            if use_cache:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
                np.savez(tmp, center=c, lower=lo, upper=hi)
                os.replace(tmp, path)
    return out


def _run_keys(ys, sow, n_fit, keys, model, progress):
    return enbpi_series(ys, sow, n_fit, keys, model, progress=progress)


# ---------------------------------------------------------------------------- builders
def _split(n_steps: int, steps_per_hour: float, history_hours: float, train_frac: float):
    history = round(history_hours * steps_per_hour)
    rest = n_steps - history
    if history < 0 or rest < 2:
        raise DataError(
            f"{n_steps} steps cannot hold {history_hours} h of history plus training and test"
        )
    if not 0.0 < train_frac < 1.0:
        raise ValueError(f"train_frac must lie in (0, 1), got {train_frac}")
    n_train = round(train_frac * rest)
    return Split(
        history=(0, history),
        train=(history, history + n_train),
        test=(history + n_train, n_steps),
    )


def build_series(
    profiles: Profiles,
    *,
    load_kw0,
    load_kvar0,
    pv_kw_rated=(),
    load_names: Sequence[str] | None = None,
    load_buses: Sequence[str] | None = None,
    pv_names: Sequence[str] | None = None,
    seed: int = 0,
    loads: str | LoadConstruction | dict | None = None,
    load_scale: float | None = None,
    load_normalization: str | None = None,
    mix: Sequence[tuple[str, float]] = DEFAULT_MIX,
    history_hours: float = 1000.0,
    train_frac: float = 0.7,
    train_forecasts: str = "rolling",
    load_model: SeriesModel | None = None,
    pv_model: SeriesModel | None = None,
    cache_dir: str | Path | bool | None = None,
    progress: bool = False,
) -> CaseSeries:
    """A :class:`CaseSeries` from profiles and a case's snapshot loads and PV ratings.

    Args:
      profiles: the data (30-minute SimBench by default upstream), with kinds.
      load_kw0, load_kvar0: [L] snapshot kW and kvar of the loads.
      pv_kw_rated: [G] installed kW of the PV units.
      seed: assignment and EnbPI seed.
      loads: the load construction (:mod:`jaxvvo.data.construction`: a preset name, a
        :class:`~jaxvvo.data.LoadConstruction` or its fields); default
        :data:`~jaxvvo.data.DEFAULT_LOADS`. Its ``scale`` ``None`` means 1 here.
      load_scale, load_normalization: where given, replace the construction's ``scale`` and
        ``normalization``.
      mix: customer class weights.
      history_hours, train_frac: the split (see the module docstring).
      train_forecasts: the training rows' forecasts and intervals (:data:`TRAIN_FORECASTS`):
        ``"rolling"`` (default: online, of models fitted on the history alone, issued as the
        test's are, with no later data seen) or ``"loo"`` (leave-one-out, of the models fitted
        on history and training, which saw the later rows; on the 13-bus case their load MAE is
        11 % below the test's, the rolling one's 9 % above, docs/results/loads.md).
      load_model, pv_model: EnbPI models (:mod:`conformal.defaults` by default, at the data's
        steps per day).
      cache_dir: EnbPI cache folder; ``False`` disables caching.
      progress: show progress.
    """
    if train_forecasts not in TRAIN_FORECASTS:
        raise ValueError(
            f"train_forecasts must be one of {list(TRAIN_FORECASTS)}, got {train_forecasts!r}"
        )
    loads = load_construction(loads, scale=load_scale, normalization=load_normalization)
    scale = 1.0 if loads.scale is None else float(loads.scale)
    load_kw0 = np.asarray(load_kw0, dtype=float)
    load_kvar0 = np.asarray(load_kvar0, dtype=float)
    pv_kw_rated = np.asarray(pv_kw_rated, dtype=float).reshape(-1)
    if load_kw0.shape != load_kvar0.shape or load_kw0.ndim != 1:
        raise ValueError(f"load_kw0 {load_kw0.shape} and load_kvar0 {load_kvar0.shape} differ")
    spd = profiles.steps_per_day
    load_model = default_load_model(steps_per_day=spd) if load_model is None else load_model
    pv_model = default_pv_model(steps_per_day=spd) if pv_model is None else pv_model
    n_loads, n_pv = load_kw0.shape[0], pv_kw_rated.shape[0]

    load_names = tuple(load_names or (f"load{i}" for i in range(n_loads)))
    pv_names = tuple(pv_names or (f"pv{i}" for i in range(n_pv)))
    if loads.construction == "single":
        load_table = profiles
        load_of = assign_profiles(n_loads, profiles, seed=seed, mix=mix)
    else:
        classes = assign_classes(n_loads, profiles, seed=seed, mix=mix)
        load_table, load_of = aggregate_profiles(
            profiles, load_kw0, loads, classes=classes, seed=seed, load_names=load_names
        )
    pv_of = assign_pv(n_pv, profiles, seed=seed)
    k_names = tuple(dict.fromkeys(load_of))
    p_names = tuple(dict.fromkeys(pv_of))

    start = max(load_model.features.max_lag, pv_model.features.max_lag if n_pv else 0)
    n_raw = profiles.values.shape[0]
    steps_per_hour = spd / 24.0
    split = _split(n_raw - start, steps_per_hour, history_hours, train_frac)
    n_fit = start + split.test[0]

    series_kw = {"seed": seed, "cache_dir": cache_dir, "progress": progress}
    normalize = "peak" if loads.normalization == "peak" else "mean"
    fitted = series_intervals(
        load_table, k_names, load_model, n_fit, normalize=normalize, **series_kw
    )
    pvs = series_intervals(profiles, p_names, pv_model, n_fit, **series_kw)
    if train_forecasts == "rolling":
        # the same models fitted on the history alone, run online through the training rows
        n_hist = start + split.train[0]
        rows = slice(n_hist, n_fit)
        rolled = series_intervals(
            load_table, k_names, load_model, n_hist, normalize=normalize, **series_kw
        )
        fitted = _splice(fitted, rolled, rows)
        pvs = _splice(pvs, series_intervals(profiles, p_names, pv_model, n_hist, **series_kw),
                      rows)  # fmt: skip

    def stack(results, names, i):
        if not names:
            return np.zeros((n_raw - start, 0))
        return np.stack([results[n][i][start:] for n in names], axis=1)

    load_profile = np.array([k_names.index(n) for n in load_of], dtype=np.int32)
    profile = stack(fitted, k_names, 0)
    if loads.normalization == "coincident" and n_loads:
        scale = scale * coincident_factor(profile[:, load_profile], load_kw0)
    step = profiles.step.astype("timedelta64[m]").astype(int)
    return CaseSeries(
        profile=profile,
        profile_hat=stack(fitted, k_names, 1),
        profile_lo=stack(fitted, k_names, 2),
        profile_hi=stack(fitted, k_names, 3),
        load_profile=load_profile,
        load_kw_base=scale * load_kw0,
        load_kvar_base=scale * load_kvar0,
        pv=stack(pvs, p_names, 0),
        pv_hat=stack(pvs, p_names, 1),
        pv_lo=stack(pvs, p_names, 2),
        pv_hi=stack(pvs, p_names, 3),
        pv_profile=np.array([p_names.index(n) for n in pv_of], dtype=np.int32),
        pv_kw_rated=pv_kw_rated,
        split=split,
        time0=str(profiles.time[start].astype("datetime64[s]")),
        step_minutes=int(step),
        load_names=load_names,
        load_buses=tuple(load_buses or ("",) * n_loads),
        pv_names=pv_names,
        profile_names=k_names,
        pv_profile_names=p_names,
        source=load_table.source,
        models=(load_model.key, pv_model.key),
        train_forecasts=train_forecasts,
    )


def _splice(base: dict, other: dict, rows: slice) -> dict:
    """``base``'s forecasts and bounds with ``other``'s on ``rows`` (the actual values are the
    same series)."""
    out = {}
    for name, (y, *parts) in base.items():
        spliced = []
        for mine, theirs in zip(parts, other[name][1:], strict=True):
            part = np.array(mine, copy=True)
            part[rows] = theirs[rows]
            spliced.append(part)
        out[name] = (y, *spliced)
    return out


def case_loads(case_name: str, loads=None, **overrides) -> LoadConstruction:
    """The load construction of a case with its scale resolved: ``single`` under ``mean``
    takes :data:`DEFAULT_LOAD_SCALE` of the case (else 1), every other construction 1."""
    loads = load_construction(loads, **overrides)
    if loads.scale is not None:
        return loads
    single_mean = loads.construction == "single" and loads.normalization == "mean"
    scale = DEFAULT_LOAD_SCALE.get(case_name.lower(), 1.0) if single_mean else 1.0
    return load_construction(loads, scale=scale)


def build_case_series(
    case,
    profiles: Profiles | None = None,
    *,
    loads: str | LoadConstruction | dict | None = None,
    load_scale: float | None = None,
    load_normalization: str | None = None,
    **kwargs,
) -> CaseSeries:
    """:func:`build_series` for a case: its loads (OpenDSS order) and PV units.

    Args:
      case: a case name (``ieee13``, ``ieee123``, ``ieee8500``, ...), a
        :class:`~jaxvvo.grid.cases.VVOCase` or an :class:`~jaxvvo.grid.opendss.OpenDSSCase`.
      profiles: default :func:`jaxvvo.data.read_simbench` (30 minutes).
      loads: the load construction (a name of :data:`~jaxvvo.data.LOAD_PRESETS`, a
        :class:`~jaxvvo.data.LoadConstruction` or its fields); default
        :data:`~jaxvvo.data.DEFAULT_LOADS`; its scale resolved by :func:`case_loads`.
      load_scale, load_normalization: where given, replace the construction's fields.
      kwargs: passed to :func:`build_series`.
    """
    engine = case if isinstance(case, OpenDSSCase) else OpenDSSCase(case)
    if profiles is None:
        profiles = read_simbench()
    resolved = case_loads(
        engine.case.name, loads, scale=load_scale, normalization=load_normalization
    )
    return build_series(
        profiles,
        load_kw0=engine.load_kw0,
        load_kvar0=engine.load_kvar0,
        pv_kw_rated=[pv.kw_rated for pv in engine.case.pvs],
        load_names=engine.loads,
        load_buses=engine.load_buses,
        pv_names=engine.pvs,
        loads=resolved,
        **kwargs,
    )


def total_load_intervals(
    series: CaseSeries, model: SeriesModel | None = None, *, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """EnbPI of a case's total load kW (the paper's Fig. 8), fitted like the loads on history
    + training and online over the test part.

    The total's own series, not the sum of the loads' bounds (which would over-cover: errors
    of different customers partly cancel). The first ``max_lag`` steps have no forecast (NaN).

    Returns:
      ``(y, center, lower, upper)``, each [T] kW.
    """
    spd = round(24 * 60 / series.step_minutes)
    model = default_load_model(steps_per_day=spd) if model is None else model
    y = np.asarray(series.load_kw).sum(axis=1)
    res = enbpi_series(y, series.step_of_week, series.split.test[0], jax.random.key(seed), model)
    return y, res.center[:, 0], res.lower[:, 0], res.upper[:, 0]
