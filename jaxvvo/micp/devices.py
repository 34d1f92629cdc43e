"""Loads, PV units and capacitors on a walked branch tree, and the finished branch model.

:func:`assemble` is the second half of :func:`jaxvvo.micp.network.from_opendss`: it turns the
walk's nodes and elements into branch-phase arrays (checking that every node is fed exactly
once: the network must be radial), maps every load, PV unit and capacitor of the compiled case
onto model nodes, and marks which model nodes are monitored.

* Loads: wye loads split equally over their phase nodes; delta loads across a node pair (or the
  three pairs of a three-phase delta) with a role per node, so that
  :func:`jaxvvo.micp.linearize.linearize` can split their power with the phasor ratio
  ``V_x / (V_x - V_y)``. Models 1, 2 and 5 become constant PQ, Z and I shares (with the load's
  voltage rating folded in); other models count as constant PQ (noted). Loads on split-phase
  secondaries sit whole on the secondary's equivalent (or lumped primary) node.
* PV units: equal shares on their phase nodes.
* Capacitors: per-phase ``Q_c = kvar / phases (kVbase / kV_ph)^2``; the case's switched units get
  their unit index, the others keep their compiled state.
"""

from __future__ import annotations

import math

import numpy as np

from jaxvvo.micp.network import BranchNetwork, _bus

__all__ = ["assemble"]


def _terminal_nodes(dss, all_nodes: bool = False) -> list[int]:
    """Phase nodes of terminal 1 (a delta element across two nodes has one phase: all_nodes)."""
    n = dss.CktElement.NumConductors()
    nodes = [p for p in dss.CktElement.NodeOrder()[:n] if p in (1, 2, 3)]
    return nodes if all_nodes else nodes[: dss.CktElement.NumPhases()]


def _node_of(bld, secondary, bus: str, p: int, what: str, where: str) -> int:
    if bus in secondary:
        return secondary[bus]
    key = f"{bus}.{p}"
    if key not in bld.index:
        raise ValueError(
            f"{where}: {what} sits on node {key}, which the walk from the source did not reach"
        )
    return bld.index[key]


