"""Algorithm names to factories, so callers (training, CLI) pick an agent by name."""

from __future__ import annotations

from agents.base import Agent
from agents.config import base_algorithm, get_config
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
    """Whether ``algo`` (a name of :data:`~agents.config.ALL_ALGORITHMS`) trains on the
    adversarial state (the environment built robust): its config's ``robust``."""
    return bool(get_config(algo).robust)


def make_agent(
    algo: str, spec: ActionSpec, obs_dim: int, config=None, *, feeder="ieee13", obs_box=None
) -> Agent:
    """The agent ``algo`` with ``config`` (default: Table II's for ``feeder``).

    ``obs_box``: the observation's :class:`~jaxvvo.env.obs.ForecastBox`, for the
    state-adversarial regulariser of DDPG and SAC (``sa_weight``); DQN does not read it.
    """
    if config is None:
        config = get_config(algo, feeder, n_devices=spec.n_devices)
    base = base_algorithm(algo)
    if base == "dqn":
        if config.sa_weight > 0:
            raise ValueError("dqn has no state-adversarial regulariser (sa_weight must be 0)")
        return _FACTORIES[base](spec, obs_dim, config)
    return _FACTORIES[base](spec, obs_dim, config, obs_box=obs_box)
