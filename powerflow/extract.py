"""Network extraction: a compiled OpenDSS circuit as numpy arrays, with OpenDSS as the parser.

Every power-delivery element (lines, switches, transformers, regulators, reactors, capacitors)
enters through its primitive admittance matrix ``CktElement.YPrim`` and its conductor-to-node
map (``BusNames`` and ``NodeOrder``), so whatever OpenDSS builds from the DSS text (line codes,
geometries, Kron reduction, %loadloss, %imag, ppm_antifloat, switch defaults) is what the
surrogate solves. Elements whose admittance a scenario changes are sampled and fitted:

* a regulator transformer of the case's groups: ``Y(t) = Y0 + Y1 / t + Y2 / t^2`` in the tap
  ratio ``t`` of its controlled winding (the tap enters the winding's incidence as
  ``1 / (VBase t)``), fitted from three taps and checked at two more;
* a switched capacitor bank: ``Y(c) = Yoff + c (Yon - Yoff)``.

Power-conversion elements are read as models, not matrices (their YPrim cancels at the
converged solution of OpenDSS's fixed point): loads of every model (1-8), constant-PQ
generators (model 1), and exactly one grounded voltage source. Anything else raises
:class:`UnsupportedElementError` naming the element.

Nodes are padded to three slots per bus (node ``k`` of a bus in slot ``k - 1``); ground is the
extra index ``3 * nbus``. Units: admittances in siemens, voltages in volts, powers in watts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from powerflow.elements import (
    UnsupportedElementError,
    capacitor_admittances,
    conductor_nodes,
    element_names,
    eliminate,
    fit_taps,
    raw_nodes,
    scatter,
    yprim,
)
from powerflow.injections import LoadTable, check_loads, read_injections

__all__ = ["FeederArrays", "TapTerm", "extract"]


@dataclass(frozen=True)
class TapTerm:
    """The tap-dependent part of a regulator transformer inside a branch.

    Attributes:
      group: regulator group index (case order).
      y1, y2: [6, 6] complex, added as ``y1 / t + y2 / t^2`` to the branch admittance.
      element: the transformer's name.
    """

    group: int
    y1: np.ndarray
    y2: np.ndarray
    element: str


@dataclass(frozen=True)
class FeederArrays:
    """A compiled circuit as arrays (host side, numpy).

    Attributes:
      bus_names: [nbus] OpenDSS bus names (lower case).
      bus_kv: [nbus] line-to-neutral voltage base (kV), ``Bus.kVBase``.
      bus_slots: [nbus, 3] bool, which of nodes 1..3 the bus has.
      node_index: [N] padded node index of each ``Circuit.AllNodeNames()`` node, in that order
        (ground for eliminated floating neutrals, see ``recovery``).
      node_kv: [N] line-to-neutral voltage base (kV) of each node's bus, same order.
      recovery: per eliminated node ``(position in node order, src[m] padded indices,
        coef[m])`` with ``V = coef @ V[src]`` (ground entries of ``src`` are ``-1``).
      branches: ``(bus_a, bus_b, y[6, 6], tap_terms, element_names)`` per bus pair; ``y`` is over
        (slots of ``bus_a``, slots of ``bus_b``), parallel elements summed.
      shunt: [nbus, 3, 3] complex fixed shunt admittance at each bus.
      cap_delta: [C, nbus, 3, 3] complex, admittance a switched unit adds when on.
      source_bus: the voltage source's bus; ``source_y`` [3, 3] its Thevenin admittance,
        ``source_e`` [3] its internal EMF (V).
      loads: :class:`~powerflow.injections.LoadTable` of the load elements (``engine.loads``
        order).
      gens: the same for the generators; the first ``G`` elements are the PV units.
      gen_fixed_kw, gen_fixed_kvar: [F] the other generators' compiled output.
      load_names, gen_names: element names, in element-index order.
    """

    bus_names: tuple[str, ...]
    bus_kv: np.ndarray
    bus_slots: np.ndarray
    node_index: np.ndarray
    node_kv: np.ndarray
    recovery: tuple
    branches: tuple
    shunt: np.ndarray
    cap_delta: np.ndarray
    source_bus: int
    source_y: np.ndarray
    source_e: np.ndarray
    loads: LoadTable
    gens: LoadTable
    gen_fixed_kw: np.ndarray
    gen_fixed_kvar: np.ndarray
    load_names: tuple[str, ...]
    gen_names: tuple[str, ...]


# --------------------------------------------------------------------------- extraction steps
class _Buses(NamedTuple):
    """The circuit's buses: ``names`` [nbus] (lower case), ``index`` name -> position,
    ``kv`` [nbus] line-to-neutral base (kV), ``slots`` [nbus, 3] which of nodes 1..3 exist."""

    names: tuple[str, ...]
    index: dict[str, int]
    kv: np.ndarray
    slots: np.ndarray

    @property
    def ground(self) -> int:
        """The padded index of ground."""
        return 3 * len(self.names)


class _NodeOrder(NamedTuple):
    """``Circuit.AllNodeNames()`` as padded nodes: ``index`` [N] (ground for eliminated
    floating neutrals), ``kv`` [N] their buses' base (kV), ``internal_position`` per
    eliminated node (its code in ``internal``) its position in that order."""

    index: np.ndarray
    kv: np.ndarray
    internal_position: dict[int, int]


class _Controlled(NamedTuple):
    """The elements a scenario sets: ``regulator`` ``"transformer.name"`` -> (group, tapped
    winding), ``capacitor`` ``"capacitor.name"`` -> unit, of ``n_units`` switched units."""

    regulator: dict[str, tuple[int, int]]
    capacitor: dict[str, int]
    n_units: int


@dataclass
class _Delivery:
    """The power-delivery network, accumulated element by element.

    Attributes:
      branches: ``(bus_a, bus_b) -> [y [6, 6], tap terms, element names]``.
      shunt: [nbus, 3, 3] fixed shunt admittance per bus.
      cap_delta: [C, nbus, 3, 3] what each switched unit adds when on.
      recovery: per eliminated node ``(position in node order, src padded indices, coef)``.
    """

    branches: dict
    shunt: np.ndarray
    cap_delta: np.ndarray
    recovery: list


class _Source(NamedTuple):
    """The voltage source: its ``bus``, ``y`` [3, 3] Thevenin admittance (S) and ``e`` [3]
    internal EMF (V), in the bus's slots."""

    bus: int
    y: np.ndarray
    e: np.ndarray


