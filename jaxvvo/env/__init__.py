"""The VVO environment of the paper (Section III.B), functional and vmappable.

- :mod:`.environment`: :func:`make_env`, :func:`make_params`, :class:`VVOEnv` (``reset``/``step``);
- :mod:`.core`: the pure pieces of a step, shared with the OpenDSS twin;
- :mod:`.obs`: the observation (layout, normalisation, the per-split series);
- :mod:`.reward`: the reward of Eq. 11 and the voltage summary;
- :mod:`.spaces`: the hybrid action (taps, capacitors, inverter Q);
- :mod:`.twin`: :class:`~jaxvvo.env.twin.OpenDSSVVOEnv`, the same environment on OpenDSS
  (a ``gymnasium.Env``; needs the ``gym`` extra, so it is not imported here);
- :mod:`.history`: the historical dataset (the utility's own controllers) and its transitions;
- :mod:`.starts`: the settings training episodes start from;
- :mod:`.floor`: the fewest violations a search over settings finds (the VVR floor).
"""

from jaxvvo.env.core import EnvParams, EnvState, PhysicsResult
from jaxvvo.env.environment import VVOEnv, make_env, make_params, split_rows, surrogate_physics
from jaxvvo.env.floor import FLOOR_SEARCHES, FloorResult, action_grid, floor_counts, grid_size
from jaxvvo.env.history import (
    MAX_VOLTAGE_COLUMNS,
    HistoryBatch,
    baseline_metrics,
    historical_dataset,
    history_transitions,
    read_dataset,
    settings_before,
    write_dataset,
)
from jaxvvo.env.obs import EnvSeries, ForecastBox, ObsLayout
from jaxvvo.env.reward import Costs, make_costs
from jaxvvo.env.spaces import (
    ActionSpec,
    VVOAction,
    action_from_box,
    action_from_unit,
    action_to_box,
    action_to_unit,
    cap_commands,
    resolve_action,
    tap_commands,
)
from jaxvvo.env.starts import EPISODE_STARTS, start_settings

__all__ = [
    "EPISODE_STARTS",
    "FLOOR_SEARCHES",
    "MAX_VOLTAGE_COLUMNS",
    "ActionSpec",
    "Costs",
    "EnvParams",
    "EnvSeries",
    "EnvState",
    "FloorResult",
    "ForecastBox",
    "HistoryBatch",
    "ObsLayout",
    "PhysicsResult",
    "VVOAction",
    "VVOEnv",
    "action_from_box",
    "action_from_unit",
    "action_grid",
    "action_to_box",
    "action_to_unit",
    "baseline_metrics",
    "cap_commands",
    "floor_counts",
    "grid_size",
    "historical_dataset",
    "history_transitions",
    "make_costs",
    "make_env",
    "make_params",
    "read_dataset",
    "resolve_action",
    "settings_before",
    "split_rows",
    "start_settings",
    "surrogate_physics",
    "tap_commands",
    "write_dataset",
]
