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
5 constant |I|         z            (VL + m (|v| - VL)) / (|v| vb^2),    z / vmax      1 / (|v| vb)
                                    m = (vb - VL) / (V95 - VL)
generator, model 1     (V95 row)    z / vmin^2 (for all |v| <= V95)      z / vmax^2    1 / |v|^2
=====================  ===========  ===================================  ============  ==========

so each model is continuous in ``|v|``. Shapes: ``[R, ...]`` per injection row, trailing axes
(the batch) broadcast.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["MODEL_GENERATOR", "kappa", "row_currents"]

#: Model code of constant-PQ generators in :attr:`powerflow.Network.row_model`.
MODEL_GENERATOR = 11


def _safe(x):
    return jnp.where(x > 0, x, 1.0)


def kappa(vmag, vbase, vmin, vmax, vlow, model):
    """The real factor ``kappa(|v|)`` of every row (see the module table).

    Args:
      vmag: [R, ...] voltage magnitude across each row (V).
      vbase, vmin, vmax, vlow, model: [R, 1...] row constants (V, pu, pu, pu, code).
    """
    z = 1.0 / (vbase * vbase)
    vl = vlow * vbase
    v95 = vmin * vbase
    v105 = vmax * vbase
    m = _safe(vmag)
    span = _safe(v95 - vl)
    pq = 1.0 / (m * m)
    low1 = z * (vl + (vbase / _safe(vmin) - vl) * (vmag - vl) / span) / m
    load1 = jnp.where(
        vmag <= vl,
        z,
        jnp.where(vmag <= v95, low1, jnp.where(vmag > v105, z / _safe(vmax * vmax), pq)),
    )
    low5 = (vl + (vbase - vl) * (vmag - vl) / span) / (m * vbase * vbase)
    load5 = jnp.where(
        vmag <= vl,
        z,
        jnp.where(vmag <= v95, low5, jnp.where(vmag > v105, z / _safe(vmax), 1.0 / (m * vbase))),
    )
    gen = jnp.where(
        vmag <= v95, z / _safe(vmin * vmin), jnp.where(vmag > v105, z / _safe(vmax * vmax), pq)
    )
    return jnp.where(
        model == 1,
        load1,
        jnp.where(model == 2, z, jnp.where(model == 5, load5, gen)),
    )


def row_currents(v, p, q, vbase, vmin, vmax, vlow, model, sign):
    """Current drawn through each injection row (A, complex; generators give negative draw).

    Args:
      v: [R, ...] complex voltage across the row (V).
      p, q: [R, ...] the row's nominal active and reactive power (W, var): consumed for loads,
        produced for generators.
      vbase, vmin, vmax, vlow, model, sign: [R, 1...] row constants.
    """
    vmag = jnp.abs(v)
    k = kappa(vmag, vbase, vmin, vmax, vlow, model)
    return (sign * k) * ((p - 1j * q) * v)
