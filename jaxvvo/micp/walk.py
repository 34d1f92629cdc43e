"""The walk of a compiled OpenDSS circuit from its source: phase nodes and series elements.

:func:`walk` solves the case once (OpenDSS reports node orders only after a solve), reads every
bus's voltage base, and visits the closed series elements breadth-first from the source bus,
each oriented away from the source. It collects, in a :class:`~jaxvvo.micp.tree.Tree`, the
phase nodes, one :class:`~jaxvvo.micp.tree.Element` per series element (phase-frame series
impedance in pu, ideal ratio, regulator group, which OpenDSS currents are its phase currents)
and the end shunts of lines. How each element kind is read is described in
:mod:`jaxvvo.micp.network`.

:mod:`jaxvvo.micp.devices` places loads, PV units and capacitors on the walked nodes;
:func:`jaxvvo.micp.network.from_opendss` turns the whole into a
:class:`~jaxvvo.micp.network.BranchNetwork`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from jaxvvo.micp.tree import Tree, bus_name

__all__ = ["walk"]

_UNREACHED = 1 << 30  # breadth-first depth of a bus the walk has not reached
_ZERO_SEQUENCE_FREE = np.eye(3) - np.ones((3, 3)) / 3  # P = I - J/3


def _yprim(dss) -> np.ndarray:
    """The active element's primitive admittance matrix (S), complex [n, n]."""
    y = np.asarray(dss.CktElement.YPrim(), dtype=float)
    n = round(math.sqrt(len(y) // 2))
    return (y[0::2] + 1j * y[1::2]).reshape(n, n)


def _property(dss, element: str, name: str) -> float:
    dss.Text.Command(f"? {element}.{name}")
    return float(dss.Text.Result())


class _Windings(NamedTuple):
    """What the model reads of the active transformer, per winding (lists of ``count``)."""

    count: int
    phases: int
    kva: list[float]
    pct_r: list[float]
    kv: list[float]  # per-phase equivalent kV
    taps: list[float]
    delta: list[bool]
    no_load_g: float  # %noloadloss as a per-phase conductance (pu)
    no_load_b: float  # %imag as a per-phase magnetising susceptance (pu)


def _windings(dss, name: str, s_base: float) -> _Windings:
    t = dss.Transformers
    t.Name(name.split(".", 1)[1])
    count, phases = t.NumWindings(), dss.CktElement.NumPhases()
    kva, pct_r, kvs, taps, delta = [], [], [], [], []
    for w in range(1, count + 1):
        t.Wdg(w)
        kva.append(t.kVA())
        pct_r.append(t.R())
        kvs.append(t.kV() / (math.sqrt(3) if phases == 3 else 1.0))
        taps.append(t.Tap())
        delta.append(t.IsDelta())
    no_load_g = _property(dss, name, "%noloadloss") / 100 * kva[0] / s_base / phases
    no_load_b = _property(dss, name, "%imag") / 100 * kva[0] / s_base / phases
    return _Windings(count, phases, kva, pct_r, kvs, taps, delta, no_load_g, no_load_b)


def _is_split_phase(windings: _Windings, buses, upstream: int) -> bool:
    """A single-phase center-tap unit fed from its primary (both secondary halves on one bus)."""
    return windings.count == 3 and windings.phases == 1 and buses[1] == buses[2] and upstream == 0


def _split_phase_transformer(dss, tree: Tree, name, buses, terms, w: _Windings) -> None:
    """A center-tap service transformer: one equivalent secondary node, or lumped (module doc
    of :mod:`jaxvvo.micp.network`)."""
    t = dss.Transformers
    primary_node = terms[0][0]
    up, x = buses[0], buses[1]
    if up in tree.secondary:
        raise ValueError(f"{tree.where}: {name} is fed from a split-phase secondary")
    src = tree.node(f"{up}.{primary_node}", up, primary_node - 1)
    if tree.secondaries == "primary":
        tree.secondary[x] = src
        tree.add_no_load(src, w.no_load_g, w.no_load_b)
        return
    xh, xt, xl = t.Xhl(), t.Xht(), t.Xlt()
    z_h = (w.pct_r[0] + 1j * (xh + xt - xl) / 2) / 100
    z_x = (w.pct_r[1] + 1j * (xh + xl - xt) / 2) / 100
    z = (z_h + z_x / 2) * tree.s_base_kva / w.kva[0]
    ratio = (w.kv[1] * w.taps[1] / tree.kv_base[x]) / (w.kv[0] * w.taps[0] / tree.kv_base[up])
    node = tree.node(f"{x}~s", x, primary_node - 1, tuple(f"{x}.{p}" for p in (1, 2)))
    tree.secondary[x] = node
    tree.add_element(name, [src], [node], z, (2, (0,)), ratio2=ratio**2, vref_to=True)
    tree.add_no_load(node, w.no_load_g, w.no_load_b)


def _two_winding_transformer(dss, tree: Tree, name, buses, terms, upstream, w: _Windings):
    """A two-winding unit: ideal ratio upstream, then its leakage impedance; a regulator of the
    case gets the variable tap (its ratio here excludes the tap)."""
    phases = w.phases
    group = tree.regulator_group.get(name.split(".", 1)[1], -1)
    if upstream != 0 and group >= 0:
        raise ValueError(
            f"{tree.where}: regulator {name} is fed from its tapped winding; reverse "
            "regulators are not modelled"
        )
    if phases == 1 and any(w.delta):
        raise ValueError(f"{tree.where}: single-phase delta {name} is not modelled")
    kvs, taps, delta = w.kv, w.taps, w.delta
    if upstream == 1:
        kvs, taps, delta = kvs[::-1], taps[::-1], delta[::-1]
    up, dn = buses[upstream], buses[1 - upstream]
    if up in tree.secondary:
        raise ValueError(f"{tree.where}: {name} is fed from a split-phase secondary")
    ph_up, ph_dn = terms[upstream][:phases], terms[1 - upstream][:phases]
    leakage = sum(w.pct_r) / 100 + 1j * dss.Transformers.Xhl() / 100
    z = np.eye(phases) * leakage * tree.s_base_kva / (w.kva[0] / phases)
    kv_base = tree.kv_base
    if group >= 0:  # the tap is the decision; the model multiplies by tap^2
        ratio = (kvs[1] / kv_base[dn]) / (kvs[0] / kv_base[up])
    else:
        ratio = (kvs[1] * taps[1] / kv_base[dn]) / (kvs[0] * taps[0] / kv_base[up])
    src = [tree.node(f"{up}.{p}", up, p - 1) for p in ph_up]
    dst = [tree.node(f"{dn}.{p}", dn, p - 1) for p in ph_dn]
    tree.add_element(
        name,
        src,
        dst,
        z,
        (2 - upstream, tuple(range(phases))),
        ratio2=ratio**2,
        group=group,
        delta_up=bool(delta[0]) and phases == 3,
        vref_to=True,
    )
    for d in dst:
        tree.add_no_load(d, w.no_load_g, w.no_load_b)


def _transformer(dss, tree: Tree, name, buses, terms, upstream) -> None:
    windings = _windings(dss, name, tree.s_base_kva)
    if _is_split_phase(windings, buses, upstream):
        _split_phase_transformer(dss, tree, name, buses, terms, windings)
        return
    if windings.count != 2:
        raise ValueError(
            f"{tree.where}: {name} has {windings.count} windings; the DistFlow model takes "
            "two-winding units and split-phase (center-tap) service transformers"
        )
    _two_winding_transformer(dss, tree, name, buses, terms, upstream, windings)


def _line(dss, tree: Tree, name, buses, terms, upstream) -> None:
    """A line, switch or series reactor: ``Z = (-Y12)^-1`` and end shunts ``Y11 + Y12`` of the
    conductors present at both ends; on a split-phase secondary, its equivalent."""
    up, dn = buses[upstream], buses[1 - upstream]
    y = _yprim(dss)
    n_cond = len(terms[0])
    both = [c for c in range(n_cond) if terms[0][c] > 0 and terms[1][c] > 0]
    rows_up = [c + upstream * n_cond for c in both]
    rows_dn = [c + (1 - upstream) * n_cond for c in both]
    y_series = -y[np.ix_(rows_up, rows_dn)]
    z = np.linalg.inv(y_series)
    nodes_up = [terms[upstream][c] for c in both]
    nodes_dn = [terms[1 - upstream][c] for c in both]
    current = 2 - upstream
    if up in tree.secondary:
        _secondary_line(tree, name, dn, tree.secondary[up], z, (current, (both[0],)))
        return
    order = np.argsort(nodes_dn)
    zb_up, zb_dn = tree.z_base(up), tree.z_base(dn)
    src = [tree.node(f"{up}.{nodes_up[s]}", up, nodes_up[s] - 1) for s in order]
    dst = [tree.node(f"{dn}.{nodes_dn[s]}", dn, nodes_dn[s] - 1) for s in order]
    tree.add_element(
        name,
        src,
        dst,
        z[np.ix_(order, order)] / zb_dn,
        (current, tuple(int(both[s]) for s in order)),
    )
    tree.add_shunt(src, (y[np.ix_(rows_up, rows_up)] - y_series)[np.ix_(order, order)] * zb_up)
    tree.add_shunt(dst, (y[np.ix_(rows_dn, rows_dn)] - y_series)[np.ix_(order, order)] * zb_dn)


def _secondary_line(tree: Tree, name, dn, node, z, current) -> None:
    """A triplex line fed from the split-phase node ``node``: its equivalent
    ``(Z11 + Z22 - Z12 - Z21) / 4`` to a new equivalent node (or lumped)."""
    if tree.secondaries == "primary":
        tree.secondary[dn] = node
        return
    zb = tree.z_base(dn)
    if z.shape[0] == 2:
        z_eq = (z[0, 0] + z[1, 1] - z[0, 1] - z[1, 0]) / 4 / zb
    else:  # a single 120 V conductor: its own impedance (approximate)
        z_eq = z[0, 0] / zb
    new = tree.node(f"{dn}~s", dn, tree.phase[node], tuple(f"{dn}.{p}" for p in (1, 2)))
    tree.secondary[dn] = new
    tree.add_element(name, [node], [new], z_eq, current)


def _series_elements(dss):
    """Closed series elements: (name, buses per terminal, phase nodes per terminal)."""
    out = []
    for cls, prefix in (
        (dss.Lines, "Line"),
        (dss.Transformers, "Transformer"),
        (dss.Reactors, "Reactor"),
    ):
        i = cls.First()
        while i:
            name = f"{prefix}.{cls.Name().lower()}"
            buses = [bus_name(b) for b in dss.CktElement.BusNames()]
            nc = dss.CktElement.NumConductors()
            order = dss.CktElement.NodeOrder()
            terms = [list(order[t * nc : (t + 1) * nc]) for t in range(len(buses))]
            closed = all(not dss.CktElement.IsOpen(t + 1, 0) for t in range(len(buses)))
            series = len(buses) >= 2 and any(
                buses[t] != buses[0] or terms[t] != terms[0] for t in range(1, len(buses))
            )
            if prefix == "Reactor" and not any(p > 0 for p in terms[-1]):
                series = False  # a shunt reactor
            if closed and series:
                out.append((name, buses, terms))
            i = cls.Next()
    return out


def _orient(elements, source: str):
    """Breadth-first depth of every bus from the source, and the elements in visiting order."""
    graph: dict[str, list[int]] = {}
    for k, (_, buses, _) in enumerate(elements):
        for b in set(buses):
            graph.setdefault(b, []).append(k)
    depth, order, seq = {source: 0}, [source], []
    seen: set[int] = set()
    for bus in order:
        for k in graph.get(bus, ()):
            if k in seen:
                continue
            seen.add(k)
            seq.append(k)
            for b in elements[k][1]:
                if b not in depth:
                    depth[b] = depth[bus] + 1
                    order.append(b)
    return depth, seq


def _voltage_bases(dss) -> dict[str, float]:
    """Line-to-neutral voltage base (kV) of every bus."""
    kv_base: dict[str, float] = {}
    for bus in dss.Circuit.AllBusNames():
        dss.Circuit.SetActiveBus(bus)
        kv_base[bus.lower()] = dss.Bus.kVBase()
    return kv_base


def _source(dss, tree: Tree) -> str:
    """The Vsource as a branch from fixed-voltage EMF nodes to the source bus; its bus."""
    dss.Vsources.First()
    name = f"Vsource.{dss.Vsources.Name().lower()}"
    source = bus_name(dss.CktElement.BusNames()[0])
    phase_nodes = list(dss.CktElement.NodeOrder()[: dss.CktElement.NumPhases()])
    y_src = _yprim(dss)[: len(phase_nodes), : len(phase_nodes)]
    emf = [tree.node(f"emf.{p}", "emf", p - 1, ()) for p in phase_nodes]
    at_source = [tree.node(f"{source}.{p}", source, p - 1) for p in phase_nodes]
    tree.add_element(
        name,
        emf,
        at_source,
        np.linalg.inv(y_src) / tree.z_base(source),
        (1, tuple(range(len(phase_nodes)))),
        loss=False,
        vref_to=True,
    )
    return source


def _project_delta_upstream(tree: Tree) -> None:
    """Remove the zero sequence from elements that carry only a delta primary's flow."""
    feeding = {}
    children: dict[str, int] = {}
    for e, el in enumerate(tree.elements):
        for d in el.dst:
            feeding.setdefault(d, e)
        for b in {tree.bus[s] for s in el.src}:
            children[b] = children.get(b, 0) + 1
    for el in tree.elements:
        if not el.delta_up:
            continue
        bus = tree.bus[el.src[0]]
        e = feeding.get(el.src[0])
        while e is not None and children.get(bus, 0) == 1:
            feeder = tree.elements[e]
            if len(feeder.dst) != 3:
                break
            feeder.z = _ZERO_SEQUENCE_FREE @ feeder.z @ _ZERO_SEQUENCE_FREE
            bus = tree.bus[feeder.src[0]]
            e = feeding.get(feeder.src[0])


def walk(engine, *, s_base_kva: float, secondaries: str, z_ideal: float) -> Tree:
    """Walk a compiled :class:`~jaxvvo.grid.opendss.OpenDSSCase` from its source.

    Args:
      engine: the compiled case; solved once at its default scenario.
      s_base_kva: per-phase power base (kVA).
      secondaries: ``"equivalent"`` or ``"primary"`` (split-phase secondaries).
      z_ideal: series impedances (pu) below this become ideal conductors.

    Raises:
      ValueError: an element the model does not support, naming it.
    """
    case, dss = engine.case, engine.dss
    engine.solve(engine.default_scenario())
    tree = Tree(
        kv_base=_voltage_bases(dss),
        s_base_kva=s_base_kva,
        secondaries=secondaries,
        z_ideal=z_ideal,
        regulator_group={t: g for g, grp in enumerate(case.regulators) for t in grp.transformers},
        where=f"case {case.name!r}",
    )
    source = _source(dss, tree)
    elements = _series_elements(dss)
    depth, seq = _orient(elements, source)
    for k in seq:
        name, buses, terms = elements[k]
        upstream = int(np.argmin([depth.get(b, _UNREACHED) for b in buses]))
        dss.Circuit.SetActiveElement(name)
        if name.startswith("Transformer."):
            _transformer(dss, tree, name, buses, terms, upstream)
        else:
            _line(dss, tree, name, buses, terms, upstream)
    _project_delta_upstream(tree)
    if tree.secondary:
        how = {"equivalent": "as single-phase equivalents", "primary": "lumped onto their primary"}
        tree.notes.append(f"{len(tree.secondary)} split-phase secondary buses {how[secondaries]}")
    return tree
