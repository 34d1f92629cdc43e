"""The contract between the data and its users (the environment, the historical dataset, the
MICP baseline): a case's series with forecasts and bounds, :class:`CaseSeries`, and its
:class:`Split` into history, training and test.

Built from profiles with EnbPI intervals by :func:`jaxvvo.data.build_case_series`, or synthetic
by :func:`jaxvvo.data.synthetic_series`."""

from __future__ import annotations

from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["CaseSeries", "Split"]


class Split(NamedTuple):
    """``[start, stop)`` index ranges on a :class:`CaseSeries` time axis."""

    history: tuple[int, int]
    train: tuple[int, int]
    test: tuple[int, int]


@flax.struct.dataclass
class CaseSeries:
    """A case's load and PV series with forecasts and EnbPI bounds (a JAX pytree).

    Stored factorised: ``K`` distinct load series and ``P`` distinct PV series, each load and PV
    unit an index into them plus a scale. The arrays of the contract (DESIGN.md) are
    properties, ``[T, L]`` for loads and ``[T, G]`` for PV: ``load_kw``, ``load_kvar``,
    ``pv_kw`` (actual) and ``*_hat`` (forecast, issued before the step), ``*_lo``, ``*_hi``
    (EnbPI bounds at ``1 - alpha``), in ``OpenDSSCase.loads`` and case PV order. History and
    training steps carry leave-one-out (or, ``train_forecasts="rolling"``, rolling-origin online)
    forecasts and intervals, test steps the online ones.
    Static metadata (names, split, time axis) is not a pytree leaf, so the whole object can be
    passed to ``jax.jit``.

    Attributes:
      profile, profile_hat, profile_lo, profile_hi: [T, K] load series (mean 1).
      load_profile: [L] int index of each load's series.
      load_kw_base, load_kvar_base: [L] kW and kvar at series value 1.
      pv, pv_hat, pv_lo, pv_hi: [T, P] PV series (per unit of capacity).
      pv_profile: [G] int index of each PV unit's series.
      pv_kw_rated: [G] installed kW.
      split: index ranges of history, training and test.
      time0: first timestamp (ISO, UTC); step_minutes: sampling step.
      load_names, load_buses, pv_names: element names; profile_names, pv_profile_names: the
        series' names; source: the data; models: the load and PV model keys.
      train_forecasts: what the training rows carry: ``"loo"`` (leave-one-out forecasts of
        the models fitted on history and training) or ``"rolling"`` (online forecasts of the
        models fitted on the history alone, made as the test's are).
    """

    profile: np.ndarray
    profile_hat: np.ndarray
    profile_lo: np.ndarray
    profile_hi: np.ndarray
    load_profile: np.ndarray
    load_kw_base: np.ndarray
    load_kvar_base: np.ndarray
    pv: np.ndarray
    pv_hat: np.ndarray
    pv_lo: np.ndarray
    pv_hi: np.ndarray
    pv_profile: np.ndarray
    pv_kw_rated: np.ndarray
    split: Split = flax.struct.field(pytree_node=False)
    time0: str = flax.struct.field(pytree_node=False)
    step_minutes: int = flax.struct.field(pytree_node=False)
    load_names: tuple[str, ...] = flax.struct.field(pytree_node=False)
    load_buses: tuple[str, ...] = flax.struct.field(pytree_node=False)
    pv_names: tuple[str, ...] = flax.struct.field(pytree_node=False)
    profile_names: tuple[str, ...] = flax.struct.field(pytree_node=False)
    pv_profile_names: tuple[str, ...] = flax.struct.field(pytree_node=False)
    source: str = flax.struct.field(pytree_node=False)
    models: tuple[str, str] = flax.struct.field(pytree_node=False)
    train_forecasts: str = flax.struct.field(pytree_node=False, default="loo")

    # ---- time
    @property
    def n_steps(self) -> int:
        return int(self.profile.shape[0])

    @property
    def time(self) -> np.ndarray:
        """[T] ``datetime64[ns]`` UTC."""
        step = np.timedelta64(self.step_minutes, "m")
        return (np.datetime64(self.time0) + step * np.arange(self.n_steps)).astype("datetime64[ns]")

    @property
    def hours(self) -> np.ndarray:
        """[T] float hours since the first step."""
        time = self.time
        return np.asarray((time - time[0]) / np.timedelta64(1, "h"), dtype=float)

    @property
    def step_of_week(self) -> np.ndarray:
        """[T] index of each step within its UTC, Monday-based week."""
        week0 = np.datetime64("1970-01-05T00:00", "ns")
        step = np.timedelta64(self.step_minutes, "m")
        per_week = int(np.timedelta64(7, "D") / step)
        return (((self.time - week0) // step) % per_week).astype(np.int64)

    # ---- loads
    def _load(self, series, base):
        return series[:, self.load_profile] * base[None, :]

    def _load_bounds(self, lo, hi, base):
        # A negative snapshot kvar (a capacitive load) swaps the bounds.
        xp = jnp if isinstance(lo, jax.Array) or isinstance(base, jax.Array) else np
        neg = (base < 0)[None, :]
        lo, hi = lo[:, self.load_profile], hi[:, self.load_profile]
        low = xp.where(neg, hi, lo) * base[None, :]
        high = xp.where(neg, lo, hi) * base[None, :]
        return low, high

    @property
    def load_kw(self):
        return self._load(self.profile, self.load_kw_base)

    @property
    def load_kw_hat(self):
        return self._load(self.profile_hat, self.load_kw_base)

    @property
    def load_kw_lo(self):
        return self._load_bounds(self.profile_lo, self.profile_hi, self.load_kw_base)[0]

    @property
    def load_kw_hi(self):
        return self._load_bounds(self.profile_lo, self.profile_hi, self.load_kw_base)[1]

    @property
    def load_kvar(self):
        return self._load(self.profile, self.load_kvar_base)

    @property
    def load_kvar_hat(self):
        return self._load(self.profile_hat, self.load_kvar_base)

    @property
    def load_kvar_lo(self):
        return self._load_bounds(self.profile_lo, self.profile_hi, self.load_kvar_base)[0]

    @property
    def load_kvar_hi(self):
        return self._load_bounds(self.profile_lo, self.profile_hi, self.load_kvar_base)[1]

    # ---- PV
    def _pv(self, series):
        return series[:, self.pv_profile] * self.pv_kw_rated[None, :]

    @property
    def pv_kw(self):
        return self._pv(self.pv)

    @property
    def pv_kw_hat(self):
        return self._pv(self.pv_hat)

    @property
    def pv_kw_lo(self):
        return self._pv(self.pv_lo)

    @property
    def pv_kw_hi(self):
        return self._pv(self.pv_hi)

    def split_slice(self, part: str) -> slice:
        """``slice`` of ``"history"``, ``"train"`` or ``"test"``."""
        a, b = getattr(self.split, part)
        return slice(a, b)
