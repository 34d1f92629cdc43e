"""EnbPI conformal prediction intervals in JAX (Xu and Xie, ICML 2021)."""

from conformal.bootstrap import (
    block_bootstrap,
    block_counts,
    counts_from_indices,
    expand_block_counts,
)
from conformal.enbpi import EnbPIConfig, EnbPIFit, fit, fit_blocks, predict
from conformal.features import FeatureSpec, lag_features, n_features
from conformal.metrics import SlotReport, by_slot, coverage, mean_width
from conformal.online import (
    OnlineState,
    init_online,
    interval,
    loo_intervals,
    observe,
    online_step,
    run_online,
    window_length,
)
from conformal.regressors import Regressor, mlp, ridge
from conformal.series import SeriesIntervals, SeriesModel, enbpi_series
from conformal.window import Window, insert, min_scores, order_statistic, window_from_history

__all__ = [
    "EnbPIConfig",
    "EnbPIFit",
    "FeatureSpec",
    "OnlineState",
    "Regressor",
    "SeriesIntervals",
    "SeriesModel",
    "SlotReport",
    "Window",
    "block_bootstrap",
    "block_counts",
    "by_slot",
    "counts_from_indices",
    "coverage",
    "enbpi_series",
    "expand_block_counts",
    "fit",
    "fit_blocks",
    "init_online",
    "insert",
    "interval",
    "lag_features",
    "loo_intervals",
    "mean_width",
    "min_scores",
    "mlp",
    "n_features",
    "observe",
    "online_step",
    "order_statistic",
    "predict",
    "ridge",
    "run_online",
    "window_from_history",
    "window_length",
]
