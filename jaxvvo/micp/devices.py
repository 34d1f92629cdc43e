"""Loads, PV units and capacitors of a compiled case, placed on the nodes of a walked tree.

Each function reads one device kind from OpenDSS and returns its entries on model nodes (the
nodes of a :class:`~jaxvvo.micp.tree.Tree`), for :func:`jaxvvo.micp.network.from_opendss`:

* :func:`load_entries`: wye loads split equally over their phase nodes; delta loads across a
  node pair (or the three pairs of a three-phase delta) with a role per node, so that
  :func:`jaxvvo.micp.linearize.linearize` can split their power with the phasor ratio
  ``V_x / (V_x - V_y)``. Models 1, 2 and 5 become constant PQ, Z and I shares (with the load's
  voltage rating folded in); other models count as constant PQ (and are named). Loads on
  split-phase secondaries sit whole on the secondary's equivalent (or lumped primary) node.
* :func:`pv_entries`: equal shares on their phase nodes.
* :func:`capacitor_entries`: per-phase ``Q_c = kvar / phases (kVbase / kV_ph)^2``; the case's
  switched units get their unit index, the others keep their compiled state.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from jaxvvo.micp.tree import Tree, bus_name

__all__ = [
    "CapacitorEntries",
    "LoadEntries",
    "PVEntries",
    "capacitor_entries",
    "load_entries",
    "pv_entries",
]

#: (constant Z, constant I, constant PQ) share of each OpenDSS load model the DistFlow model
#: represents; any other model counts as constant PQ.
_ZIP_OF_MODEL = {1: (0.0, 0.0, 1.0), 2: (1.0, 0.0, 0.0), 5: (0.0, 1.0, 0.0)}
_INT = np.int64


class LoadEntries(NamedTuple):
    """K load entries (see :class:`~jaxvvo.micp.network.BranchNetwork`, ``ld_*``):
    ``elem`` [K] (load index), ``node`` [K], ``vnodes`` [K, 2], ``role`` [K], ``share`` [K],
    ``zip`` [K, 3]; ``other_models``: load models treated as constant PQ."""

    elem: np.ndarray
    node: np.ndarray
    vnodes: np.ndarray
    role: np.ndarray
    share: np.ndarray
    zip: np.ndarray
    other_models: tuple[int, ...]


class PVEntries(NamedTuple):
    """PV entries: ``elem`` (PV unit), ``node``, ``share`` (pu per kW or kvar of the unit)."""

    elem: np.ndarray
    node: np.ndarray
    share: np.ndarray


class CapacitorEntries(NamedTuple):
    """Capacitor entries: ``unit`` (case unit, -1 fixed), ``node``, ``q`` (pu injected at
    ``v = 1``), ``on`` (compiled state)."""

    unit: np.ndarray
    node: np.ndarray
    q: np.ndarray
    on: np.ndarray


def _terminal_nodes(dss, all_nodes: bool = False) -> list[int]:
    """Phase nodes of terminal 1 (a delta element across two nodes has one phase: all_nodes)."""
    n = dss.CktElement.NumConductors()
    nodes = [p for p in dss.CktElement.NodeOrder()[:n] if p in (1, 2, 3)]
    return nodes if all_nodes else nodes[: dss.CktElement.NumPhases()]


def _load_zip(dss, model: int, rated_line_line: bool, kv_base: float) -> tuple[float, ...]:
    """The active load's ZIP shares with its voltage rating folded into Z and I."""
    kv = dss.Loads.kV()
    rated = kv / math.sqrt(3) if rated_line_line else kv  # its line-to-neutral equivalent
    kz = (kv_base / rated) ** 2
    zpq = _ZIP_OF_MODEL.get(model, (0.0, 0.0, 1.0))
    return (zpq[0] * kz, zpq[1] * math.sqrt(kz), zpq[2])


