"""OpenDSS's load models as a per-row regime table (host side, numpy).

Every model OpenDSS's ``Load.pas`` (models 1-8) and ``Generator.pas`` (model 1) compute is,
in each of its four voltage regimes, a current ``I = v (p kp(|v|) - j q kq(|v|))`` with real
factors of the form ``kp = a + b / |v| + c / |v|^2`` (likewise ``kq``), where ``v`` is the
voltage across the row, ``p``, ``q`` its nominal powers (W, var: ``WNominal``,
``varNominal``) and ``vb`` its base voltage. The regimes, in OpenDSS's order of tests, are
``low`` (``|v| <= VL = vlow vb``), ``mid`` (``|v| <= V95 = vmin vb``), ``high``
(``|v| > V105 = vmax vb``) and ``band`` (otherwise). With ``z = 1 / vb^2`` (OpenDSS's
``Yeq = (p - j q) z``), ``m1 = (vb / vmin - VL) / (V95 - VL)``, ``m5 = (vb - VL) / (V95 - VL)``,
the "interpolated" mid regime ``L1 = (z m1, z VL (1 - m1), 0)`` (``InterpolateY95_YLow``),
``L5`` the same with ``m5`` (``InterpolateY95I_YLow``) and ``qs = varBase / varNominal`` (the
models whose Q is fixed use the element's kvar without LoadMult):

=====  ==============================  ====================  ===========  ====================
model  band (a, b, c) P / Q            mid P / Q             high P / Q   low
=====  ==============================  ====================  ===========  ====================
1      (0, 0, 1)                       L1                    z/vmax^2     z
2      (z, 0, 0)                       z                     z            z
3      P (0, 0, 1), Q (z, 0, 0)        L1                    z/vmax^2     z
4      ratio^cvrwatts / |v|^2,         L1                    z/vmax^2     z
       ratio^cvrvars / |v|^2
5      (0, z vb, 0)                    L5                    z/vmax       z
6      P (0, 0, 1), Q (0, 0, qs)       P z/vmin^2, Q qs z    same as mid  z
7      P (0, 0, 1), Q (qs z, 0, 0)     P z/vmin^2, Q qs z    same as mid  z
8      Z (z, 0, 0) + I (0, z vb, 0)    Z z + I L5 + P L1     Z z + I z/   z
       + P (0, 0, 1), weighted by                            vmax + P z/
       ZIPV[1..3] (P) / [4..6] (Q)                           vmax^2
gen 1  (0, 0, 1)                       z/vmin^2 (no VL)      z/vmax^2     (mid)
=====  ==============================  ====================  ===========  ====================

(``ratio = |v| / vb``.) Model 8 outside ``low`` is multiplied by its low-voltage drop-out
``(1 + tanh(500 (ratio - ZIPV[7]))) / 2`` where ``ZIPV[7] > 0``. Model 4's band is exact in
the ``(a, b, c)`` form for exponents 0, 1 and 2; any other exponent sets ``c = 1`` and the
row's exponent column, and the factor is ``c ratio^e / |v|^2``.

The table is one ``[R, K]`` float array (columns :data:`COLUMNS`) and a static
:class:`LoadFeatures` saying which of the optional terms any row uses, so feeders of models
1, 2 and 5 only pay for one factor per row.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "COLUMNS",
    "LOAD_MODELS",
    "MODEL_GENERATOR",
    "LoadFeatures",
    "coefficient_column",
    "lag_table",
    "regime_table",
]

#: Model code of constant-PQ generators (OpenDSS's generator model 1).
MODEL_GENERATOR = 11

#: The OpenDSS load models the table represents.
LOAD_MODELS = (1, 2, 3, 4, 5, 6, 7, 8)

#: Scalar columns of the table; the coefficients follow: ``(p, q) x (low, mid, high, band) x
#: (a, b, c)`` (:func:`coefficient_column`).
COLUMNS = ("vlow", "v95", "v105", "vbase", "sign", "exp_p", "exp_q", "cutoff")
_N_SCALAR = len(COLUMNS)
_LOW, _MID, _HIGH, _BAND = range(4)
_EXACT_EXPONENTS = (0.0, 1.0, 2.0)


class LoadFeatures(NamedTuple):
    """Which optional terms any row of a table uses (static: hashable, fixed per network).

    Attributes:
      split: some row's Q factor differs from its P factor (models 3, 4, 6, 7, 8).
      power: some model-4 row has a CVR exponent other than 0, 1, 2.
      cutoff: some model-8 row has a low-voltage drop-out (``ZIPV[7] > 0``).
    """

    split: bool = False
    power: bool = False
    cutoff: bool = False


def coefficient_column(part: int, regime: int, term: int) -> int:
    """Column of coefficient ``term`` (0 a, 1 b, 2 c) of ``part`` (0 P, 1 Q) in ``regime``
    (0 low, 1 mid, 2 high, 3 band)."""
    return _N_SCALAR + 12 * part + 3 * regime + term


def _safe(x):
    return np.where(x > 0, x, 1.0)


def _band_power(e, vb):
    """``ratio^e / |v|^2`` as ``(a, b, c, exponent)`` per row."""
    zero = np.zeros_like(vb)
    a = np.where(e == 2.0, 1.0 / (vb * vb), zero)
    b = np.where(e == 1.0, 1.0 / vb, zero)
    exact = np.isin(e, _EXACT_EXPONENTS)
    c = np.where((e == 0.0) | ~exact, 1.0, zero)
    return a, b, c, np.where(exact, 0.0, e)


def regime_table(
    *, model, vbase, vmin, vmax, vlow, sign, cvr_watts, cvr_vars, zipv, qscale
) -> tuple[np.ndarray, LoadFeatures]:
    """The ``[R, K]`` table and the :class:`LoadFeatures` of ``R`` injection rows.

    Args:
      model: [R] int, OpenDSS load model 1-8 or :data:`MODEL_GENERATOR`.
      vbase: [R] the model's base voltage (V).
      vmin, vmax, vlow: [R] Vminpu, Vmaxpu, Vlowpu.
      sign: [R] +1 draws (loads), -1 injects (generators).
      cvr_watts, cvr_vars: [R] model 4's exponents.
      zipv: [R, 7] model 8's coefficients (ZIP for P, ZIP for Q, cut-off pu).
      qscale: [R] ``varBase / varNominal`` (models 6 and 7; 1 elsewhere).
    """
    model = np.asarray(model)
    vb = np.asarray(vbase, dtype=float)
    vmin, vmax, vlow = (np.asarray(x, dtype=float) for x in (vmin, vmax, vlow))
    zipv = np.asarray(zipv, dtype=float).reshape(-1, 7)
    qscale = np.asarray(qscale, dtype=float)
    r = vb.size
    z = 1.0 / (vb * vb)
    vl, v95, v105 = vlow * vb, vmin * vb, vmax * vb
    span = _safe(v95 - vl)
    m1 = (vb / _safe(vmin) - vl) / span
    m5 = (vb - vl) / span
    zero = np.zeros(r)
    lin1 = (z * m1, z * vl * (1.0 - m1), zero)
    lin5 = (z * m5, z * vl * (1.0 - m5), zero)
    const = lambda g: (g, zero, zero)  # noqa: E731
    # coef[part][regime] = (a, b, c), each [R]; start from model 1 and override per model
    model1 = [const(z), lin1, const(z / _safe(vmax * vmax)), (zero, zero, zero + 1.0)]
    coef = [[list(t) for t in model1], [list(t) for t in model1]]
    exponents = [zero.copy(), zero.copy()]

    def put(mask, part, regime, abc):
        for k in range(3):
            coef[part][regime][k] = np.where(mask, abc[k], coef[part][regime][k])

    is_ = {m: model == m for m in (*LOAD_MODELS, MODEL_GENERATOR)}
    for part in (0, 1):
        for regime in range(4):
            put(is_[2], part, regime, const(z))
        put(is_[5], part, _MID, lin5)
        put(is_[5], part, _HIGH, const(z / _safe(vmax)))
        put(is_[5], part, _BAND, (zero, z * vb, zero))
        gen_mid = const(np.where(vmin > 0, z / _safe(vmin * vmin), 0.0))
        put(is_[MODEL_GENERATOR], part, _MID, gen_mid)
        put(is_[MODEL_GENERATOR], part, _LOW, gen_mid)
    put(is_[3], 1, _BAND, const(z))
    for part, e in ((0, np.asarray(cvr_watts, float)), (1, np.asarray(cvr_vars, float))):
        a, b, c, ex = _band_power(e, vb)
        put(is_[4], part, _BAND, (a, b, c))
        exponents[part] = np.where(is_[4], ex, 0.0)
    fixed_q = is_[6] | is_[7]
    g95 = np.where(vmin > 0, z / _safe(vmin * vmin), 0.0)
    put(fixed_q, 0, _MID, const(g95))
    put(fixed_q, 0, _HIGH, const(z / _safe(vmax * vmax)))
    put(fixed_q, 1, _MID, const(qscale * z))
    put(fixed_q, 1, _HIGH, const(qscale * z))
    put(is_[6], 1, _BAND, (zero, zero, qscale))
    put(is_[7], 1, _BAND, const(qscale * z))
    high5 = z / _safe(vmax)
    for part, (wz, wi, wp) in ((0, zipv[:, 0:3].T), (1, zipv[:, 3:6].T)):
        mid = tuple(wz * z * (k == 0) + wi * lin5[k] + wp * lin1[k] for k in range(3))
        high = const(wz * z + wi * high5 + wp * z / _safe(vmax * vmax))
        put(is_[8], part, _MID, mid)
        put(is_[8], part, _HIGH, high)
        put(is_[8], part, _BAND, (wz * z, wi * z * vb, wp))
    cutoff = np.where(is_[8], zipv[:, 6], 0.0)
    # generators have no Vlow regime
    vl = np.where(is_[MODEL_GENERATOR], 0.0, vl)
    scalars = [vl, v95, v105, vb, np.asarray(sign, float), exponents[0], exponents[1], cutoff]
    columns = scalars + [coef[p][g][k] for p in (0, 1) for g in range(4) for k in range(3)]
    table = np.stack([np.broadcast_to(c, (r,)).astype(float) for c in columns], axis=1)
    p_part = table[:, coefficient_column(0, 0, 0) : coefficient_column(1, 0, 0)]
    q_part = table[:, coefficient_column(1, 0, 0) :]
    features = LoadFeatures(
        split=bool(not np.array_equal(p_part, q_part) or np.any(exponents[0] != exponents[1])),
        power=bool(np.any(exponents[0] != 0.0) or np.any(exponents[1] != 0.0)),
        cutoff=bool(np.any(cutoff > 0.0)),
    )
    return table, features


def lag_table(n: int) -> np.ndarray:
    """``[n, K]`` rows of a constant-Z entry with ``z = 1`` (``vbase = 1``): the dense
    kernel's lagged shunts, whose admittance is in its matrices."""
    table, _ = regime_table(
        model=np.full(n, 2),
        vbase=np.ones(n),
        vmin=np.full(n, 0.95),
        vmax=np.full(n, 1.05),
        vlow=np.full(n, 0.5),
        sign=np.ones(n),
        cvr_watts=np.ones(n),
        cvr_vars=np.full(n, 2.0),
        zipv=np.zeros((n, 7)),
        qscale=np.ones(n),
    )
    return table
