"""PVSystem and Storage elements: their snapshot output as OpenDSS computes it from their inputs.

Both are inverters that OpenDSS's default model 1 solves as a generator: constant kW/kvar while
the voltage across each phase is within ``Vminpu..Vmaxpu`` (of ``kV / sqrt(3)`` for 2- and
3-phase, ``kV`` for 1-phase) and the admittance ``(P - jQ) / VBase^2`` divided by ``Vminpu^2``
below (``Vmaxpu^2`` above) outside it, without a Vlow regime; the power flow therefore gives them
rows of :data:`powerflow.load_models.MODEL_GENERATOR` at the output computed here (host side,
kW and kvar of the whole element):

* **PVSystem** (``PVSystem.pas``, snapshot: no loadshape): the panel gives ``Irradiance * Pmpp *
  T`` (``T`` the ``P-TCurve`` at ``Temperature``, 1 without one); the inverter is off below
  ``%CutOut`` of kVA (it starts on; ``%CutIn`` below ``%CutOut`` with the panel between them is
  refused, as OpenDSS's state would flip at each evaluation); on, it delivers the panel power
  times ``EffCurve`` (at ``panel / kVA``, 1 without one), at most ``Pmpp * %Pmpp``. Its kvar is
  ``kW tan(acos(pf))`` (sign of pf) or the ``kvar`` set-point, within ``kvarMax`` (producing)
  and ``kvarMaxAbs`` (absorbing), zero when the inverter is off and ``VarFollowInverter``;
  beyond ``kVA`` the kW is backed off (``WattPriority=no``, the default) or the kvar.
* **Storage** (``Storage.pas``): discharging gives ``kWrated * %Discharge``, charging draws
  ``kWrated * %Charge`` and idling draws ``kWrated * %IdlingkW`` (all constant PQ); its kvar
  follows pf or the ``kvar`` set-point with the same limits as a PVSystem.

What OpenDSS would compute differently (InvControl or StorageController acting, a dispatch mode
that follows a loadshape or a price, ``%PminNoVars``, ``PFPriority``, ``Balanced``,
``LimitCurrent``, a user or dynamic model, delta connections other than 3-phase, model 2 or 3)
raises :class:`~powerflow.elements.UnsupportedElementError` naming the element and the property;
and every output computed here is checked against the one OpenDSS holds for the compiled circuit
(a mismatch is refused, naming both), so nothing is solved at a power OpenDSS does not inject.
"""

from __future__ import annotations

import math

import numpy as np

from powerflow.elements import UnsupportedElementError

__all__ = ["CONTROLLERS", "inverter_output"]

#: Control classes that would change an inverter's output; the power flow does not run them.
CONTROLLERS = ("invcontrol", "storagecontroller", "expcontrol")

#: Relative agreement asked of a computed output against OpenDSS's own.
_AGREE = 1e-9


def _prop(dss, full: str, name: str) -> str:
    dss.Text.Command(f"? {full}.{name}")
    return dss.Text.Result().strip()


def _num(dss, full: str, name: str) -> float:
    text = _prop(dss, full, name)
    try:
        return float(text) if text else 0.0
    except ValueError:
        raise UnsupportedElementError(f"{full}: {name}={text!r} is not a number") from None


def _yes(dss, full: str, name: str) -> bool:
    return _prop(dss, full, name).lower() in ("yes", "true", "y", "t")


def _curve(dss, full: str, name: str, x: float) -> float:
    """``XYCurve.GetYValue``: linear between points, the end segments extrapolated."""
    curve = _prop(dss, full, name)
    if not curve:
        return 1.0
    dss.XYCurves.Name(curve)
    xs = np.asarray(dss.XYCurves.XArray(), dtype=float)
    ys = np.asarray(dss.XYCurves.YArray(), dtype=float)
    if xs.size == 1:
        return float(ys[0])
    k = int(np.clip(np.searchsorted(xs, x, side="right"), 1, xs.size - 1))
    x0, x1, y0, y1 = xs[k - 1], xs[k], ys[k - 1], ys[k]
    return float(y0 + (x - x0) * (y1 - y0) / (x1 - x0)) if x1 != x0 else float(y1)


def _refuse_options(dss, full: str) -> None:
    model = int(_num(dss, full, "model"))
    if model != 1:
        kind = {2: "constant impedance", 3: "a user-written model"}.get(model, "unknown")
        raise UnsupportedElementError(
            f"{full}: model={model} ({kind}) is not supported; model=1 (constant kW/kvar "
            "within Vminpu..Vmaxpu) is"
        )
    for flag in ("Balanced", "LimitCurrent"):
        if _yes(dss, full, flag):
            raise UnsupportedElementError(f"{full}: {flag}=yes is not supported")
    for name in ("%PMinNoVars", "%PMinkvarMax"):
        if _num(dss, full, name) > 0.0:
            raise UnsupportedElementError(f"{full}: {name} > 0 is not supported")
    if _yes(dss, full, "PFPriority"):
        raise UnsupportedElementError(f"{full}: PFPriority=yes is not supported")
    if _prop(dss, full, "UserModel"):
        raise UnsupportedElementError(f"{full}: a UserModel is not supported")
    dss.Circuit.SetActiveElement(full)
    phases = int(dss.CktElement.NumPhases())
    if _prop(dss, full, "conn").lower().startswith("d") and phases != 3:
        raise UnsupportedElementError(
            f"{full}: a {phases}-phase delta connection is not supported (3-phase delta and "
            "wye are)"
        )