def assemble(engine, bld, s_base, kv_base, secondary, notes, where) -> BranchNetwork:
    """The :class:`BranchNetwork` of a walked tree: branch phases (radiality checked), load,
    PV and capacitor entries, monitoring and the OpenDSS node map.

    Args:
      engine: the compiled case.
      bld: the walk's node and element collector (:func:`from_opendss`).
      s_base: per-phase power base (kVA); kv_base: bus -> line-to-neutral base (kV).
      secondary: split-phase secondary bus -> the model node standing for it.
      notes: remarks collected so far (extended here).
      where: the case's name for messages.
    """
    case, dss = engine.case, engine.dss
    n = len(bld.names)
    bp_elem, bp_from, bp_to, bp_r2, bp_grp = ([] for _ in range(5))
    fed_by: dict[int, str] = {}
    for e, el in enumerate(bld.elems):
        for s, t in zip(el["src"], el["dst"], strict=True):
            if t in fed_by:
                raise ValueError(
                    f"{where}: node {bld.names[t]} is fed by both {fed_by[t]} and "
                    f"{el['name']}: the network is meshed; DistFlow needs it radial"
                )
            fed_by[t] = el["name"]
            bp_elem.append(e)
            bp_from.append(s)
            bp_to.append(t)
            bp_r2.append(el["ratio2"])
            bp_grp.append(el["group"])
    root = np.array([nm.startswith("emf.") for nm in bld.names])
    orphans = [bld.names[i] for i in range(n) if not root[i] and i not in fed_by]
    if orphans:
        raise ValueError(f"{where}: nodes {orphans[:5]} are not fed from the source")

    # ---- loads
    zip_of = {1: (0.0, 0.0, 1.0), 2: (1.0, 0.0, 0.0), 5: (0.0, 1.0, 0.0)}
    other_models: set[int] = set()
    ld = {k: [] for k in ("elem", "node", "vn", "role", "share", "zip")}
    for li, lname in enumerate(engine.loads):
        dss.Loads.Name(lname)
        bus = _bus(dss.CktElement.BusNames()[0])
        is_delta = dss.Loads.IsDelta()
        nodes = _terminal_nodes(dss, all_nodes=is_delta)
        model = dss.Loads.Model()
        if model not in zip_of:
            other_models.add(model)
        zpq = zip_of.get(model, (0.0, 0.0, 1.0))
        delta = is_delta and len(nodes) >= 2 and bus not in secondary
        kv, vb = dss.Loads.kV(), kv_base[bus]
        if delta or dss.CktElement.NumPhases() > 1:
            rated = kv / math.sqrt(3)  # line-line rating: its line-to-neutral equivalent
        else:
            rated = kv
        kz = (vb / rated) ** 2
        zip_ = (zpq[0] * kz, zpq[1] * math.sqrt(kz), zpq[2])
        what = f"Load.{lname}"
        if bus in secondary:
            entries = [(secondary[bus], secondary[bus], 0, 1.0)]
        elif delta:
            pairs = (
                list(zip(nodes, nodes[1:] + nodes[:1], strict=True))
                if len(nodes) == 3
                else [(nodes[0], nodes[1])]
            )
            entries = []
            for x, y in pairs:
                nx = _node_of(bld, secondary, bus, x, what, where)
                ny = _node_of(bld, secondary, bus, y, what, where)
                entries += [(nx, ny, 1, 1.0 / len(pairs)), (ny, nx, 2, 1.0 / len(pairs))]
        else:
            entries = []
            for p in nodes:
                na = _node_of(bld, secondary, bus, p, what, where)
                entries.append((na, na, 0, 1.0 / len(nodes)))
        for na, nb, role, share in entries:
            ld["elem"].append(li)
            ld["node"].append(na)
            ld["vn"].append((na, nb))
            ld["role"].append(role)
            ld["share"].append(share)
            ld["zip"].append(zip_)
    if other_models:
        notes.append(f"load models {sorted(other_models)} treated as constant PQ")

    # ---- PV units
    pv_elem, pv_node, pv_share = [], [], []
    for gi, pv in enumerate(case.pvs):
        dss.Generators.Name(pv.name)
        bus = _bus(dss.CktElement.BusNames()[0])
        nodes = _terminal_nodes(dss)
        for p in nodes:
            pv_elem.append(gi)
            pv_node.append(_node_of(bld, secondary, bus, p, f"Generator.{pv.name}", where))
            pv_share.append(1.0 / len(nodes) / s_base)

    # ---- capacitors
    unit_of = {c: u for u, unit in enumerate(case.capacitors) for c in unit.capacitors}
    cap_unit, cap_node, cap_q, cap_on = [], [], [], []
    i = dss.Capacitors.First()
    while i:
        cname = dss.Capacitors.Name().lower()
        bus = _bus(dss.CktElement.BusNames()[0])
        nodes = _terminal_nodes(dss)
        ph = dss.CktElement.NumPhases()
        kv_ph = dss.Capacitors.kV() / (math.sqrt(3) if ph > 1 else 1.0)
        state = float(np.mean(dss.Capacitors.States()))
        for p in nodes:
            cap_unit.append(unit_of.get(cname, -1))
            cap_node.append(_node_of(bld, secondary, bus, p, f"Capacitor.{cname}", where))
            cap_q.append(dss.Capacitors.kvar() / ph * (kv_base[bus] / kv_ph) ** 2 / s_base)
            cap_on.append(state)
        i = dss.Capacitors.Next()

    # ---- monitoring and the OpenDSS node map
    dss_index = {nm: k for k, nm in enumerate(engine.nodes)}
    node_dss = tuple(tuple(dss_index[x] for x in bld.dss[i] if x in dss_index) for i in range(n))
    monitored = np.array(
        [not root[i] and any(engine.monitored[k] for k in node_dss[i]) for i in range(n)]
    )
    covered = {k for ks in node_dss for k in ks}
    missing = sum(1 for k in range(len(engine.nodes)) if engine.monitored[k] and k not in covered)
    if missing:
        notes.append(f"{missing} monitored OpenDSS nodes have no model node (lumped)")
    buses = list(dict.fromkeys(bld.bus))
    bus_index = {b: k for k, b in enumerate(buses)}
    src_kv = kv_base[bld.bus[bld.elems[0]["dst"][0]]]
    dss.Vsources.First()
    arr = np.asarray
    ints = dict(dtype=np.int64)
    return BranchNetwork(
        name=case.name,
        s_base_kva=s_base,
        node_names=tuple(bld.names),
        node_phase=arr(bld.phase, **ints),
        root=root,
        root_v=float(dss.Vsources.PU()),
        monitored=monitored,
        node_bus=arr([bus_index[b] for b in bld.bus], **ints),
        bus_names=tuple(buses),
        node_g=arr(bld.g),
        node_b=arr(bld.b),
        node_dss=node_dss,
        node_kv=arr([kv_base.get(b, src_kv) for b in bld.bus]),
        elem_names=tuple(el["name"] for el in bld.elems),
        elem_loss=arr([el["loss"] for el in bld.elems], dtype=bool),
        elem_z=tuple(el["z"] for el in bld.elems),
        elem_cur=tuple(el["cur"] for el in bld.elems),
        elem_vref_to=arr([el["vref_to"] for el in bld.elems], dtype=bool),
        bp_elem=arr(bp_elem, **ints),
        bp_from=arr(bp_from, **ints),
        bp_to=arr(bp_to, **ints),
        bp_ratio2=arr(bp_r2),
        bp_group=arr(bp_grp, **ints),
        shunt_nodes=tuple(nodes for nodes, _ in bld.shunts),
        shunt_y=tuple(y for _, y in bld.shunts),
        load_names=tuple(engine.loads),
        ld_elem=arr(ld["elem"], **ints),
        ld_node=arr(ld["node"], **ints),
        ld_vnodes=arr(ld["vn"], **ints).reshape(-1, 2),
        ld_role=arr(ld["role"], **ints),
        ld_share=arr(ld["share"]),
        ld_zip=arr(ld["zip"]).reshape(-1, 3),
        pv_names=tuple(pv.name for pv in case.pvs),
        pv_kva=arr([pv.kva_rated for pv in case.pvs]),
        pv_elem=arr(pv_elem, **ints),
        pv_node=arr(pv_node, **ints),
        pv_share=arr(pv_share),
        group_names=tuple(g.name for g in case.regulators),
        tap_ratios=arr([case.taps.ratio(k) for k in range(case.taps.positions)]),
        cap_names=tuple(u.name for u in case.capacitors),
        cap_unit=arr(cap_unit, **ints),
        cap_node=arr(cap_node, **ints),
        cap_q=arr(cap_q),
        cap_on=arr(cap_on),
        notes=tuple(notes),
    )