def _check_snapshot(dss, label: str) -> None:
    if int(dss.Solution.Mode()) != 0:
        raise UnsupportedElementError(f"{label}: solution mode must be snapshot (Set Mode=snap)")
    if int(dss.Solution.Year()) != 0:
        raise UnsupportedElementError(f"{label}: load growth (Solution.Year != 0) unsupported")


def _read_buses(dss) -> _Buses:
    names = tuple(b.lower() for b in dss.Circuit.AllBusNames())
    kv = np.zeros(len(names))
    slots = np.zeros((len(names), 3), dtype=bool)
    for i, b in enumerate(names):
        dss.Circuit.SetActiveBus(b)
        kv[i] = dss.Bus.kVBase()
        for node in dss.Bus.Nodes():
            if 1 <= node <= 3:
                slots[i, node - 1] = True
    return _Buses(names=names, index={b: i for i, b in enumerate(names)}, kv=kv, slots=slots)


def _internal_nodes(dss, pd_names, pc_names, label: str) -> dict[tuple[str, int], int]:
    """Nodes above 3 (floating neutrals), each eliminated inside the one power-delivery
    element touching it: (bus, node) -> code."""
    users: dict[tuple[str, int], list[str]] = {}
    for name in pd_names + pc_names:
        dss.Circuit.SetActiveElement(name)
        for bus, node in set(raw_nodes(dss)):
            if node > 3:
                users.setdefault((bus, node), []).append(name)
    internal = {}
    for (bus, node), names in users.items():
        if len(names) != 1 or names[0] not in pd_names:
            raise UnsupportedElementError(
                f"{label}: node {node} of bus {bus!r} is shared by {', '.join(names)}; the "
                "surrogate supports phase nodes 1-3 and floating neutrals inside one "
                "power-delivery element"
            )
        internal[(bus, node)] = len(internal)
    return internal


def _node_order(dss, buses: _Buses, internal) -> _NodeOrder:
    index, kv, internal_position = [], [], {}
    for pos, full in enumerate(dss.Circuit.AllNodeNames()):
        bus, node = full.lower().rsplit(".", 1)
        kv.append(buses.kv[buses.index[bus]])
        if 1 <= int(node) <= 3:
            index.append(3 * buses.index[bus] + int(node) - 1)
        else:
            index.append(buses.ground)
            internal_position[internal[(bus, int(node))]] = pos
    return _NodeOrder(
        index=np.asarray(index, dtype=np.int64),
        kv=np.asarray(kv, dtype=float),
        internal_position=internal_position,
    )


