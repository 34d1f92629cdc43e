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

**This project's reading of what the paper leaves open** (``docs/agents.md`` says why each was
needed): DDPG and DQN divide the rewards they learn from by a scale fixed before the first update
(``normalize_rewards``; the environment's reward, Eq. 11 times 5, is unchanged), so that their
values have the same size on every feeder (not SAC, whose fixed temperature is relative to the
reward's scale); episodes start from settings the historical controllers used at that time of
day (``episode_starts``); DDPG queries its critic at the rounded actions the feeder would
execute (``straight_through``, ``rounded_target``), keeps its heads out of saturation
(``head_penalty``), learns as TD3 does (``twin_critics``, ``policy_delay``,
``target_noise``: Fujimoto et al. 2018, DDPG's fix for the overestimation an actor exploits) and
commands tap moves of at most two positions per half-hour in place of tap positions
(``tap_step``).
The learners exactly as the paper's text reads, without these, are the ``_paper`` names
(:data:`PAPER_ALGORITHMS`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from agents.base import check_actor_objective
from jaxvvo.env.adversary import ADVERSARIES
from jaxvvo.env.starts import EPISODE_STARTS

__all__ = [
    "ADVERSARIES",
    "ALGORITHMS",
    "ALL_ALGORITHMS",
    "EPISODE_STARTS",
    "PAPER_ALGORITHMS",
    "TABLE_COLUMNS",
    "TRAIN_OBSERVE",
    "VARIANTS",
    "DDPGConfig",
    "DQNConfig",
    "SACConfig",
    "base_algorithm",
    "get_config",
    "parse_overrides",
    "table_column",
]

#: The Table II columns, in the paper's order.
TABLE_COLUMNS: tuple[str, ...] = ("ieee13", "ieee123", "ieee8500")
#: Algorithm names as the CLI spells them.
ALGORITHMS: tuple[str, ...] = ("robust_ddpg", "ddpg", "sac", "dqn")
#: The same learners as the paper's text reads, without this project's readings of what it
#: leaves open (see the module docstring).
PAPER_ALGORITHMS: tuple[str, ...] = tuple(f"{a}_paper" for a in ALGORITHMS)
#: Every name :func:`get_config` and the CLI accept.
#: This project's robust agent beyond the paper: name -> (the learner, the fields it sets);
#: docs/agents.md says what each adds and results/robust.md how it was chosen.
VARIANTS: dict[str, tuple[str, dict]] = {
    "robust_sac": ("sac", {"adversary": "corners"}),
    "robust_ddpg_minmax": ("robust_ddpg", {"train_observe": "forecast", "adversary": "pgd"}),
}
ALL_ALGORITHMS: tuple[str, ...] = ALGORITHMS + PAPER_ALGORITHMS + tuple(VARIANTS)

#: What a training observation may hold at t (``train_observe``).
TRAIN_OBSERVE: tuple[str, ...] = ("actual", "forecast")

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
    #: Divide the rewards the learner sees by their mean magnitude, fixed before the first
    #: update (:mod:`agents.train`); False: learn from the environment's rewards as they are.
    normalize_rewards: bool = True
    #: Where training episodes start: ``history`` (settings the historical controllers used at
    #: that time of day), ``compiled`` (the case's compiled settings) or ``random`` (uniform
    #: taps and capacitor states). Read by the setup that builds the training split.
    episode_starts: str = "history"
    #: The actor's objective in pre-training (:data:`~agents.base.ACTOR_OBJECTIVES`): ``q``
    #: (its own loss through the critic, as in interaction), ``bc`` (behaviour cloning of the
    #: historical controllers' actions), ``none`` (critic only, the actor stays at init).
    pretrain_actor: str = "q"
    #: Environment steps at the start of interaction whose updates train the critic only.
    critic_warmup: int = 0
    #: 0: the actor sets tap positions (the paper's action); ``k > 0``: it commands moves of at
    #: most ``k`` positions from the taps in force (:class:`~jaxvvo.env.spaces.ActionSpec`).
    #: Read by the setup that builds the environment.
    tap_step: int = 0
    #: Observe the last half-hour's lowest and highest monitored voltage and share of phases
    #: violated (the feedback the feeder's own controllers act on; not in the paper's state).
    #: Read by the setup that builds the environment.
    observe_voltages: bool = False
    #: Each capacitor's action is off, keep or on in place of off or on
    #: (:class:`~jaxvvo.env.spaces.ActionSpec`). Read by the setup that builds the environment.
    cap_commands: bool = False
    #: Train and act on the adversarial state ``s_adv = [s, y_L, y_U]`` (Eq. 15: the EnbPI
    #: bounds appended); robust DDPG's, and an option of every learner. Read by the setup that
    #: builds the environment.
    robust: bool = False
    #: The bounds' confidence level (the EnbPI intervals of the data, 95 %).
    confidence: float = 0.95
    #: What the training observation holds at t: ``actual`` (the half-hour's actual loads and
    #: PV, the paper's AMI/SCADA reading of offline training) or ``forecast`` (the training
    #: rows' forecasts, as online testing sees them; the physics stays on the actual values).
    #: Read by the setup that builds the training split.
    train_observe: str = "actual"
    #: The physics adversary of the training reward (:mod:`jaxvvo.env.adversary`): ``none``,
    #: ``corners`` or ``pgd``; its gradient steps and the shrink of the EnbPI box toward the
    #: forecast (1: the whole box). Read by the setup that builds the environment.
    adversary: str = "none"
    adversary_steps: int = 5
    adversary_shrink: float = 1.0
    #: Weight of the state-adversarial regulariser (SA-DDPG, Zhang et al. 2020; 0: none;
    #: DDPG and SAC): the actor's loss adds ``sa_weight * mean(max ||mu(s') - mu(s)||^2)`` over
    #: observations ``s'`` whose forecast blocks lie anywhere inside their conformal bounds (the
    #: robust state's ``p_lo..q_hi``), ``mu`` the actor's heads (SAC: its probabilities and
    #: inverter means), the maximum found by ``sa_steps`` signed-gradient steps from a random
    #: point of the box (:mod:`agents.state_adversary`). Needs the robust observation.
    sa_weight: float = 0.0
    sa_steps: int = 5

    def __post_init__(self):
        if len(self.activations) < len(self.hidden):
            raise ValueError(
                f"{type(self).__name__}: {len(self.hidden)} hidden layers need as many "
                f"activations, got {self.activations}"
            )
        check_actor_objective(self.pretrain_actor)
        if self.tap_step < 0:
            raise ValueError(f"{type(self).__name__}: tap_step must be >= 0, got {self.tap_step}")
        if self.train_observe not in TRAIN_OBSERVE:
            raise ValueError(
                f"{type(self).__name__}: train_observe {self.train_observe!r} is not one of "
                f"{', '.join(TRAIN_OBSERVE)}"
            )
        if self.adversary not in ADVERSARIES:
            raise ValueError(
                f"{type(self).__name__}: adversary {self.adversary!r} is not one of "
                f"{', '.join(ADVERSARIES)}"
            )
        if self.adversary_steps < 1 or not 0.0 < self.adversary_shrink <= 1.0:
            raise ValueError(
                f"{type(self).__name__}: adversary_steps must be >= 1 and adversary_shrink in "
                f"(0, 1], got {self.adversary_steps} and {self.adversary_shrink}"
            )
        if self.sa_weight < 0 or self.sa_steps < 1:
            raise ValueError(
                f"{type(self).__name__}: sa_weight must be >= 0 and sa_steps >= 1, got "
                f"{self.sa_weight} and {self.sa_steps}"
            )
        if self.sa_weight > 0 and not self.robust:
            raise ValueError(
                f"{type(self).__name__}: sa_weight > 0 needs the conformal bounds in the state "
                "(robust=True)"
            )
        if self.episode_starts not in EPISODE_STARTS:
            raise ValueError(
                f"{type(self).__name__}: episode_starts {self.episode_starts!r} is not one of "
                f"{', '.join(EPISODE_STARTS)}"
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
    #: The actor's loss queries the critic at the rounded action (taps on the grid, capacitors
    #: 0/1) with the identity gradient through the rounding (straight-through).
    straight_through: bool = True
    #: The Eq. (17) target evaluates the target critic at the rounded target action.
    rounded_target: bool = True
    #: Weight of the penalty on actor pre-activations beyond +-``head_bound`` (0: none).
    head_penalty: float = 1.0
    head_bound: float = 5.0
    #: Two critics, the smaller one in the target (clipped double Q, TD3).
    twin_critics: bool = True
    #: Critic updates per actor and target update (TD3: 2).
    policy_delay: int = 2
    #: Standard deviation of the clipped Gaussian noise on the target action, in each head's
    #: range (TD3: 0.2 on [-1, 1]).
    target_noise: float = 0.1
    target_noise_clip: float = 0.5
    #: Tap commands of at most two positions per half-hour: a deterministic actor's policy
    #: then holds or nudges the taps in force, where absolute taps let one saturated head
    #: throw a regulator across its range.
    tap_step: int = 2

    def __post_init__(self):
        super().__post_init__()
        if self.policy_delay < 1:
            raise ValueError(f"DDPGConfig: policy_delay must be >= 1, got {self.policy_delay}")


@dataclass(frozen=True, kw_only=True)
class SACConfig(_Shared):
    """SAC with per-device factored heads, twin critics and a fixed temperature."""

    activations: tuple[str, ...] = ("tanh", "relu", "relu")
    actor_lr: float = 5e-4
    critic_lr: float = 5e-4
    alpha: float = 0.2
    rho: float = 0.99
    #: Off: with a fixed temperature ``alpha``, the reward's scale (Table II's reward scale 5,
    #: Haarnoja et al.'s) sets how much entropy is worth; normalising the rewards would change it.
    normalize_rewards: bool = False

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


def base_algorithm(algo: str) -> str:
    """The learner behind an algorithm name: ``ddpg_paper`` -> ``ddpg``.

    Raises:
      ValueError: for a name not in :data:`ALL_ALGORITHMS`.
    """
    if algo not in ALL_ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALL_ALGORITHMS)}")
    if algo in VARIANTS:
        return VARIANTS[algo][0]
    return algo.removesuffix("_paper")


def get_config(algo: str, feeder: str = "ieee13", *, n_devices: int | None = None, **overrides):
    """The Table II config of ``algo`` (one of :data:`ALL_ALGORITHMS`) for ``feeder``.

    A ``_paper`` name turns off this project's readings (module docstring): rewards as they are,
    episodes from the compiled settings, actions that set tap positions, and DDPG with one critic
    queried at the unrounded actor output, no head penalty, no delayed policy or target noise.
    A :data:`VARIANTS` name is its learner's config with the variant's fields.
    Keyword ``overrides`` replace fields (e.g. ``batch_size=32`` in a test); unknown names raise.
    """
    base = base_algorithm(algo)
    if algo in VARIANTS:
        return get_config(base, feeder, n_devices=n_devices, **(VARIANTS[algo][1] | overrides))
    col = table_column(feeder, n_devices)
    common = {"hidden": _HIDDEN[col], "gamma": _GAMMA[col]}
    if algo != base:
        common |= {"normalize_rewards": False, "episode_starts": "compiled", "tap_step": 0}
    if base in ("ddpg", "robust_ddpg"):
        if algo != base:
            common |= {
                "straight_through": False,
                "rounded_target": False,
                "head_penalty": 0.0,
                "twin_critics": False,
                "policy_delay": 1,
                "target_noise": 0.0,
            }
        cfg = DDPGConfig(**common, noise=_NOISE[col], robust=base == "robust_ddpg")
    elif base == "sac":
        cfg = SACConfig(**common)
    else:
        cfg = DQNConfig(**common)
    return replace(cfg, **overrides) if overrides else cfg


def _parse_value(text: str, default, where: str):
    if isinstance(default, bool):
        if text.lower() in ("true", "1", "yes", "on"):
            return True
        if text.lower() in ("false", "0", "no", "off"):
            return False
        raise ValueError(f"{where}: {text!r} is not a boolean (true/false)")
    if isinstance(default, tuple):
        items = [t for t in text.replace(" ", "").split(",") if t]
        kind = type(default[0]) if default else str
        try:
            return tuple(kind(t) for t in items)
        except ValueError:
            raise ValueError(f"{where}: {text!r} is not a comma-separated list") from None
    try:
        return type(default)(text)
    except ValueError:
        raise ValueError(f"{where}: {text!r} is not of type {type(default).__name__}") from None


def parse_overrides(algo: str, pairs, feeder: str = "ieee13") -> dict:
    """``["field=value", ...]`` to keyword overrides of :func:`get_config` for ``algo``, each
    value converted to the field's type (booleans ``true``/``false``, tuples comma-separated).

    Raises:
      ValueError: naming the pair that is malformed, names no field of the algorithm's config,
        or has a value of the wrong type.
    """
    cfg = get_config(algo, feeder, n_devices=6)
    out = {}
    for pair in pairs or ():
        name, sep, text = pair.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or not name:
            raise ValueError(f"config override {pair!r}: write it as field=value")
        if name not in cfg.__dataclass_fields__:
            fields = ", ".join(sorted(cfg.__dataclass_fields__))
            raise ValueError(
                f"config override {pair!r}: {type(cfg).__name__} has no field "
                f"{name!r} (fields: {fields})"
            )
        out[name] = _parse_value(text.strip(), getattr(cfg, name), f"config override {pair!r}")
    if out:
        replace(cfg, **out)  # the config's own checks (episode starts, objectives, delays)
    return out
