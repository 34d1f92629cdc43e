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
converged solution of OpenDSS's fixed point): loads of models 1, 2 and 5, constant-PQ
generators (model 1), and exactly one grounded voltage source. Anything else raises
:class:`UnsupportedElementError` naming the element.

Nodes are padded to three slots per bus (node ``k`` of a bus in slot ``k - 1``); ground is the
extra index ``3 * nbus``. Units: admittances in siemens, voltages in volts, powers in watts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FeederArrays",
    "TapTerm",
    "UnsupportedElementError",
    "extract",
]

#: Tap ratios the regulator admittances are sampled at (fit, then check).
_FIT_TAPS = (0.9, 1.0, 1.1)
_CHECK_TAPS = (0.95, 1.0625)
_FIT_RTOL = 1e-9


class UnsupportedElementError(ValueError):
    """A circuit element the surrogate cannot represent; the message names it."""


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
      loads: :class:`powerflow.injections.LoadTable` of the load elements (``engine.loads``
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
    loads: object  # powerflow.injections.LoadTable
    gens: object
    gen_fixed_kw: np.ndarray
    gen_fixed_kvar: np.ndarray
    load_names: tuple[str, ...]
    gen_names: tuple[str, ...]


# --------------------------------------------------------------------------- helpers
def _yprim(dss) -> np.ndarray:
    y = np.asarray(dss.CktElement.YPrim(), dtype=float)
    n = round(math.sqrt(y.size // 2))
    return (y[0::2] + 1j * y[1::2]).reshape(n, n)


def _raw_nodes(dss) -> list[tuple[str, int]]:
    """(bus, node) of each conductor of the active element."""
    buses = [b.split(".")[0].lower() for b in dss.CktElement.BusNames()]
    order = list(dss.CktElement.NodeOrder())
    ncond = int(dss.CktElement.NumConductors())
    return [(buses[k // ncond], int(node)) for k, node in enumerate(order)]


def _conductor_nodes(dss, bus_index: dict[str, int], name: str, internal=None) -> list[int]:
    """Padded node index of each conductor of the active element (ground: -1).

    Nodes above 3 that only this element touches (``internal``: (bus, node) -> k) come back
    as ``-2 - k`` so the caller can eliminate them; any other node above 3 is an error.
    """
    out = []
    for bus, node in _raw_nodes(dss):
        if node == 0:
            out.append(-1)
        elif 1 <= node <= 3:
            out.append(3 * bus_index[bus] + node - 1)
        elif internal is not None and (bus, node) in internal:
            out.append(-2 - internal[(bus, node)])
        else:
            raise UnsupportedElementError(
                f"{name}: connects node {node} of bus {bus!r}, which other elements share; the "
                "surrogate supports phase nodes 1-3 and floating neutrals inside one element"
            )
    return out


def _eliminate(y: np.ndarray, nodes: list[int]):
    """Kron-reduce the internal (``< -1``) conductors out of a primitive matrix.

    Returns the reduced matrix over the remaining conductors, their node list, and per
    internal node (its code, the remaining conductors' indices, recovery coefficients) with
    ``V_internal = coef @ V_remaining``.
    """
    codes = sorted({n for n in nodes if n < -1})
    if not codes:
        return y, nodes, []
    ext = [i for i, n in enumerate(nodes) if n >= -1]
    merged = {c: [i for i, n in enumerate(nodes) if n == c] for c in codes}
    # conductors on the same internal node are one node: sum their rows and columns
    m = np.zeros((len(codes), y.shape[0]), dtype=complex)
    for k, c in enumerate(codes):
        m[k, merged[c]] = 1.0
    y_ii = m @ y @ m.T
    y_ie = (m @ y)[:, ext]
    y_ei = (y @ m.T)[ext, :]
    y_ee = y[np.ix_(ext, ext)]
    solve = np.linalg.solve(y_ii, y_ie)
    reduced = y_ee - y_ei @ solve
    ext_nodes = [nodes[i] for i in ext]
    recover = [(c, ext_nodes, -solve[k]) for k, c in enumerate(codes)]
    return reduced, ext_nodes, recover


def _scatter(y: np.ndarray, nodes: list[int], keep: dict[int, int], size: int) -> np.ndarray:
    """Sum a primitive matrix into a small dense matrix over ``keep``'s nodes (ground dropped)."""
    out = np.zeros((size, size), dtype=complex)
    idx = [keep.get(n, -1) for n in nodes]
    for i, a in enumerate(idx):
        if a < 0:
            continue
        for j, b in enumerate(idx):
            if b >= 0:
                out[a, b] += y[i, j]
    return out


def _iter_pd(dss):
    names = []
    i = dss.Circuit.FirstPDElement()
    while i > 0:
        names.append(dss.CktElement.Name())
        i = dss.Circuit.NextPDElement()
    return names


def _iter_pc(dss):
    names = []
    i = dss.Circuit.FirstPCElement()
    while i > 0:
        names.append(dss.CktElement.Name())
        i = dss.Circuit.NextPCElement()
    return names


def _rebuild(dss) -> None:
    # YPrim of an edited element refreshes only when the system Y is rebuilt.
    dss.Solution.BuildYMatrix(0, 0)


def _fit_taps(dss, name: str, winding: int, element_y) -> tuple[np.ndarray, ...]:
    """Y(t) = Y0 + Y1/t + Y2/t^2 of one transformer, sampled through OpenDSS."""
    tr = dss.Transformers
    tr.Name(name.split(".", 1)[1])
    tr.Wdg(winding)
    original = tr.Tap()
    samples = {}
    try:
        for t in (*_FIT_TAPS, *_CHECK_TAPS):
            tr.Name(name.split(".", 1)[1])
            tr.Wdg(winding)
            tr.Tap(t)
            _rebuild(dss)
            dss.Circuit.SetActiveElement(name)
            samples[t] = element_y()
    finally:
        tr.Name(name.split(".", 1)[1])
        tr.Wdg(winding)
        tr.Tap(original)
        _rebuild(dss)
    u = np.array([1.0 / t for t in _FIT_TAPS])
    vander = np.stack([np.ones(3), u, u * u], axis=1)
    stacked = np.stack([samples[t] for t in _FIT_TAPS])
    coef = np.linalg.solve(vander, stacked.reshape(3, -1)).reshape(stacked.shape)
    scale = max(np.abs(stacked).max(), 1e-300)
    for t in _CHECK_TAPS:
        model = coef[0] + coef[1] / t + coef[2] / t**2
        if np.abs(model - samples[t]).max() > _FIT_RTOL * scale:
            raise UnsupportedElementError(
                f"{name}: its admittance is not of the form Y0 + Y1/t + Y2/t^2 in the tap of "
                f"winding {winding}; cannot make it a tap-controlled regulator"
            )
    return coef[0], coef[1], coef[2]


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
    from powerflow.injections import read_injections

    if int(dss.Solution.Mode()) != 0:
        raise UnsupportedElementError(f"{label}: solution mode must be snapshot (Set Mode=snap)")
    if int(dss.Solution.Year()) != 0:
        raise UnsupportedElementError(f"{label}: load growth (Solution.Year != 0) unsupported")
    dss.Solution.Solve()  # initialises nodes; the source EMF is read back from this state

    bus_names = tuple(b.lower() for b in dss.Circuit.AllBusNames())
    bus_index = {b: i for i, b in enumerate(bus_names)}
    nbus = len(bus_names)
    ground = 3 * nbus
    bus_kv = np.zeros(nbus)
    bus_slots = np.zeros((nbus, 3), dtype=bool)
    for i, b in enumerate(bus_names):
        dss.Circuit.SetActiveBus(b)
        bus_kv[i] = dss.Bus.kVBase()
        for node in dss.Bus.Nodes():
            if 1 <= node <= 3:
                bus_slots[i, node - 1] = True

    # Nodes above 3 (floating neutrals) are eliminated inside the one element touching them.
    users: dict[tuple[str, int], list[str]] = {}
    pd_names, pc_names = _iter_pd(dss), _iter_pc(dss)
    for name in pd_names + pc_names:
        dss.Circuit.SetActiveElement(name)
        for bus, node in set(_raw_nodes(dss)):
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

    node_index, node_kv, internal_pos = [], [], {}
    for pos, full in enumerate(dss.Circuit.AllNodeNames()):
        bus, node = full.lower().rsplit(".", 1)
        node_kv.append(bus_kv[bus_index[bus]])
        if 1 <= int(node) <= 3:
            node_index.append(3 * bus_index[bus] + int(node) - 1)
        else:
            node_index.append(ground)
            internal_pos[internal[(bus, int(node))]] = pos
    node_index = np.asarray(node_index, dtype=np.int64)
    node_kv = np.asarray(node_kv, dtype=float)
    recovery = []

    reg_of = {}
    for g, (names, winding) in enumerate(regulators):
        for t in names:
            reg_of[f"transformer.{t.lower()}"] = (g, winding)
    cap_of = {}
    for u, names in enumerate(capacitor_units):
        for c in names:
            cap_of[f"capacitor.{c.lower()}"] = u

    branches: dict[tuple[int, int], list] = {}
    shunt = np.zeros((nbus, 3, 3), dtype=complex)
    cap_delta = np.zeros((len(capacitor_units), nbus, 3, 3), dtype=complex)
    seen_regs, seen_caps = set(), set()

    for name in pd_names:
        key = name.lower()
        dss.Circuit.SetActiveElement(name)
        nodes = _conductor_nodes(dss, bus_index, name, internal)
        has_internal = any(n < -1 for n in nodes)
        if has_internal and (key in cap_of or key in reg_of):
            raise UnsupportedElementError(
                f"{name}: a switched or tap-controlled element with a floating neutral"
            )
        buses = sorted({n // 3 for n in nodes if n >= 0})
        if not buses:
            continue
        if len(buses) > 2:
            raise UnsupportedElementError(
                f"{name}: connects {len(buses)} buses ({', '.join(bus_names[b] for b in buses)});"
                " the surrogate supports elements between at most two buses"
            )
        keep = {3 * b + s: 3 * k + s for k, b in enumerate(buses) for s in range(3)}
        size = 3 * len(buses)

        def element_y(nodes=nodes, keep=keep, size=size):
            return _scatter(_yprim(dss), nodes, keep, size)

        if has_internal:
            reduced, ext_nodes, recover = _eliminate(_yprim(dss), nodes)
            for code, src, coef in recover:
                src = np.asarray(src)
                recovery.append((internal_pos[-2 - code], np.where(src < 0, ground, src), coef))

            def element_y(ext_nodes=ext_nodes, keep=keep, size=size, reduced=reduced):
                return _scatter(reduced, ext_nodes, keep, size)

        if key in cap_of:
            if len(buses) != 1:
                raise UnsupportedElementError(f"{name}: a switched series capacitor is unsupported")
            seen_caps.add(key)
            cp = dss.Capacitors
            cp.Name(key.split(".", 1)[1])
            states = list(cp.States())
            try:
                cp.States([1] * len(states))
                _rebuild(dss)
                dss.Circuit.SetActiveElement(name)
                y_on = element_y()
                cp.Name(key.split(".", 1)[1])
                cp.States([0] * len(states))
                _rebuild(dss)
                dss.Circuit.SetActiveElement(name)
                y_off = element_y()
            finally:
                cp.Name(key.split(".", 1)[1])
                cp.States(states)
                _rebuild(dss)
            shunt[buses[0]] += y_off
            cap_delta[cap_of[key], buses[0]] += y_on - y_off
            continue

        terms = ()
        if key in reg_of:
            g, winding = reg_of[key]
            seen_regs.add(key)
            y0, y1, y2 = _fit_taps(dss, name, winding, element_y)
            y = y0
            if len(buses) == 2:
                terms = (TapTerm(group=g, y1=y1, y2=y2, element=name),)
            else:
                raise UnsupportedElementError(f"{name}: a regulator must connect two buses")
        else:
            y = element_y()

        if len(buses) == 1:
            shunt[buses[0]] += y
            continue
        entry = branches.setdefault((buses[0], buses[1]), [np.zeros((6, 6), complex), [], []])
        entry[0] += y
        entry[1].extend(terms)
        entry[2].append(name)

    for key in set(reg_of) - seen_regs:
        raise UnsupportedElementError(f"{label}: regulator {key} is not an enabled element")
    for key in set(cap_of) - seen_caps:
        raise UnsupportedElementError(f"{label}: capacitor {key} is not an enabled element")

    # --- voltage source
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
    nodes = _conductor_nodes(dss, bus_index, sources[0])
    nph = int(dss.CktElement.NumConductors())
    if any(n >= 0 for n in nodes[nph:]):
        raise UnsupportedElementError(f"{sources[0]}: bus2 must be ground")
    src_buses = {n // 3 for n in nodes[:nph] if n >= 0}
    if len(src_buses) != 1:
        raise UnsupportedElementError(f"{sources[0]}: must connect to one bus")
    source_bus = src_buses.pop()
    keep = {3 * source_bus + s: s for s in range(3)}
    yprim = _yprim(dss)
    source_y = _scatter(yprim[:nph, :nph], nodes[:nph], keep, 3)
    # I_terminal = Y11 (V - E): read E back from the solved state (exact for any sequence/angle).
    cur = np.asarray(dss.CktElement.Currents(), dtype=float)
    volt = np.asarray(dss.CktElement.Voltages(), dtype=float)
    i1 = (cur[0::2] + 1j * cur[1::2])[:nph]
    v1 = (volt[0::2] + 1j * volt[1::2])[:nph]
    e = v1 - np.linalg.solve(yprim[:nph, :nph], i1)
    source_e = np.zeros(3, dtype=complex)
    for k, n in enumerate(nodes[:nph]):
        source_e[n - 3 * source_bus] = e[k]

    # --- loads and generators
    pc = [n.lower() for n in pc_names]
    load_table, gen_table, fixed_kw, fixed_kvar, gen_names = read_injections(
        dss, bus_index, ground, loads=loads, pvs=pvs, pc=pc, label=label
    )

    return FeederArrays(
        bus_names=bus_names,
        bus_kv=bus_kv,
        bus_slots=bus_slots,
        node_index=node_index,
        node_kv=node_kv,
        recovery=tuple(recovery),
        branches=tuple(
            (a, b, v[0], tuple(v[1]), tuple(v[2])) for (a, b), v in sorted(branches.items())
        ),
        shunt=shunt,
        cap_delta=cap_delta,
        source_bus=source_bus,
        source_y=source_y,
        source_e=source_e,
        loads=load_table,
        gens=gen_table,
        gen_fixed_kw=fixed_kw,
        gen_fixed_kvar=fixed_kvar,
        load_names=tuple(loads),
        gen_names=gen_names,
    )