def _reactive(*, kw, kvar_set, pf, pf_mode, kvar_max, kvar_max_abs, kva, watt_priority):
    """(kW, kvar) after the kvar limits and the kVA rating, as ``ComputeInverterPower``."""
    if pf_mode:
        kvar = 0.0 if pf == 1.0 else kw * math.sqrt(1.0 / (pf * pf) - 1.0) * math.copysign(1, pf)
    else:
        kvar = kvar_set
    limit = kvar_max if kvar >= 0 else kvar_max_abs
    if abs(kvar) > limit:
        kvar = math.copysign(limit, kvar)
    if math.hypot(kw, kvar) > kva:
        if watt_priority:
            if abs(kw) > kva:
                kw, kvar = math.copysign(kva, kw), 0.0
            else:
                kvar = math.copysign(math.sqrt(kva * kva - kw * kw), kvar)
        elif abs(kvar) > kva:
            kw, kvar = 0.0, math.copysign(kva, kvar)
        else:
            kw = math.copysign(math.sqrt(kva * kva - kvar * kvar), kw)
    return kw, kvar


def _pvsystem(dss, full: str) -> tuple[float, float, float, float]:
    """(kW, kvar) computed, and OpenDSS's (kW, kvar)."""
    kva = _num(dss, full, "kVA")
    pmpp = _num(dss, full, "Pmpp")
    temp = _curve(dss, full, "P-TCurve", _num(dss, full, "Temperature"))
    panel = _num(dss, full, "Irradiance") * pmpp * temp
    cut_in, cut_out = (_num(dss, full, n) * kva / 100.0 for n in ("%CutIn", "%CutOut"))
    if cut_in < cut_out and cut_in <= panel < cut_out:
        raise UnsupportedElementError(
            f"{full}: %CutIn below %CutOut with the panel's {panel:g} kW between them (the "
            "inverter's state would flip at every evaluation)"
        )
    on = panel >= cut_out
    kw = 0.0
    if on:
        eff = _curve(dss, full, "EffCurve", panel / kva)
        kw = min(panel * eff, pmpp * _num(dss, full, "%Pmpp") / 100.0)
    kw, kvar = _element_reactive(dss, full, kw, kva)
    if not on and _yes(dss, full, "VarFollowInverter"):
        kvar = 0.0
    dss.PVsystems.Name(full.split(".", 1)[1])
    return kw, kvar, float(dss.PVsystems.kW()), float(dss.PVsystems.kvar())


def _element_reactive(dss, full: str, kw: float, kva: float) -> tuple[float, float]:
    """:func:`_reactive` with the element's own PF, kvar, kvarMax, kvarMaxAbs, WattPriority."""
    pf = _num(dss, full, "PF")
    kvar_set = _num(dss, full, "kvar")
    return _reactive(
        kw=kw,
        kvar_set=kvar_set,
        pf=pf,
        pf_mode=pf != 1.0 or kvar_set == 0.0,
        kvar_max=_num(dss, full, "kvarMax"),
        kvar_max_abs=_num(dss, full, "kvarMaxAbs"),
        kva=kva,
        watt_priority=_yes(dss, full, "WattPriority"),
    )


def _storage(dss, full: str) -> tuple[float, float, float, float]:
    mode = _prop(dss, full, "DispMode").lower()
    if mode not in ("default", "external"):
        raise UnsupportedElementError(
            f"{full}: DispMode={mode} is not supported (the dispatch would follow a "
            "loadshape, the load level or a price); set State with DispMode=default"
        )
    rated = _num(dss, full, "kWRated")
    state = _prop(dss, full, "State").lower()
    pct = {"discharging": "%Discharge", "charging": "%Charge", "idling": "%IdlingkW"}
    if state not in pct:
        raise UnsupportedElementError(f"{full}: State={state!r} is not supported")
    kw = rated * _num(dss, full, pct[state]) / 100.0
    kw = kw if state == "discharging" else -kw
    kw, kvar = _element_reactive(dss, full, kw, _num(dss, full, "kVA"))
    return kw, kvar, _num(dss, full, "kW"), _num(dss, full, "kvar")


def inverter_output(dss, full: str) -> tuple[float, float]:
    """(kW, kvar) a PVSystem or Storage element injects in snapshot (storage charging and
    idling inject negative kW).

    Args:
      dss: an ``opendssdirect`` context holding the compiled, solved circuit.
      full: ``"pvsystem.name"`` or ``"storage.name"``.

    Raises:
      UnsupportedElementError: an option the power flow does not model, or an output that
        differs from OpenDSS's own.
    """
    _refuse_options(dss, full)
    cls = full.split(".", 1)[0].lower()
    kw, kvar, dss_kw, dss_kvar = (_pvsystem if cls == "pvsystem" else _storage)(dss, full)
    scale = max(1.0, abs(dss_kw), abs(dss_kvar))
    if abs(kw - dss_kw) > _AGREE * scale or abs(kvar - dss_kvar) > _AGREE * scale:
        raise UnsupportedElementError(
            f"{full}: its output computed from its inputs ({kw:.9g} kW, {kvar:.9g} kvar) is "
            f"not what OpenDSS holds ({dss_kw:.9g} kW, {dss_kvar:.9g} kvar); an option of "
            "this element is not modelled"
        )
    return kw, kvar
