"""Voltage-dependent injections: OpenDSS's load models 1, 2, 5 and constant-PQ generators.

Every model is written as ``I = sign * conj(S) * v * kappa(|v|)`` with a *real* factor
``kappa``, where ``v`` is the voltage across the element's phase (line-to-neutral for wye,
line-to-line for delta and two-node loads), ``S = P + jQ`` the phase's nominal power (W, var)
and ``sign`` +1 for loads (current drawn from ``node_a``) and -1 for generators. With
``vb`` the model's base voltage, ``VL = vlow vb``, ``V95 = vmin vb``, ``V105 = vmax vb`` and
``z = 1 / vb^2`` (OpenDSS's ``Yeq = conj(S) / vb^2``), as OpenDSS's ``Load.pas`` and
``Generator.pas`` compute them:

=====================  ===========  ===================================  ============  ==========
model                  |v| <= VL    VL < |v| <= V95                      |v| > V105    otherwise
=====================  ===========  ===================================  ============  ==========
1 constant PQ          z            z (VL + m (|v| - VL)) / |v|,         z / vmax^2    1 / |v|^2
                                    m = (vb / vmin - VL) / (V95 - VL)
2 constant Z           z            z                                    z             z
5 constant |I|         z            z (VL + m (|v| - VL)) / |v|,         z / vmax      z vb / |v|
                                    m = (vb - VL) / (V95 - VL)
generator, model 1     (V95 row)    z / vmin^2 (for all |v| <= V95)      z / vmax^2    1 / |v|^2
=====================  ===========  ===================================  ============  ==========

so each model is continuous in ``|v|``. Every regime is ``a + b / |v| + c / |v|^2`` with
per-row constants, so one reciprocal per element serves them all. Shapes: ``[R, ...]`` per
injection row, other axes (the batch) broadcast.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["MODEL_GENERATOR", "kappa", "row_current_parts", "row_currents"]

#: Model code of constant-PQ generators in :attr:`powerflow.Network.row_model`.
MODEL_GENERATOR = 11


def _safe(x):
    return jnp.where(x > 0, x, 1.0)


def _regime_coefficients(vbase, vmin, vmax, vlow, model):
    """Per row: thresholds (VL, V95, V105) and ``(a, b, c)`` of ``a + b/|v| + c/|v|^2`` in
    each regime (low, mid, high, band)."""
    z = 1.0 / (vbase * vbase)
    vl, v95, v105 = vlow * vbase, vmin * vbase, vmax * vbase
    span = _safe(v95 - vl)
    zero = jnp.zeros_like(z)
    model = jnp.asarray(model)
    is1, is2, is5 = model == 1, model == 2, model == 5
    gen = jnp.logical_not(is1 | is2 | is5)
    # slope of |I| / |Yeq vb| in the VL..V95 band: z (VL + m (|v| - VL)) / |v|
    m1 = (vbase / _safe(vmin) - vl) / span
    m5 = (vbase - vl) / span
    m = jnp.where(is1, m1, m5)
    low = (jnp.where(gen, z / _safe(vmin * vmin), z), zero, zero)
    mid_lin = (z * m, z * (vl - m * vl), zero)
    mid = tuple(jnp.where(is2 | gen, lo, ml) for lo, ml in zip(low, mid_lin, strict=True))
    high = (jnp.where(is5, z / _safe(vmax), jnp.where(is2, z, z / _safe(vmax * vmax))), zero, zero)
    band = (
        jnp.where(is2, z, zero),
        jnp.where(is5, z * vbase, zero),
        jnp.where(is1 | gen, 1.0 + zero, zero),
    )
    # constant Z (model 2) has one regime; generators have no Vlow regime
    vl = jnp.where(gen, zero, vl)
    return vl, v95, v105, low, mid, high, band


def kappa(vmag, vbase, vmin, vmax, vlow, model):
    """The real factor ``kappa(|v|)`` of every row (see the module table).

    Args:
      vmag: [R, ...] voltage magnitude across each row (V).
      vbase, vmin, vmax, vlow, model: [R, 1...] row constants (V, pu, pu, pu, code).
    """
    vl, v95, v105, low, mid, high, band = _regime_coefficients(vbase, vmin, vmax, vlow, model)
    inv = 1.0 / _safe(vmag)
    pick = lambda k: jnp.where(  # noqa: E731
        vmag <= vl, low[k], jnp.where(vmag <= v95, mid[k], jnp.where(vmag > v105, high[k], band[k]))
    )
    return pick(0) + inv * (pick(1) + inv * pick(2))


def row_currents(v, p, q, vbase, vmin, vmax, vlow, model, sign):
    """Current drawn through each injection row (A, complex; generators give negative draw).

    Args:
      v: [R, ...] complex voltage across the row (V).
      p, q: [R, ...] the row's nominal active and reactive power (W, var): consumed for loads,
        produced for generators.
      vbase, vmin, vmax, vlow, model, sign: row constants broadcasting against ``v``.
    """
    return jax.lax.complex(
        *row_current_parts(jnp.real(v), jnp.imag(v), p, q, vbase, vmin, vmax, vlow, model, sign)
    )


def row_current_parts(re, im, p, q, vbase, vmin, vmax, vlow, model, sign):
    """:func:`row_currents` on real and imaginary parts: ``(Re I, Im I)`` from ``(Re v, Im v)``
    (the dense kernel iterates in real arithmetic)."""
    vmag = jnp.sqrt(re * re + im * im)
    k = sign * kappa(vmag, vbase, vmin, vmax, vlow, model)
    # conj(S) v = (p - jq)(re + j im)
    return k * (p * re + q * im), k * (p * im - q * re)
