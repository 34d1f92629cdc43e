"""The uncertainty set of each half-hour: every load's and PV unit's EnbPI interval, budgeted.

The physics adversary (:mod:`jaxvvo.env.adversary`) moves the injections of one half-hour inside
a box: every load element's kW and kvar and every PV unit's kW between the case series' EnbPI
bounds (``load_kw_lo/hi``, ``load_kvar_lo/hi``, ``pv_kw_lo/hi``, alpha 0.05), shrunk toward the
forecast (``*_hat``) by the budget ``shrink`` rho in (0, 1]::

    lo' = hat + rho (lo - hat),    hi' = hat + rho (hi - hat)

Every series at its own 95 % bound at once is far wider than a 95 % joint set; rho < 1 is the
budget that trades that conservatism against cost (Bertsimas and Sim's scaled box). The box's
bounds are ordered (``lo' <= hat <= hi'`` where the interval holds its centre, which EnbPI's
does) and PV is never below 0.

Injections are flat vectors ``x[2 L + G]``: the ``L`` loads' kW (:attr:`OpenDSSCase.loads`
order), then their kvar, then the ``G`` PV units' kW (case order); :func:`split_flat` and
:func:`flat` convert. Inverter kvar is not in the set: it follows the action's Q fraction at the
scenario's PV (Eq. 5).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["UncertaintySet", "flat", "series_field", "set_row", "split_flat", "uncertainty_set"]

_FIELDS = ("load_kw", "load_kvar", "pv_kw")


class UncertaintySet(NamedTuple):
    """The per-half-hour boxes of one split (a pytree of arrays; rows as in
    :class:`~jaxvvo.env.obs.EnvSeries`), or one row of them (leading axis dropped).

    Attributes:
      lo, hi: [T, 2 L + G] the box's bounds (kW, kvar, kW; flat layout of the module).
      hat: [T, 2 L + G] the forecast (clipped into the box), the centre the budget shrinks
        toward.
    """

    lo: jax.Array
    hi: jax.Array
    hat: jax.Array


def series_field(data, name: str, where: str) -> np.ndarray:
    """Field ``name`` of a case series as a float array; a ValueError naming the series
    (``where``) and the field where it is missing."""
    value = getattr(data, name, None)
    if value is None:
        raise ValueError(f"{where}: the series has no field {name!r}")
    return np.asarray(value, dtype=float)


def uncertainty_set(
    data, rows: tuple[int, int] | slice, *, shrink: float = 1.0, dtype=None, where: str = "series"
) -> UncertaintySet:
    """The boxes of rows ``rows`` (a half-open ``(a, b)`` pair or a slice) of a case series.

    Args:
      data: a ``CaseSeries`` (or anything with its ``*_hat``, ``*_lo``, ``*_hi`` fields).
      shrink: the budget rho in (0, 1] (1: the EnbPI intervals themselves).
      dtype: float dtype of the arrays (default: JAX's default float).
      where: names the series in errors.

    Raises:
      ValueError: ``shrink`` outside (0, 1], a field missing, or an upper bound below a lower
        one (naming the field and the first row).
    """
    if not 0.0 < float(shrink) <= 1.0:
        raise ValueError(f"the uncertainty set's shrink must be in (0, 1], got {shrink}")
    sel = rows if isinstance(rows, slice) else slice(int(rows[0]), int(rows[1]))
    parts = {"lo": [], "hi": [], "hat": []}
    for name in _FIELDS:
        hat = series_field(data, f"{name}_hat", where)[sel]
        lo = series_field(data, f"{name}_lo", where)[sel]
        hi = series_field(data, f"{name}_hi", where)[sel]
        bad = np.argwhere(hi < lo)
        if bad.size:
            t, j = bad[0]
            raise ValueError(
                f"{where}: {name}_hi < {name}_lo at row {sel.start or 0} + {t}, column {j}"
            )
        lo_s = hat + shrink * (lo - hat)
        hi_s = hat + shrink * (hi - hat)
        lo_s, hi_s = np.minimum(lo_s, hi_s), np.maximum(lo_s, hi_s)
        if name == "pv_kw":
            lo_s, hi_s, hat = np.maximum(lo_s, 0.0), np.maximum(hi_s, 0.0), np.maximum(hat, 0.0)
        parts["lo"].append(lo_s)
        parts["hi"].append(hi_s)
        parts["hat"].append(np.clip(hat, lo_s, hi_s))
    f = dtype or jnp.result_type(float)
    return UncertaintySet(
        **{k: jnp.asarray(np.concatenate(v, axis=-1), dtype=f) for k, v in parts.items()}
    )


def set_row(uset: UncertaintySet, t) -> UncertaintySet:
    """Row ``t`` of a set (traced ``t`` allowed)."""
    return jax.tree_util.tree_map(lambda a: a[t], uset)


def flat(load_kw, load_kvar, pv_kw) -> jax.Array:
    """``[..., 2 L + G]`` of the injection blocks ``[..., L]``, ``[..., L]``, ``[..., G]``."""
    return jnp.concatenate([load_kw, load_kvar, pv_kw], axis=-1)


def split_flat(x, n_loads: int):
    """``(load_kw[..., L], load_kvar[..., L], pv_kw[..., G])`` of a flat ``x[..., 2 L + G]``."""
    return x[..., :n_loads], x[..., n_loads : 2 * n_loads], x[..., 2 * n_loads :]