def _controlled(regulators, capacitor_units) -> _Controlled:
    regulator = {}
    for g, (names, winding) in enumerate(regulators):
        for t in names:
            regulator[f"transformer.{t.lower()}"] = (g, winding)
    capacitor = {}
    for u, names in enumerate(capacitor_units):
        for c in names:
            capacitor[f"capacitor.{c.lower()}"] = u
    return _Controlled(regulator=regulator, capacitor=capacitor, n_units=len(capacitor_units))


def _admittance_reader(dss, nodes, element_buses, nodes_order: _NodeOrder, delivery, ground):
    """A function giving the active element's admittance over the slots of its buses
    (``[3 b, 3 b]``, ``b`` of them), as OpenDSS holds it at the call. An element with
    floating neutrals is Kron-reduced now (it is neither switched nor tapped, so it is read
    once) and its neutrals' recovery recorded in ``delivery``."""
    keep = {3 * b + s: 3 * k + s for k, b in enumerate(element_buses) for s in range(3)}
    size = 3 * len(element_buses)
    if not any(n < -1 for n in nodes):
        return lambda: scatter(yprim(dss), nodes, keep, size)
    reduced, ext_nodes, recover = eliminate(yprim(dss), nodes)
    for code, src, coef in recover:
        src = np.asarray(src)
        delivery.recovery.append(
            (nodes_order.internal_position[-2 - code], np.where(src < 0, ground, src), coef)
        )
    return lambda: scatter(reduced, ext_nodes, keep, size)


