"""Branch model of a compiled OpenDSS case: the radial, per-phase data a DistFlow model needs.

:func:`from_opendss` walks the compiled circuit of an :class:`~jaxvvo.grid.opendss.OpenDSSCase` from
its source and returns a :class:`BranchNetwork`: phase nodes, branch phases (one per phase
conductor of every series element, oriented away from the source), the LinDist3Flow coupling of
each element, shunts, loads, PV units and capacitors, in per unit of each bus's line-to-neutral
base and of ``s_base_kva`` per phase (1000 kVA by default, so per-unit losses read in MW).

Elements, as read:

* **Lines, switches, reactors**: series impedance ``Z = (-Y12)^-1`` and end shunts ``Y11 + Y12``
  of their OpenDSS YPrim, so linecodes, geometries and ``switch=y`` are what OpenDSS solves.
  Series impedances below ``z_ideal`` pu become ideal conductors.
* **Vsource**: a branch from a fixed-voltage EMF node to the source bus with its YPrim impedance;
  it carries no loss in the totals (OpenDSS counts power-delivery elements only).
* **Two-winding transformers** (regulators, substation, XFM1): an ideal ratio on the upstream
  side, ``v_mid = a^2 v_up`` with ``a = (kV2 tap2 / base2) / (kV1 tap1 / base1)`` (per-phase
  equivalent kV), then the leakage ``(%R1 + %R2)/100 + j XHL/100`` on the unit's kVA per phase.
  Downstream node ``k`` hangs off upstream node ``k``: exact in magnitude for wye-wye; for
  delta-wye and delta-delta exact under balanced upstream voltages. The elements that carry only
  the flow of a delta primary (the substation's HV side: Vsource, 8500-node reactor) see no zero
  sequence: their impedances are projected, ``Z <- P Z P``, ``P = I - J/3``. The case's regulators
  get the variable tap; other regulators keep their compiled tap. ``%noloadloss`` and ``%imag``
  become a constant admittance at the downstream node; ``ppm_antifloat`` (1 ppm) is neglected.
* **Split-phase (center-tap) service transformers** (8500-node): with
  ``secondaries="equivalent"`` every 120/240 V secondary bus becomes one single-phase node on its
  primary phase, assuming both 120 V halves carry equal load (the 8500-node loads are split that
  way). The transformer branch carries ``z_H + z_X / 2`` of its T model
  (``z_H = (X_HL + X_HT - X_LT)/2``, ``z_X = (X_HL + X_LT - X_HT)/2``, resistances alike), a triplex
  line ``(Z11 + Z22 - Z12 - Z21) / 4``; the node's voltage stands for both halves. With
  ``secondaries="primary"`` secondaries are dropped and their loads and no-load shunts lumped
  onto the primary node (smaller model; secondary drops and series losses ignored).
* **Loads**: wye loads split equally over their nodes; delta loads over their node pairs with the
  balanced phasor ratio ``S_x = S V_x / (V_x - V_y)``. Models 1 (constant PQ), 2 (constant Z,
  ``p0 v``) and 5 (constant current, linearised ``p0 (1 + v) / 2``); others as constant PQ.
* **Capacitors**: per phase ``q = Q_c v``, ``Q_c = kvar / phases * (kVbase / kV_ph)^2``.
* **PV units** (the case's constant-PQ generators): P and Q split equally over their phases.

:mod:`jaxvvo.micp.walk` walks the circuit into nodes and series elements,
:mod:`jaxvvo.micp.devices` places loads, PV units and capacitors on its nodes, and
:func:`from_opendss` checks that the tree is radial, maps model nodes to OpenDSS nodes (which are
monitored) and returns the :class:`BranchNetwork`. The LinDist3Flow coefficients (balanced or
calibrated phase ratios) are computed from this raw data by :mod:`jaxvvo.micp.linearize`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from jaxvvo.micp.devices import capacitor_entries, load_entries, pv_entries
from jaxvvo.micp.tree import Tree
from jaxvvo.micp.walk import walk

__all__ = ["BranchNetwork", "from_opendss"]


@dataclass(frozen=True, eq=False)
class BranchNetwork:
    """Radial per-phase branch model: N nodes, F branch phases, E elements.

    Static structure and raw phase-frame data; :func:`jaxvvo.micp.linearize.linearize` turns it
    into the coefficients of the DistFlow equations (balanced angles, or calibrated at an
    operating point).

    Nodes [N]: ``node_names`` (``bus.k``; ``bus~s`` for split-phase equivalents; ``emf.k`` for the
    source EMF), ``node_phase`` (0, 1, 2 = a, b, c), ``root`` (held at ``root_v`` pu),
    ``monitored`` (limits and violations apply), ``node_bus`` (into ``bus_names``), ``node_g``,
    ``node_b`` (constant diagonal shunt admittance in pu, transformer no-load branches: consumes
    ``p = g v``, ``q = -b v`` at squared voltage ``v``), ``node_dss`` (the OpenDSS node indices
    each node stands for), ``node_kv`` (line-to-neutral base, kV).

    Branch phases [F], contiguous per element: ``bp_elem``, ``bp_from``/``bp_to`` (nodes),
    ``bp_ratio2`` (squared fixed ratio on the upstream side), ``bp_group`` (regulator group of
    a variable tap, -1 for none). Elements [E]: ``elem_names`` (OpenDSS names), ``elem_loss``
    (counts in the loss total), ``elem_z`` (series impedance matrix, pu, branch-phase order),
    ``elem_cur`` ((1-based terminal, conductor indices) of the OpenDSS currents that give the
    phase currents), ``elem_vref_to`` (take reference voltage ratios at the downstream node).
    Shunts: ``shunt_nodes``, ``shunt_y`` (phase-frame admittance matrices, pu, line ends).

    Loads, K entries: ``ld_elem`` (into ``load_names``, :attr:`OpenDSSCase.loads` order),
    ``ld_node``, ``ld_vnodes`` [K, 2] (the entry's node pair; the same node twice for wye),
    ``ld_role`` (0 wye share, 1 and 2 first and second node of a delta pair), ``ld_share``
    (fraction of the element per wye node or per delta pair), ``ld_zip`` [K, 3] (constant Z, I,
    PQ shares, the voltage rating folded into Z and I). PV entries ``pv_elem``, ``pv_node``,
    ``pv_share`` (pu per kW or kvar of unit ``pv_elem``); ``pv_kva`` [G]. Capacitor entries
    ``cap_unit`` (case unit, -1 fixed), ``cap_node``, ``cap_q`` (pu injected at ``v = 1``),
    ``cap_on`` (state of fixed entries). ``tap_ratios`` [K_taps]: turns ratio of every position.
    """

    name: str
    s_base_kva: float
    node_names: tuple[str, ...]
    node_phase: np.ndarray
    root: np.ndarray
    root_v: float
    monitored: np.ndarray
    node_bus: np.ndarray
    bus_names: tuple[str, ...]
    node_g: np.ndarray
    node_b: np.ndarray
    node_dss: tuple[tuple[int, ...], ...]
    node_kv: np.ndarray
    elem_names: tuple[str, ...]
    elem_loss: np.ndarray
    elem_z: tuple[np.ndarray, ...]
    elem_cur: tuple[tuple[int, tuple[int, ...]], ...]
    elem_vref_to: np.ndarray
    bp_elem: np.ndarray
    bp_from: np.ndarray
    bp_to: np.ndarray
    bp_ratio2: np.ndarray
    bp_group: np.ndarray
    shunt_nodes: tuple[tuple[int, ...], ...]
    shunt_y: tuple[np.ndarray, ...]
    load_names: tuple[str, ...]
    ld_elem: np.ndarray
    ld_node: np.ndarray
    ld_vnodes: np.ndarray
    ld_role: np.ndarray
    ld_share: np.ndarray
    ld_zip: np.ndarray
    pv_names: tuple[str, ...]
    pv_kva: np.ndarray
    pv_elem: np.ndarray
    pv_node: np.ndarray
    pv_share: np.ndarray
    group_names: tuple[str, ...]
    tap_ratios: np.ndarray
    cap_names: tuple[str, ...]
    cap_unit: np.ndarray
    cap_node: np.ndarray
    cap_q: np.ndarray
    cap_on: np.ndarray
    notes: tuple[str, ...] = ()

    @property
    def n_nodes(self) -> int:
        return len(self.node_names)

    @property
    def n_branch_phases(self) -> int:
        return len(self.bp_from)

    def summary(self) -> dict:
        """Sizes, for reports."""
        return {
            "nodes": self.n_nodes,
            "branch_phases": self.n_branch_phases,
            "elements": len(self.elem_names),
            "monitored_nodes": int(self.monitored.sum()),
            "monitored_buses": len(set(self.node_bus[self.monitored].tolist())),
            "tapped_phases": int((self.bp_group >= 0).sum()),
        }


class _BranchPhases(NamedTuple):
    """[F] branch phases of the tree, element by element (see :class:`BranchNetwork`)."""

    elem: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    ratio2: np.ndarray
    group: np.ndarray


class _NodeMap(NamedTuple):
    """[N] root and monitored flags of the model nodes and the OpenDSS nodes of each;
    ``unmapped``: monitored OpenDSS nodes no model node stands for (lumped)."""

    root: np.ndarray
    monitored: np.ndarray
    dss: tuple[tuple[int, ...], ...]
    unmapped: int


def _branch_phases(tree: Tree) -> _BranchPhases:
    """The tree's branch phases; every node but the roots must be fed by exactly one.

    Raises:
      ValueError: a node fed twice (a meshed network) or not at all.
    """
    elem, src, dst, ratio2, group = [], [], [], [], []
    fed_by: dict[int, str] = {}
    for e, el in enumerate(tree.elements):
        for s, t in zip(el.src, el.dst, strict=True):
            if t in fed_by:
                raise ValueError(
                    f"{tree.where}: node {tree.names[t]} is fed by both {fed_by[t]} and "
                    f"{el.name}: the network is meshed; DistFlow needs it radial"
                )
            fed_by[t] = el.name
            elem.append(e)
            src.append(s)
            dst.append(t)
            ratio2.append(el.ratio2)
            group.append(el.group)
    roots = {i for i, name in enumerate(tree.names) if name.startswith("emf.")}
    orphans = [name for i, name in enumerate(tree.names) if i not in roots and i not in fed_by]
    if orphans:
        raise ValueError(f"{tree.where}: nodes {orphans[:5]} are not fed from the source")
    ints = dict(dtype=np.int64)
    return _BranchPhases(
        elem=np.asarray(elem, **ints),
        src=np.asarray(src, **ints),
        dst=np.asarray(dst, **ints),
        ratio2=np.asarray(ratio2),
        group=np.asarray(group, **ints),
    )


def _node_map(engine, tree: Tree) -> _NodeMap:
    """Which OpenDSS nodes each model node stands for, and which model nodes are monitored
    (a non-root node standing for a monitored OpenDSS node)."""
    n = len(tree.names)
    root = np.array([name.startswith("emf.") for name in tree.names])
    dss_index = {name: k for k, name in enumerate(engine.nodes)}
    node_dss = tuple(tuple(dss_index[x] for x in tree.dss[i] if x in dss_index) for i in range(n))
    monitored = np.array(
        [not root[i] and any(engine.monitored[k] for k in node_dss[i]) for i in range(n)]
    )
    covered = {k for ks in node_dss for k in ks}
    unmapped = sum(1 for k in range(len(engine.nodes)) if engine.monitored[k] and k not in covered)
    return _NodeMap(root=root, monitored=monitored, dss=node_dss, unmapped=unmapped)


def from_opendss(
    engine,
    *,
    s_base_kva: float = 1000.0,
    secondaries: str = "equivalent",
    z_ideal: float = 1e-6,
) -> BranchNetwork:
    """Branch model of an :class:`~jaxvvo.grid.opendss.OpenDSSCase` (see the module docstring).

    Args:
      engine: a compiled case; it is solved once at its default scenario (OpenDSS reports node
        orders only after a solve).
      s_base_kva: per-phase power base (kVA).
      secondaries: ``"equivalent"`` or ``"primary"`` (split-phase secondaries).
      z_ideal: series impedances (pu) below this become ideal conductors.

    Raises:
      ValueError: a meshed network, an element the model does not support, or a load, PV unit
        or capacitor on a node the walk did not reach, naming the element.
    """
    if secondaries not in ("equivalent", "primary"):
        raise ValueError(f"secondaries must be 'equivalent' or 'primary', not {secondaries!r}")
    case, dss = engine.case, engine.dss
    tree = walk(engine, s_base_kva=s_base_kva, secondaries=secondaries, z_ideal=z_ideal)
    phases = _branch_phases(tree)
    loads = load_entries(engine, tree)
    if loads.other_models:
        tree.notes.append(f"load models {list(loads.other_models)} treated as constant PQ")
    pvs = pv_entries(engine, tree)
    caps = capacitor_entries(engine, tree)
    nodes = _node_map(engine, tree)
    if nodes.unmapped:
        tree.notes.append(f"{nodes.unmapped} monitored OpenDSS nodes have no model node (lumped)")
    buses = list(dict.fromkeys(tree.bus))
    bus_index = {b: k for k, b in enumerate(buses)}
    source_kv = tree.kv_base[tree.bus[tree.elements[0].dst[0]]]  # the EMF nodes' base
    dss.Vsources.First()
    ints = dict(dtype=np.int64)
    return BranchNetwork(
        name=case.name,
        s_base_kva=s_base_kva,
        node_names=tuple(tree.names),
        node_phase=np.asarray(tree.phase, **ints),
        root=nodes.root,
        root_v=float(dss.Vsources.PU()),
        monitored=nodes.monitored,
        node_bus=np.asarray([bus_index[b] for b in tree.bus], **ints),
        bus_names=tuple(buses),
        node_g=np.asarray(tree.g),
        node_b=np.asarray(tree.b),
        node_dss=nodes.dss,
        node_kv=np.asarray([tree.kv_base.get(b, source_kv) for b in tree.bus]),
        elem_names=tuple(el.name for el in tree.elements),
        elem_loss=np.asarray([el.loss for el in tree.elements], dtype=bool),
        elem_z=tuple(el.z for el in tree.elements),
        elem_cur=tuple(el.current for el in tree.elements),
        elem_vref_to=np.asarray([el.vref_to for el in tree.elements], dtype=bool),
        bp_elem=phases.elem,
        bp_from=phases.src,
        bp_to=phases.dst,
        bp_ratio2=phases.ratio2,
        bp_group=phases.group,
        shunt_nodes=tuple(at for at, _ in tree.shunts),
        shunt_y=tuple(y for _, y in tree.shunts),
        load_names=tuple(engine.loads),
        ld_elem=loads.elem,
        ld_node=loads.node,
        ld_vnodes=loads.vnodes,
        ld_role=loads.role,
        ld_share=loads.share,
        ld_zip=loads.zip,
        pv_names=tuple(pv.name for pv in case.pvs),
        pv_kva=np.asarray([pv.kva_rated for pv in case.pvs]),
        pv_elem=pvs.elem,
        pv_node=pvs.node,
        pv_share=pvs.share,
        group_names=tuple(g.name for g in case.regulators),
        tap_ratios=np.asarray([case.taps.ratio(k) for k in range(case.taps.positions)]),
        cap_names=tuple(u.name for u in case.capacitors),
        cap_unit=caps.unit,
        cap_node=caps.node,
        cap_q=caps.q,
        cap_on=caps.on,
        notes=tuple(tree.notes),
    )