def _load_placement(tree: Tree, bus, nodes, delta: bool, what: str):
    """``(node, other node, role, share)`` of each entry of one load."""
    if bus in tree.secondary:
        return [(tree.secondary[bus], tree.secondary[bus], 0, 1.0)]
    if not delta:
        entries = []
        for p in nodes:
            node = tree.node_at(bus, p, what)
            entries.append((node, node, 0, 1.0 / len(nodes)))
        return entries
    pairs = (
        list(zip(nodes, nodes[1:] + nodes[:1], strict=True))
        if len(nodes) == 3
        else [(nodes[0], nodes[1])]
    )
    entries = []
    for x, y in pairs:
        nx = tree.node_at(bus, x, what)
        ny = tree.node_at(bus, y, what)
        entries += [(nx, ny, 1, 1.0 / len(pairs)), (ny, nx, 2, 1.0 / len(pairs))]
    return entries


def load_entries(engine, tree: Tree) -> LoadEntries:
    """The entries of every load of ``engine.loads`` (in that order)."""
    dss = engine.dss
    other_models: set[int] = set()
    rows = []  # (load, node, other node, role, share, zip)
    for li, lname in enumerate(engine.loads):
        dss.Loads.Name(lname)
        bus = bus_name(dss.CktElement.BusNames()[0])
        is_delta = dss.Loads.IsDelta()
        nodes = _terminal_nodes(dss, all_nodes=is_delta)
        model = dss.Loads.Model()
        if model not in _ZIP_OF_MODEL:
            other_models.add(model)
        delta = is_delta and len(nodes) >= 2 and bus not in tree.secondary
        line_line = delta or dss.CktElement.NumPhases() > 1
        zip_ = _load_zip(dss, model, line_line, tree.kv_base[bus])
        for node, other, role, share in _load_placement(tree, bus, nodes, delta, f"Load.{lname}"):
            rows.append((li, node, other, role, share, zip_))
    return LoadEntries(
        elem=np.asarray([r[0] for r in rows], dtype=_INT),
        node=np.asarray([r[1] for r in rows], dtype=_INT),
        vnodes=np.asarray([(r[1], r[2]) for r in rows], dtype=_INT).reshape(-1, 2),
        role=np.asarray([r[3] for r in rows], dtype=_INT),
        share=np.asarray([r[4] for r in rows]),
        zip=np.asarray([r[5] for r in rows]).reshape(-1, 3),
        other_models=tuple(sorted(other_models)),
    )


def pv_entries(engine, tree: Tree) -> PVEntries:
    """The entries of every PV unit of the case (``case.pvs`` order)."""
    dss = engine.dss
    elem, node, share = [], [], []
    for gi, pv in enumerate(engine.case.pvs):
        dss.Generators.Name(pv.name)
        bus = bus_name(dss.CktElement.BusNames()[0])
        nodes = _terminal_nodes(dss)
        for p in nodes:
            elem.append(gi)
            node.append(tree.node_at(bus, p, f"Generator.{pv.name}"))
            share.append(1.0 / len(nodes) / tree.s_base_kva)
    return PVEntries(
        elem=np.asarray(elem, dtype=_INT),
        node=np.asarray(node, dtype=_INT),
        share=np.asarray(share),
    )


def capacitor_entries(engine, tree: Tree) -> CapacitorEntries:
    """The entries of every capacitor of the circuit (OpenDSS order)."""
    dss = engine.dss
    unit_of = {c: u for u, unit in enumerate(engine.case.capacitors) for c in unit.capacitors}
    unit, node, q, on = [], [], [], []
    i = dss.Capacitors.First()
    while i:
        cname = dss.Capacitors.Name().lower()
        bus = bus_name(dss.CktElement.BusNames()[0])
        nodes = _terminal_nodes(dss)
        ph = dss.CktElement.NumPhases()
        kv_ph = dss.Capacitors.kV() / (math.sqrt(3) if ph > 1 else 1.0)
        state = float(np.mean(dss.Capacitors.States()))
        for p in nodes:
            unit.append(unit_of.get(cname, -1))
            node.append(tree.node_at(bus, p, f"Capacitor.{cname}"))
            q.append(
                dss.Capacitors.kvar() / ph * (tree.kv_base[bus] / kv_ph) ** 2 / tree.s_base_kva
            )
            on.append(state)
        i = dss.Capacitors.Next()
    return CapacitorEntries(
        unit=np.asarray(unit, dtype=_INT),
        node=np.asarray(node, dtype=_INT),
        q=np.asarray(q),
        on=np.asarray(on),
    )
