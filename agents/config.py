"""Table II of the paper as frozen configs, one per algorithm, selectable by feeder.

Table II gives feeder-dependent values in curly brackets for the 13-bus, 123-bus and 8500-node
feeders, in that order; :data:`TABLE_COLUMNS` names those columns. Everything else is shared.
How the table is read where it is terse:

- *Reward scale 5*: the environment multiplies Eq. (11) by it (DESIGN.md); the agents never
  rescale rewards. It is kept here so a run records the value it was trained with.
- *Pre-train steps 500*: 500 gradient updates of the algorithm's own update on the historical
  transitions before the first interaction (see :mod:`agents.train`).
- *Hidden activation "relu-relu-relu"*: one activation per hidden layer; the 8500-node column has
  two hidden layers, so it uses the first two.
- *SAC smoothing coefficient rho = 0.99*: the Polyak factor in the Spinning Up convention
  ``target <- rho target + (1 - rho) online``, i.e. a soft-update rate ``tau = 1 - rho = 0.01``.
- *DDPG noise {0.07, 0.05, 0.1}*: the standard deviation of Gaussian noise added to the actor's
  output in its own range (sigmoid heads in [0, 1], tanh heads in [-1, 1]), then clipped back.
- *DQN batch size*: Table II lists it for SAC and DDPG only; DQN uses the same 64.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = [
    "ALGORITHMS",
    "TABLE_COLUMNS",
    "DDPGConfig",
    "DQNConfig",
    "SACConfig",
    "get_config",
    "table_column",
]

#: The Table II columns, in the paper's order.
TABLE_COLUMNS: tuple[str, ...] = ("ieee13", "ieee123", "ieee8500")
#: Algorithm names as the CLI spells them.
ALGORITHMS: tuple[str, ...] = ("robust_ddpg", "ddpg", "sac", "dqn")

_HIDDEN = ((30, 40, 80), (40, 60, 80), (120, 120))
_GAMMA = (0.95, 0.95, 0.99)
_NOISE = (0.07, 0.05, 0.1)


@dataclass(frozen=True, kw_only=True)
class _Shared:
    """The "All" section of Table II plus the batch size."""

    hidden: tuple[int, ...]
    activations: tuple[str, ...]
    gamma: float
    buffer_size: int = 3000
    pretrain_steps: int = 500
    reward_scale: float = 5.0
    batch_size: int = 64
    #: Network parameter dtype; float64 only for exact-arithmetic checks (not in Table II).
    param_dtype: str = "float32"

    def __post_init__(self):
        if len(self.activations) < len(self.hidden):
            raise ValueError(
                f"{type(self).__name__}: {len(self.hidden)} hidden layers need as many "
                f"activations, got {self.activations}"
            )

    @property
    def hidden_activations(self) -> tuple[str, ...]:
        """One activation per hidden layer (the first ``len(hidden)`` of ``activations``)."""
        return tuple(self.activations[: len(self.hidden)])


@dataclass(frozen=True, kw_only=True)
class DDPGConfig(_Shared):
    """DDPG and robust DDPG (``robust=True``: trained on s_adv, Eq. 15, at ``confidence``)."""

    activations: tuple[str, ...] = ("relu", "relu", "relu")
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    tau: float = 0.005
    noise: float
    robust: bool = False
    confidence: float = 0.95


@dataclass(frozen=True, kw_only=True)
class SACConfig(_Shared):
    """SAC with per-device factored heads, twin critics and a fixed temperature."""

    activations: tuple[str, ...] = ("tanh", "relu", "relu")
    actor_lr: float = 5e-4
    critic_lr: float = 5e-4
    alpha: float = 0.2
    rho: float = 0.99

    @property
    def tau(self) -> float:
        """Soft-update rate ``1 - rho``."""
        return 1.0 - self.rho


@dataclass(frozen=True, kw_only=True)
class DQNConfig(_Shared):
    """Branching DQN over the devices, inverter Q split into ``q_options`` levels."""

    activations: tuple[str, ...] = ("tanh", "tanh", "tanh")
    lr: float = 5e-4
    copy_steps: int = 30
    epsilon_length: int = 500
    epsilon_max: float = 1.0
    epsilon_min: float = 0.02
    q_options: int = 100


def table_column(feeder: str, n_devices: int | None = None) -> int:
    """Index of the Table II column for ``feeder`` (``ieee13``/``13``, ``ieee123``, ``ieee8500``).

    A feeder the paper does not have gets the column of the paper feeder with the nearest number
    of controlled devices (13-bus 6, 123-bus 17, 8500-node 42), when ``n_devices`` is given.
    """
    key = feeder.lower().removeprefix("ieee").removesuffix("bus").removesuffix("node").strip("-_")
    for i, name in enumerate(TABLE_COLUMNS):
        if key == name.removeprefix("ieee"):
            return i
    if n_devices is None:
        raise ValueError(
            f"feeder {feeder!r} has no Table II column (known: {', '.join(TABLE_COLUMNS)}); "
            "give its number of controlled devices to pick the nearest one"
        )
    sizes = (6, 17, 42)
    return min(range(3), key=lambda i: abs(sizes[i] - n_devices))


def get_config(algo: str, feeder: str = "ieee13", *, n_devices: int | None = None, **overrides):
    """The Table II config of ``algo`` (one of :data:`ALGORITHMS`) for ``feeder``.

    Keyword ``overrides`` replace fields (e.g. ``batch_size=32`` in a test); unknown names raise.
    """
    col = table_column(feeder, n_devices)
    common = {"hidden": _HIDDEN[col], "gamma": _GAMMA[col]}
    if algo in ("ddpg", "robust_ddpg"):
        cfg = DDPGConfig(**common, noise=_NOISE[col], robust=algo == "robust_ddpg")
    elif algo == "sac":
        cfg = SACConfig(**common)
    elif algo == "dqn":
        cfg = DQNConfig(**common)
    else:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGORITHMS)}")
    return replace(cfg, **overrides) if overrides else cfg
