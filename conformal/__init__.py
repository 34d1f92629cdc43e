"""EnbPI conformal prediction intervals in JAX (Xu and Xie, ICML 2021).

:func:`make_enbpi` (:mod:`conformal.enbpi`) is the algorithm on arrays: fit, predict, the
online intervals and the LOO intervals of the training rows, as pure functions closing over an
:class:`EnbPIConfig` and a base :class:`Regressor`. :func:`enbpi_series`
(:mod:`conformal.series`) runs it on whole series (lagged features, fit on a leading part,
LOO intervals there, online intervals after) for one or many series at once.
"""

from conformal.bootstrap import (
    block_bootstrap,
    block_counts,
    counts_from_indices,
    expand_block_counts,
)
from conformal.config import EnbPIConfig
from conformal.enbpi import EnbPI, make_enbpi
from conformal.ensemble import EnbPIFit
from conformal.features import FeatureSpec, lag_features, n_features
from conformal.metrics import SlotReport, by_slot, coverage, mean_width
from conformal.online import OnlineState
from conformal.regressors import Regressor, mlp, ridge
from conformal.series import SeriesIntervals, SeriesModel, enbpi_series
from conformal.window import Window, insert, min_scores, order_statistic, window_from_history

__all__ = [
    "EnbPI",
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
    "insert",
    "lag_features",
    "make_enbpi",
    "mean_width",
    "min_scores",
    "mlp",
    "n_features",
    "order_statistic",
    "ridge",
    "window_from_history",
]
