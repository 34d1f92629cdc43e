"""Injection rows: loads and generators as OpenDSS models them, one row per phase branch.

A load or generator element becomes one row per phase: a current drawn from ``node_a`` to
``node_b`` at the voltage between them, with the model's base voltage (kV/sqrt(3) for 2- and
3-phase wye, kV for delta and 1-phase elements, as ``Load.pas`` sets ``VBase``), its share of
the element's power (``multiplier / phases``; LoadMult for variable loads, GenMult for
generators) and its regime limits. Wye rows return through the element's last conductor
(ground, or the node a 1-phase wye load is connected across); delta rows go from phase ``i``
to ``i + 1`` (wrapping for 3-phase, through the extra conductor for 1- and 2-phase delta).
Loads of every OpenDSS model (1-8, with model 4's CVR exponents and model 8's seven ZIPV
coefficients), wye generators of models 1 (constant PQ) and 2 (constant admittance), and
PVSystem and Storage elements (rows of constant-PQ generators at the output
:mod:`powerflow.inverters` computes from their inputs) are supported; anything else raises
:class:`powerflow.elements.UnsupportedElementError` naming the element and why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from powerflow.elements import UnsupportedElementError, conductor_nodes
from powerflow.inverters import CONTROLLERS, inverter_output
from powerflow.load_models import LOAD_MODELS, MODEL_GENERATOR

__all__ = ["LoadTable", "check_loads", "read_injections"]


@dataclass(frozen=True)
class LoadTable:
    """Voltage-dependent injections, one row per phase branch (``L`` elements give ``K`` rows).

    A row draws current from node ``node_a`` to node ``node_b`` (ground: ``3 * nbus``) at the
    voltage ``V_a - V_b``. Power per row is ``share * p_element`` where ``p_element`` is the
    element's kW (the surrogate's input) and ``share = multiplier / phases``.

    Attributes:
      element: [K] index into the element list (loads: ``engine.loads``; generators: PV units
        first, then other generators, then PVSystem and Storage elements).
      node_a, node_b: [K] padded node indices.
      vbase: [K] the model's base voltage (V): kV/sqrt(3) for 2- and 3-phase wye, kV otherwise.
      share: [K] per-phase share of the element's power.
      model: [K] OpenDSS load model (1-8, see :mod:`powerflow.load_models`); generators
        :data:`~powerflow.load_models.MODEL_GENERATOR` (constant PQ: generator model 1,
        PVSystem, Storage) or 2 (generator model 2, constant admittance).
      vminpu, vmaxpu, vlowpu: [K] regime limits (per unit of ``vbase``).
      cvr_watts, cvr_vars: [K] model 4's exponents (``CVRwatts``, ``CVRvars``).
      zipv: [K, 7] model 8's coefficients (zeros for other models).
      qscale: [K] ``varBase / varNominal``: models 6 and 7 hold Q at the element's kvar
        without LoadMult (``1 / multiplier``); 1 for the other models.
    """

    element: np.ndarray
    node_a: np.ndarray
    node_b: np.ndarray
    vbase: np.ndarray
    share: np.ndarray
    model: np.ndarray
    vminpu: np.ndarray
    vmaxpu: np.ndarray
    vlowpu: np.ndarray
    cvr_watts: np.ndarray
    cvr_vars: np.ndarray
    zipv: np.ndarray
    qscale: np.ndarray


#: Why a power-conversion class is refused, per OpenDSS class name.
_UNSUPPORTED_CLASS = {
    "isource": "current sources (Isource) are not modelled",
    "vsource": "a second Vsource is not modelled (one source feeds a radial feeder)",
}

#: OpenDSS's generator models, for the error that refuses them (1 and 2 are supported).
_GENERATOR_MODELS = {
    1: "constant kW and kvar",
    2: "constant admittance",
    3: "constant kW at a regulated |V|, a PV bus",
    4: "constant kW with fixed kvar",
    5: "constant kW with fixed reactance",
    6: "a user-written model",
    7: "constant kW with a current limit",
}

_NO_ZIPV = (0.0,) * 7
#: A load's model parameters beyond its regime limits: (CVRwatts, CVRvars, ZIPV, qscale).
_PLAIN = (1.0, 2.0, _NO_ZIPV, 1.0)


def _load_rows(
    cond_nodes,
    *,
    element,
    conn_delta,
    phases,
    kv,
    share,
    model,
    vmin,
    vmax,
    vlow,
    name,
    params=_PLAIN,
):
    ncond = len(cond_nodes)
    if conn_delta:
        vbase = kv * 1000.0
        pairs = [(i, (i + 1) % ncond) for i in range(phases)]
    else:
        vbase = kv * 1000.0 / math.sqrt(3.0) if phases in (2, 3) else kv * 1000.0
        pairs = [(i, phases) for i in range(phases)]
    rows = []
    for a, b in pairs:
        na, nb = cond_nodes[a], cond_nodes[b]
        if na < 0 and nb < 0:
            continue
        if na < 0:
            raise UnsupportedElementError(
                f"{name}: a phase conductor is grounded while its return is not; "
                "connect phases to phase nodes"
            )
        rows.append((element, na, nb, vbase, share, model, vmin, vmax, vlow, *params))
    return rows


def _table(rows, ground: int) -> LoadTable:
    cols = list(zip(*rows, strict=True)) if rows else [()] * 13
    as_int = lambda c: np.asarray(c, dtype=np.int64)  # noqa: E731
    as_f = lambda c: np.asarray(c, dtype=float)  # noqa: E731
    node_b = as_int(cols[2])
    node_b = np.where(node_b < 0, ground, node_b)
    return LoadTable(
        element=as_int(cols[0]),
        node_a=as_int(cols[1]),
        node_b=node_b,
        vbase=as_f(cols[3]),
        share=as_f(cols[4]),
        model=as_int(cols[5]),
        vminpu=as_f(cols[6]),
        vmaxpu=as_f(cols[7]),
        vlowpu=as_f(cols[8]),
        cvr_watts=as_f(cols[9]),
        cvr_vars=as_f(cols[10]),
        zipv=np.asarray(cols[11], dtype=float).reshape(-1, 7),
        qscale=as_f(cols[12]),
    )


def _model_params(dss, full: str, model: int, mult: float):
    """(CVRwatts, CVRvars, ZIPV, qscale) of the active load."""
    cvr_w, cvr_v = float(dss.Loads.CVRwatts()), float(dss.Loads.CVRvars())
    zipv = _NO_ZIPV
    if model == 8:
        zipv = tuple(float(x) for x in dss.Loads.ZipV())  # checked by check_loads
    qscale = 1.0
    if model in (6, 7):
        if mult == 0.0:
            raise UnsupportedElementError(
                f"{full}: load model {model} with a load multiplier of 0 (its fixed Q stays "
                "while its kW input is scaled to zero); set LoadMult or status=fixed"
            )
        qscale = 1.0 / mult
    return cvr_w, cvr_v, zipv, qscale


def check_loads(dss, loads) -> None:
    """Refuse, before any solve, the loads OpenDSS itself cannot solve (a model 8 load
    without its ZIPV coefficients aborts OpenDSS's solution)."""
    for lname in loads:
        dss.Loads.Name(lname)
        zipv = list(dss.Loads.ZipV())
        # OpenDSS reads an unset ZIPV as seven zeros
        if int(dss.Loads.Model()) == 8 and (len(zipv) != 7 or not any(zipv)):
            raise UnsupportedElementError(
                f"Load.{lname}: load model 8 needs its seven ZIPV coefficients (zipv=[...]); "
                "without them OpenDSS aborts the solution"
            )


def _prop_float(dss, full: str, name: str) -> float:
    dss.Text.Command(f"? {full}.{name}")
    return float(dss.Text.Result())


def _check_controllers(dss) -> None:
    """Refuse enabled controls that would change an inverter's output (the power flow solves
    PVSystem and Storage elements at their own set-points) and current sources (which OpenDSS
    keeps off its list of power-conversion elements)."""
    for name in dss.Circuit.AllElementNames():
        cls = name.split(".", 1)[0].lower()
        if cls not in CONTROLLERS and cls != "isource":
            continue
        dss.Circuit.SetActiveElement(name)
        if not dss.CktElement.Enabled():
            continue
        if cls == "isource":
            raise UnsupportedElementError(f"{name}: {_UNSUPPORTED_CLASS['isource']}")
        raise UnsupportedElementError(
            f"{name}: {name.split('.', 1)[0]} is not run by the power flow; disable it "
            f"(edit {name} enabled=no) to solve the inverters at their own set-points"
        )


def read_injections(dss, bus_index, ground, *, loads, pvs, pc, label):
    """The load and generator tables of a compiled circuit.

    Returns (loads :class:`LoadTable`, generators :class:`LoadTable`, fixed generators' kW [F],
    their kvar [F], generator names: the PV units, the other generators, then the PVSystem
    and Storage elements as ``"class.name"``).
    """
    for name in pc:
        cls = name.split(".", 1)[0]
        if cls not in ("load", "generator", "pvsystem", "storage"):
            why = _UNSUPPORTED_CLASS.get(cls, f"{cls} elements are not modelled")
            raise UnsupportedElementError(
                f"{name}: {why} (loads of models 1-8, generators of models 1 and 2, PVSystem "
                "and Storage elements are)"
            )
    _check_controllers(dss)
    load_set = {f"load.{n.lower()}" for n in loads}
    for name in pc:
        if name.startswith("load.") and name not in load_set:
            raise UnsupportedElementError(f"{name}: enabled load missing from the load inputs")
    load_mult = float(dss.Solution.LoadMult())
    rows = []
    for li, lname in enumerate(loads):
        full = f"Load.{lname}"
        dss.Loads.Name(lname)
        model = int(dss.Loads.Model())
        if model not in LOAD_MODELS:
            raise UnsupportedElementError(
                f"{full}: load model {model} is not an OpenDSS load model (1-8 are)"
            )
        phases = int(dss.CktElement.NumPhases())
        status = int(dss.Loads.Status())  # 0 variable, 1 fixed, 2 exempt
        mult = 1.0 if status in (1, 2) else load_mult
        dss.Text.Command(f"? {full}.vlowpu")
        vlow = float(dss.Text.Result())
        cond = conductor_nodes(dss, bus_index, full)
        rows += _load_rows(
            cond,
            element=li,
            conn_delta=bool(dss.Loads.IsDelta()),
            phases=phases,
            kv=float(dss.Loads.kV()),
            share=mult / phases,
            model=model,
            vmin=float(dss.Loads.Vminpu()),
            vmax=float(dss.Loads.Vmaxpu()),
            vlow=vlow,
            name=full,
            params=_model_params(dss, full, model, mult),
        )
    load_table = _table(rows, ground)
    gen_names = [f"generator.{p.lower()}" for p in pvs]
    gen_set = set(gen_names)
    missing = [g for g in gen_names if g not in pc]
    if missing:
        raise UnsupportedElementError(f"{label}: PV generators {missing} are not enabled elements")
    others = [n for n in pc if n.startswith("generator.") and n not in gen_set]
    gen_names += others
    gen_mult = float(dss.Solution.GenMult())
    rows, fixed_kw, fixed_kvar = [], [], []
    for gi, full in enumerate(gen_names):
        gname = full.split(".", 1)[1]
        dss.Generators.Name(gname)
        model = int(dss.Generators.Model())
        if model not in (1, 2):
            raise UnsupportedElementError(
                f"{full}: generator model {model} "
                f"({_GENERATOR_MODELS.get(model, 'unknown')}) is not supported; models 1 "
                "(constant kW and kvar) and 2 (constant admittance) are"
            )
        if dss.Generators.IsDelta():
            raise UnsupportedElementError(f"{full}: delta-connected generators are not supported")
        if gi >= len(pvs):
            fixed_kw.append(float(dss.Generators.kW()))
            fixed_kvar.append(float(dss.Generators.kvar()))
        dss.Circuit.SetActiveElement(full)
        phases = int(dss.CktElement.NumPhases())
        cond = conductor_nodes(dss, bus_index, full)
        rows += _load_rows(
            cond,
            element=gi,
            conn_delta=False,
            phases=phases,
            kv=float(dss.Generators.kV()),
            share=gen_mult / phases,
            model=MODEL_GENERATOR if model == 1 else 2,
            vmin=float(dss.Generators.Vminpu()),
            vmax=float(dss.Generators.Vmaxpu()),
            vlow=0.0,
            name=full,
        )
    # PVSystem and Storage: fixed injections at their own output (GenMult does not scale them)
    inverters = [n for n in pc if n.split(".", 1)[0] in ("pvsystem", "storage")]
    for k, full in enumerate(inverters):
        kw, kvar = inverter_output(dss, full)
        fixed_kw.append(kw)
        fixed_kvar.append(kvar)
        dss.Circuit.SetActiveElement(full)
        phases = int(dss.CktElement.NumPhases())
        dss.Text.Command(f"? {full}.conn")
        rows += _load_rows(
            conductor_nodes(dss, bus_index, full),
            element=len(gen_names) + k,
            conn_delta=dss.Text.Result().strip().lower().startswith("d"),
            phases=phases,
            kv=_prop_float(dss, full, "kV"),
            share=1.0 / phases,
            model=MODEL_GENERATOR,
            vmin=_prop_float(dss, full, "VMinpu"),
            vmax=_prop_float(dss, full, "VMaxpu"),
            vlow=0.0,
            name=full,
        )
    gen_table = _table(rows, ground)
    return (
        load_table,
        gen_table,
        np.asarray(fixed_kw, dtype=float),
        np.asarray(fixed_kvar, dtype=float),
        tuple(n.split(".", 1)[1] for n in gen_names) + tuple(inverters),
    )
