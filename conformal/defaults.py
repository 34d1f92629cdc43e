"""Default EnbPI models for loads and PV, chosen on the SimBench 2016 profiles.

Measured by ``python benchmarks/conformal_sweep.py`` (SimBench grid
``1-complete_data-mixed-all-0-sw`` at 30 minutes, each load series normalised to mean 1,
the first 48 + 2000 half-hours of history then 70 % fitting / 30 % online test, alpha 0.05,
ridge, B = 20, day-long blocks, online s = 1; the table is in docs/results/conformal.md):

* With MAPIE's window (every training residual) the household profile H0-A covers 0.906: the
  test months (September-December) drift away from the training months. Two weeks of
  residuals (672) give 0.940.
* Errors depend on the hour of day, so one window leaves some hours at 0.66-0.87 coverage.
  One window per two-hour block of the day with the last 60 scores of each (15 days)
  evens the hours out (worst hour 0.87-0.93) and narrows most load intervals (commercial
  and agricultural by 5-20 %) while household H0-A still covers 0.936. This is
  :func:`load_model`.
* PV errors depend on the sun's position even more: one window covers 0.84-0.85 in daylight,
  one window per half-hour slot with the last 60 scores of each (60 days) covers
  0.948-0.961 for PV1..PV8 in daylight: :func:`pv_model`.
* Loads also use the value one week before and the weekly phase (2-8 % narrower intervals
  for commercial and agricultural loads at the same coverage); PV does not need them.
* The ridge penalty (1 on the series normalised to mean |y| = 1) hardly matters for loads;
  on unnormalised per-unit PV it widened intervals by 27 %, hence ``normalize=True``.
"""

from __future__ import annotations

from conformal.config import EnbPIConfig
from conformal.features import FeatureSpec
from conformal.regressors import ridge
from conformal.series import SeriesModel

__all__ = ["load_model", "model_for", "pv_model"]


def load_model(
    *, alpha: float = 0.05, steps_per_day: int = 48, n_models: int = 20, update_every: int = 1
) -> SeriesModel:
    """Loads: 48 lags, the lag one week back, daily and weekly phase; 12 two-hour windows of
    60 absolute residuals; intervals clipped at 0."""
    spd = steps_per_day
    return SeriesModel(
        features=FeatureSpec(
            lags=spd, seasonal_lags=(7 * spd,), daily=True, weekly=True, steps_per_day=spd
        ),
        enbpi=EnbPIConfig(
            n_models=n_models,
            block_length=spd,
            alpha=alpha,
            window=60,
            n_slots=max(1, spd // 4),
            steps_per_day=spd,
            update_every=update_every,
        ),
        regressor=ridge(1.0),
        clip=(0.0, None),
    )


def pv_model(
    *, alpha: float = 0.05, steps_per_day: int = 48, n_models: int = 20, update_every: int = 1
) -> SeriesModel:
    """PV (per unit of capacity): 48 lags and daily phase; one window of 60 absolute
    residuals per time-of-day step; intervals clipped to [0, 1]."""
    spd = steps_per_day
    return SeriesModel(
        features=FeatureSpec(lags=spd, daily=True, steps_per_day=spd),
        enbpi=EnbPIConfig(
            n_models=n_models,
            block_length=spd,
            alpha=alpha,
            window=60,
            n_slots=spd,
            steps_per_day=spd,
            update_every=update_every,
        ),
        regressor=ridge(1.0),
        clip=(0.0, 1.0),
    )


def model_for(
    kind: str,
    *,
    steps_per_day: int,
    n_fit: int,
    alpha: float = 0.05,
    n_models: int = 20,
    update_every: int = 1,
    window: int | None = None,
    n_slots: int | None = None,
    lags: int | None = None,
    clip: bool = True,
) -> SeriesModel:
    """A model for a series of unknown length and step, close to :func:`load_model` /
    :func:`pv_model` when the data allow and scaled down when they do not.

    * lags: one day of steps, at least 7 and at most 96; the lag one week back and the weekly
      phase only with eight weeks or more of fitting data;
    * windows: the default's slots and 60 scores per slot while every slot gets at least
      three windows of fitting rows, otherwise fewer slots; with one window, two weeks of
      steps (between the fewest scores ``alpha`` needs and the fitting rows);
    * blocks: one day, at most a tenth of the fitting rows.

    Args:
      kind: ``pv`` for the PV model, ``load``/``household``/... for the load model (clipped at
        0), anything else for the load model without clipping.
      steps_per_day: samples per day (1 for daily data).
      n_fit: samples in the fitting part.
      window, n_slots, lags: override the choices above.
      clip: apply the physical limits of ``kind``.
    """
    spd = max(1, int(steps_per_day))
    is_pv = kind == "pv"
    base = (pv_model if is_pv else load_model)(
        alpha=alpha, steps_per_day=spd, n_models=n_models, update_every=update_every
    )
    n_lags = min(max(spd, 7), 96) if lags is None else int(lags)
    week = 7 * spd
    weekly = (not is_pv) and n_fit >= 8 * week + n_lags and week > n_lags
    features = FeatureSpec(
        lags=n_lags,
        seasonal_lags=(week,) if weekly else (),
        daily=spd > 1,
        weekly=weekly,
        steps_per_day=spd,
    )
    rows = max(n_fit - features.max_lag, 1)
    cfg = base.enbpi
    need = cfg.min_window
    per_slot = max(60, need)
    slots = cfg.n_slots if n_slots is None else int(n_slots)
    slots = max(1, min(slots, spd))
    if n_slots is None:
        while slots > 1 and rows // slots < 3 * per_slot:
            slots //= 2
    if window is not None:
        win = int(window)
    elif slots > 1:
        win = per_slot
    else:
        win = min(max(14 * spd, need), rows)
    block = max(1, min(spd, rows // 10))
    enbpi_cfg = EnbPIConfig(
        n_models=n_models,
        block_length=block,
        alpha=alpha,
        window=win,
        n_slots=slots,
        steps_per_day=spd,
        update_every=update_every,
    )
    if not clip:
        limits = (None, None)
    elif is_pv:
        limits = (0.0, None)
    elif kind in ("load", "household", "commercial", "agricultural"):
        limits = (0.0, None)
    else:
        limits = (None, None)
    return SeriesModel(features=features, enbpi=enbpi_cfg, regressor=base.regressor, clip=limits)
