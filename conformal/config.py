"""EnbPI's hyperparameters: :class:`EnbPIConfig`, static (hashable, fixes shapes).

One configuration covers the whole algorithm: the bootstrap ensemble (``n_models``,
``block_length``, ``score``), the residual windows (``window``, ``n_slots``,
``steps_per_day``) and the intervals and their online update (``alpha``, ``beta``,
``optimize_beta``, ``n_betas``, ``update_every``). :func:`conformal.make_enbpi` closes over one.
"""

from __future__ import annotations

from dataclasses import dataclass

from conformal.window import min_scores

__all__ = ["EnbPIConfig"]


@dataclass(frozen=True)
class EnbPIConfig:
    """EnbPI hyperparameters (static: hashable, fixes shapes).

    Attributes:
      n_models: bootstrap models ``B``.
      block_length: bootstrap block length (rows).
      alpha: miscoverage; intervals aim at ``1 - alpha`` coverage.
      window: residual window length ``T`` (per slot when ``n_slots > 1``); ``None`` keeps every
        training residual (MAPIE's choice).
      n_slots: ``1`` for one window; ``S > 1`` for one window per block of the day.
      steps_per_day: time-of-day phases per day (48 at 30 minutes); slots split them equally.
      score: ``"absolute"`` (symmetric intervals) or ``"signed"`` (asymmetric).
      beta: lower-tail mass of signed intervals; ``None`` means ``alpha / 2``.
      optimize_beta: signed only: pick ``beta`` minimising the width at every step.
      n_betas: size of the ``beta`` search grid (MAPIE: 100).
      update_every: ``s``, steps between window updates.
    """

    n_models: int = 20
    block_length: int = 48
    alpha: float = 0.05
    window: int | None = 672
    n_slots: int = 1
    steps_per_day: int = 48
    score: str = "absolute"
    beta: float | None = None
    optimize_beta: bool = False
    n_betas: int = 100
    update_every: int = 1

    def __post_init__(self):
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f"alpha must lie in (0, 1), got {self.alpha}")
        if self.score not in ("absolute", "signed"):
            raise ValueError(f"score must be 'absolute' or 'signed', got {self.score!r}")
        if self.optimize_beta and self.score != "signed":
            raise ValueError("optimize_beta needs score='signed' (symmetric scores have no beta)")
        if self.beta is not None and not 0.0 <= self.beta <= self.alpha:
            raise ValueError(f"beta must lie in [0, alpha], got {self.beta}")
        for name in (
            "n_models",
            "block_length",
            "n_slots",
            "steps_per_day",
            "update_every",
            "n_betas",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.window is not None and self.window < 1:
            raise ValueError(f"window must be >= 1 or None, got {self.window}")
        if self.n_slots > self.steps_per_day:
            raise ValueError(
                f"n_slots ({self.n_slots}) cannot exceed steps_per_day ({self.steps_per_day})"
            )

    def slot_of(self, phase):
        """Window index of time-of-day phase(s) ``phase`` (NumPy or JAX ints)."""
        return (phase % self.steps_per_day) * self.n_slots // self.steps_per_day

    @property
    def min_window(self) -> int:
        """Fewest scores a window needs for a finite interval at this ``alpha``."""
        if self.score == "absolute":
            return min_scores(1.0 - self.alpha)
        beta = self.alpha / 2 if self.beta is None else self.beta
        return max(min_scores(1.0 - self.alpha + beta), min_scores(1.0 - beta))
