"""Injection rows: loads and generators as OpenDSS models them, one row per phase branch.

A load or generator element becomes one row per phase: a current drawn from ``node_a`` to
``node_b`` at the voltage between them, with the model's base voltage (kV/sqrt(3) for 2- and
3-phase wye, kV for delta and 1-phase elements, as ``Load.pas`` sets ``VBase``), its share of
the element's power (``multiplier / phases``; LoadMult for variable loads, GenMult for
generators) and its regime limits. Wye rows return through the element's last conductor
(ground, or the node a 1-phase wye load is connected across); delta rows go from phase ``i``
to ``i + 1`` (wrapping for 3-phase, through the extra conductor for 1- and 2-phase delta).
Loads of models 1, 2, 5 and constant-PQ (model 1) wye generators are supported; anything else
raises :class:`powerflow.elements.UnsupportedElementError` naming the element.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from powerflow.elements import UnsupportedElementError, conductor_nodes

__all__ = ["LoadTable", "read_injections"]


@dataclass(frozen=True)
class LoadTable:
    """Voltage-dependent injections, one row per phase branch (``L`` elements give ``K`` rows).

    A row draws current from node ``node_a`` to node ``node_b`` (ground: ``3 * nbus``) at the
    voltage ``V_a - V_b``. Power per row is ``share * p_element`` where ``p_element`` is the
    element's kW (the surrogate's input) and ``share = multiplier / phases``.

    Attributes:
      element: [K] index into the element list (loads: ``engine.loads``; generators: PV units
        first, then other generators).
      node_a, node_b: [K] padded node indices.
      vbase: [K] the model's base voltage (V): kV/sqrt(3) for 2- and 3-phase wye, kV otherwise.
      share: [K] per-phase share of the element's power.
      model: [K] OpenDSS load model (1 constant PQ, 2 constant Z, 5 constant |I|); generators 1.
      vminpu, vmaxpu, vlowpu: [K] regime limits (per unit of ``vbase``).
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


def _load_rows(
    dss, cond_nodes, *, element, conn_delta, phases, kv, share, model, vmin, vmax, vlow, name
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
        rows.append((element, na, nb, vbase, share, model, vmin, vmax, vlow))
    return rows


def _table(rows, ground: int) -> LoadTable:
    cols = list(zip(*rows, strict=True)) if rows else [()] * 9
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
    )


def read_injections(dss, bus_index, ground, *, loads, pvs, pc, label):
    """The load and generator tables of a compiled circuit.

    Returns (loads :class:`LoadTable`, generators :class:`LoadTable`, fixed generators' kW [F],
    their kvar [F], generator names: the PV units then the others).
    """
    for name in pc:
        cls = name.split(".", 1)[0]
        if cls not in ("load", "generator"):
            raise UnsupportedElementError(
                f"{name}: {cls} elements are not supported (loads of models 1/2/5 and "
                "constant-PQ generators are)"
            )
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
        if model not in (1, 2, 5):
            raise UnsupportedElementError(
                f"{full}: load model {model} is not supported (models 1, 2, 5 are)"
            )
        phases = int(dss.CktElement.NumPhases())
        status = int(dss.Loads.Status())  # 0 variable, 1 fixed, 2 exempt
        mult = 1.0 if status in (1, 2) else load_mult
        dss.Text.Command(f"? {full}.vlowpu")
        vlow = float(dss.Text.Result())
        cond = conductor_nodes(dss, bus_index, full)
        rows += _load_rows(
            dss,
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
        if model != 1:
            raise UnsupportedElementError(
                f"{full}: generator model {model} is not supported (model 1, constant PQ, is)"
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
            dss,
            cond,
            element=gi,
            conn_delta=False,
            phases=phases,
            kv=float(dss.Generators.kV()),
            share=gen_mult / phases,
            model=1,
            vmin=float(dss.Generators.Vminpu()),
            vmax=float(dss.Generators.Vmaxpu()),
            vlow=0.0,
            name=full,
        )
    gen_table = _table(rows, ground)
    return (
        load_table,
        gen_table,
        np.asarray(fixed_kw, dtype=float),
        np.asarray(fixed_kvar, dtype=float),
        tuple(n.split(".", 1)[1] for n in gen_names),
    )