def _read_delivery(dss, pd_names, buses: _Buses, internal, nodes_order, controlled, label):
    """Every power-delivery element into branches, shunts and switched units."""
    nbus = len(buses.names)
    delivery = _Delivery(
        branches={},
        shunt=np.zeros((nbus, 3, 3), dtype=complex),
        cap_delta=np.zeros((controlled.n_units, nbus, 3, 3), dtype=complex),
        recovery=[],
    )
    seen = set()
    for name in pd_names:
        key = name.lower()
        dss.Circuit.SetActiveElement(name)
        nodes = conductor_nodes(dss, buses.index, name, internal)
        switched = key in controlled.capacitor or key in controlled.regulator
        if switched and any(n < -1 for n in nodes):
            raise UnsupportedElementError(
                f"{name}: a switched or tap-controlled element with a floating neutral"
            )
        element_buses = sorted({n // 3 for n in nodes if n >= 0})
        if not element_buses:
            continue
        if len(element_buses) > 2:
            raise UnsupportedElementError(
                f"{name}: connects {len(element_buses)} buses "
                f"({', '.join(buses.names[b] for b in element_buses)});"
                " the surrogate supports elements between at most two buses"
            )
        element_y = _admittance_reader(
            dss, nodes, element_buses, nodes_order, delivery, buses.ground
        )
        if key in controlled.capacitor:
            if len(element_buses) != 1:
                raise UnsupportedElementError(f"{name}: a switched series capacitor is unsupported")
            seen.add(key)
            y_on, y_off = capacitor_admittances(dss, name, element_y)
            delivery.shunt[element_buses[0]] += y_off
            delivery.cap_delta[controlled.capacitor[key], element_buses[0]] += y_on - y_off
            continue
        terms = ()
        if key in controlled.regulator:
            group, winding = controlled.regulator[key]
            seen.add(key)
            y, y1, y2 = fit_taps(dss, name, winding, element_y)
            if len(element_buses) != 2:
                raise UnsupportedElementError(f"{name}: a regulator must connect two buses")
            terms = (TapTerm(group=group, y1=y1, y2=y2, element=name),)
        else:
            y = element_y()
        if len(element_buses) == 1:
            delivery.shunt[element_buses[0]] += y
            continue
        entry = delivery.branches.setdefault(
            tuple(element_buses), [np.zeros((6, 6), complex), [], []]
        )
        entry[0] += y
        entry[1].extend(terms)
        entry[2].append(name)
    for key in set(controlled.regulator) - seen:
        raise UnsupportedElementError(f"{label}: regulator {key} is not an enabled element")
    for key in set(controlled.capacitor) - seen:
        raise UnsupportedElementError(f"{label}: capacitor {key} is not an enabled element")
    return delivery


def _read_source(dss, bus_index, label: str) -> _Source:
    """The one enabled voltage source, grounded, on one bus."""
    sources = []
    i = dss.Vsources.First()
    while i:
        sources.append(f"vsource.{dss.Vsources.Name().lower()}")
        i = dss.Vsources.Next()
    if len(sources) != 1:
        raise UnsupportedElementError(
            f"{label}: needs exactly one enabled Vsource, found {len(sources)} ({sources})"
        )
    dss.Circuit.SetActiveElement(sources[0])
    nodes = conductor_nodes(dss, bus_index, sources[0])
    nph = int(dss.CktElement.NumConductors())
    if any(n >= 0 for n in nodes[nph:]):
        raise UnsupportedElementError(f"{sources[0]}: bus2 must be ground")
    src_buses = {n // 3 for n in nodes[:nph] if n >= 0}
    if len(src_buses) != 1:
        raise UnsupportedElementError(f"{sources[0]}: must connect to one bus")
    bus = src_buses.pop()
    y = yprim(dss)
    source_y = scatter(y[:nph, :nph], nodes[:nph], {3 * bus + s: s for s in range(3)}, 3)
    # I_terminal = Y11 (V - E): read E back from the solved state (exact for any sequence/angle).
    cur = np.asarray(dss.CktElement.Currents(), dtype=float)
    volt = np.asarray(dss.CktElement.Voltages(), dtype=float)
    i1 = (cur[0::2] + 1j * cur[1::2])[:nph]
    v1 = (volt[0::2] + 1j * volt[1::2])[:nph]
    e = v1 - np.linalg.solve(y[:nph, :nph], i1)
    source_e = np.zeros(3, dtype=complex)
    for k, n in enumerate(nodes[:nph]):
        source_e[n - 3 * bus] = e[k]
    return _Source(bus=bus, y=source_y, e=source_e)


# --------------------------------------------------------------------------- extraction
def extract(
    dss,
    *,
    loads: tuple[str, ...],
    pvs: tuple[str, ...],
    regulators: tuple[tuple[tuple[str, ...], int], ...],
    capacitor_units: tuple[tuple[str, ...], ...],
    label: str = "circuit",
) -> FeederArrays:
    """Read a compiled OpenDSS circuit into :class:`FeederArrays`.

    Args:
      dss: an ``opendssdirect`` context holding the compiled circuit (fixed devices at the
        settings the surrogate should keep; it is left as it was found).
      loads: load element names in the order of the surrogate's load inputs.
      pvs: generator names of the PV units, in the order of the PV inputs.
      regulators: per regulator group, (transformer names, tapped winding).
      capacitor_units: per switched capacitor unit, its capacitor names.
      label: what to call the circuit in error messages.

    Raises:
      UnsupportedElementError: naming the element that cannot be represented.
    """
    _check_snapshot(dss, label)
    check_loads(dss, loads)
    dss.Solution.Solve()  # initialises nodes; the source EMF is read back from this state
    buses = _read_buses(dss)
    ckt = dss.Circuit
    pd_names = element_names(dss, ckt.FirstPDElement, ckt.NextPDElement)
    pc_names = element_names(dss, ckt.FirstPCElement, ckt.NextPCElement)
    internal = _internal_nodes(dss, pd_names, pc_names, label)
    nodes_order = _node_order(dss, buses, internal)
    controlled = _controlled(regulators, capacitor_units)
    delivery = _read_delivery(dss, pd_names, buses, internal, nodes_order, controlled, label)
    source = _read_source(dss, buses.index, label)
    load_table, gen_table, fixed_kw, fixed_kvar, gen_names = read_injections(
        dss,
        buses.index,
        buses.ground,
        loads=loads,
        pvs=pvs,
        pc=[n.lower() for n in pc_names],
        label=label,
    )
    return FeederArrays(
        bus_names=buses.names,
        bus_kv=buses.kv,
        bus_slots=buses.slots,
        node_index=nodes_order.index,
        node_kv=nodes_order.kv,
        recovery=tuple(delivery.recovery),
        branches=tuple(
            (a, b, v[0], tuple(v[1]), tuple(v[2]))
            for (a, b), v in sorted(delivery.branches.items())
        ),
        shunt=delivery.shunt,
        cap_delta=delivery.cap_delta,
        source_bus=source.bus,
        source_y=source.y,
        source_e=source.e,
        loads=load_table,
        gens=gen_table,
        gen_fixed_kw=fixed_kw,
        gen_fixed_kvar=fixed_kvar,
        load_names=tuple(loads),
        gen_names=gen_names,
    )
