"""Voltage-dependent injections: OpenDSS's load models 1-8 and constant-PQ generators.

Every row draws ``I = sign v (p kp(|v|) - j q kq(|v|))`` with real factors ``kp``, ``kq``,
where ``v`` is the voltage across the row (line-to-neutral for wye, line-to-line for delta and
two-node loads), ``p``, ``q`` its nominal powers (W, var) and ``sign`` +1 for loads (current
drawn from ``node_a``) and -1 for generators. In each regime a factor is
``a + b / |v| + c / |v|^2`` with per-row constants, so one reciprocal per row serves every
model; the constants, the regime thresholds and the optional terms (model 4's CVR powers,
model 8's low-voltage drop-out) come from the host-side table of
:mod:`powerflow.load_models`, whose docstring lists them model by model, as OpenDSS's
``Load.pas`` and ``Generator.pas`` compute them. Shapes: ``[R, ...]`` per injection row,
other axes (the batch) broadcast; the table is ``[R, K]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from powerflow.load_models import (
    COLUMNS,
    MODEL_GENERATOR,
    LoadFeatures,
    coefficient_column,
)

__all__ = ["MODEL_GENERATOR", "factors", "row_current_parts", "row_currents"]

_VLOW, _V95, _V105, _VBASE, _SIGN, _EXP_P, _EXP_Q, _CUTOFF = range(len(COLUMNS))
#: Steepness of model 8's drop-out, ``Load.pas``'s ``500 (|v| / vb - ZIPV[7])``.
_CUTOFF_SLOPE = 500.0


def _safe(x):
    return jnp.where(x > 0, x, 1.0)


def factors(vmag, table, features: LoadFeatures):
    """``(kp, kq)``, each ``[R, ...]``: the real factors of every row at ``|v|`` (sign
    included).

    Args:
      vmag: [R, ...] voltage magnitude across each row (V).
      table: [R, K] the rows' table (:func:`powerflow.load_models.regime_table`).
      features: which optional terms the table uses.
    """
    shape = (-1,) + (1,) * (vmag.ndim - 1)
    col = lambda k: table[:, k].reshape(shape)  # noqa: E731
    low = vmag <= col(_VLOW)
    mid = vmag <= col(_V95)
    high = vmag > col(_V105)
    inv = 1.0 / _safe(vmag)

    def pick(part, term):
        c = lambda g: col(coefficient_column(part, g, term))  # noqa: E731
        return jnp.where(low, c(0), jnp.where(mid, c(1), jnp.where(high, c(2), c(3))))

    def factor(part, exponent):
        c = pick(part, 2)
        if features.power:
            band = jnp.logical_not(low | mid | high)
            ratio = jnp.where(vmag > 0, vmag, col(_VBASE)) / col(_VBASE)
            c = c * jnp.where(band, jnp.power(ratio, col(exponent)), 1.0)
        return pick(part, 0) + inv * (pick(part, 1) + inv * c)

    kp = factor(0, _EXP_P)
    kq = factor(1, _EXP_Q) if features.split else kp
    scale = col(_SIGN)
    if features.cutoff:
        cut = col(_CUTOFF)
        drop = 0.5 * (1.0 + jnp.tanh(_CUTOFF_SLOPE * (vmag / col(_VBASE) - cut)))
        scale = scale * jnp.where(low | (cut <= 0), 1.0, drop)
    return kp * scale, kq * scale


def row_currents(v, p, q, table, features: LoadFeatures):
    """Current drawn through each injection row (A, complex; generators give negative draw).

    Args:
      v: [R, ...] complex voltage across the row (V).
      p, q: [R, ...] the row's nominal active and reactive power (W, var): consumed for loads,
        produced for generators.
      table, features: the rows' table [R, K] and its :class:`LoadFeatures`.
    """
    return jax.lax.complex(*row_current_parts(jnp.real(v), jnp.imag(v), p, q, table, features))


def row_current_parts(re, im, p, q, table, features: LoadFeatures):
    """:func:`row_currents` on real and imaginary parts: ``(Re I, Im I)`` from ``(Re v, Im v)``
    (the dense kernel iterates in real arithmetic)."""
    vmag = jnp.sqrt(re * re + im * im)
    kp, kq = factors(vmag, table, features)
    # v (p kp - j q kq) = (re + j im)(p kp - j q kq)
    pp, qq = p * kp, q * kq
    return pp * re + qq * im, pp * im - qq * re
