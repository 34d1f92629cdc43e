"""Algorithm names to factories, so callers (training, CLI) pick an agent by name."""

from __future__ import annotations

from agents.base import Agent
from agents.config import ALGORITHMS, get_config
from agents.ddpg import make_ddpg, make_robust_ddpg
from agents.dqn import make_dqn
from agents.sac import make_sac
from agents.spaces import ActionSpec

__all__ = ["make_agent", "uses_robust_obs"]

_FACTORIES = {
    "robust_ddpg": make_robust_ddpg,
    "ddpg": make_ddpg,
    "sac": make_sac,
    "dqn": make_dqn,
}


def uses_robust_obs(algo: str) -> bool:
    """Whether ``algo`` trains on the adversarial state (the environment built robust)."""
    if algo not in _FACTORIES:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGORITHMS)}")
    return algo == "robust_ddpg"


def make_agent(algo: str, spec: ActionSpec, obs_dim: int, config=None, *, feeder="ieee13") -> Agent:
    """The agent ``algo`` with ``config`` (default: Table II's for ``feeder``)."""
    uses_robust_obs(algo)
    if config is None:
        config = get_config(algo, feeder, n_devices=spec.n_devices)
    return _FACTORIES[algo](spec, obs_dim, config)
