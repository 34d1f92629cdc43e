"""Robust DDPG, DDPG, SAC and DQN for Volt-VAR optimisation, as pure functions over pytrees.

Each algorithm is a factory ``make_<algo>(spec, obs_dim, config) -> Agent`` of pure ``init``,
``act`` and ``update`` functions (:mod:`agents.base`); :mod:`agents.train` runs Algorithm 1 in
``lax.scan`` chunks, :mod:`agents.run` drives them over seeds with logs and checkpoints,
:mod:`agents.evaluate` runs a trained policy through an environment split, and
:mod:`agents.diagnostics` measures its critic against the power flow, its units and behaviour.
Hyperparameters are the paper's Table II (:mod:`agents.config`).
"""

from agents.base import ACTOR_OBJECTIVES, Agent, Transition
from agents.buffer import BufferState, buffer_add, buffer_add_many, buffer_init, buffer_sample
from agents.checkpoint import (
    CheckpointError,
    FolderBusyError,
    folder_lock,
    restore_pytree,
    save_pytree,
)
from agents.config import (
    ALGORITHMS,
    ALL_ALGORITHMS,
    PAPER_ALGORITHMS,
    TABLE_COLUMNS,
    VARIANTS,
    DDPGConfig,
    DQNConfig,
    SACConfig,
    base_algorithm,
    get_config,
    table_column,
)
from agents.ddpg import DDPGState, make_ddpg, make_robust_ddpg
from agents.diagnostics import (
    TapSweep,
    critic_tap_sweep,
    policy_behaviour,
    sweep_states,
    sweep_summary,
)
from agents.dqn import DQNState, make_dqn
from agents.evaluate import decision_time_ms, rollout
from agents.registry import make_agent, uses_robust_obs
from agents.run import FitResult, fit, load_logs, logs_to_frame, restore_state, vmapped_trainer
from agents.sac import SACState, make_sac
from agents.sharding import configure_devices, seed_mesh, sharded_trainer
from agents.spaces import ActionSpec, VVOAction, action_from_unit, action_to_unit
from agents.train import TrainConfig, Trainer, TrainState, make_trainer, reward_scale

__all__ = [
    "ACTOR_OBJECTIVES",
    "ALGORITHMS",
    "ALL_ALGORITHMS",
    "PAPER_ALGORITHMS",
    "TABLE_COLUMNS",
    "VARIANTS",
    "ActionSpec",
    "Agent",
    "BufferState",
    "CheckpointError",
    "DDPGConfig",
    "DDPGState",
    "DQNConfig",
    "DQNState",
    "FitResult",
    "FolderBusyError",
    "SACConfig",
    "SACState",
    "TapSweep",
    "TrainConfig",
    "TrainState",
    "Trainer",
    "Transition",
    "VVOAction",
    "action_from_unit",
    "action_to_unit",
    "base_algorithm",
    "buffer_add",
    "buffer_add_many",
    "buffer_init",
    "buffer_sample",
    "configure_devices",
    "critic_tap_sweep",
    "decision_time_ms",
    "fit",
    "folder_lock",
    "get_config",
    "load_logs",
    "logs_to_frame",
    "make_agent",
    "make_ddpg",
    "make_dqn",
    "make_robust_ddpg",
    "make_sac",
    "make_trainer",
    "policy_behaviour",
    "restore_pytree",
    "restore_state",
    "reward_scale",
    "rollout",
    "save_pytree",
    "seed_mesh",
    "sharded_trainer",
    "sweep_states",
    "sweep_summary",
    "table_column",
    "uses_robust_obs",
    "vmapped_trainer",
]
