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

Loads, PV units and capacitors are attached to the walked tree by :mod:`jaxvvo.micp.devices`;
the LinDist3Flow coefficients (balanced or calibrated phase ratios) are computed from this raw
data by :mod:`jaxvvo.micp.linearize`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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


# ---------------------------------------------------------------------------------- helpers
def _yprim(dss) -> np.ndarray:
    y = np.asarray(dss.CktElement.YPrim(), dtype=float)
    n = round(math.sqrt(len(y) // 2))
    return (y[0::2] + 1j * y[1::2]).reshape(n, n)


def _prop(dss, element: str, name: str) -> float:
    dss.Text.Command(f"? {element}.{name}")
    return float(dss.Text.Result())


def _bus(name: str) -> str:
    return name.split(".")[0].lower()


class _Builder:
    """Nodes and elements collected while walking the tree."""

    def __init__(self, z_ideal: float):
        self.z_ideal = z_ideal
        self.index: dict[str, int] = {}
        self.names: list[str] = []
        self.phase: list[int] = []
        self.bus: list[str] = []
        self.g: list[float] = []
        self.b: list[float] = []
        self.dss: list[tuple[str, ...]] = []
        self.elems: list[dict] = []
        self.shunts: list[tuple[tuple[int, ...], np.ndarray]] = []

    def node(self, name: str, bus: str, phase: int, dss_nodes: tuple[str, ...] | None = None):
        if name not in self.index:
            self.index[name] = len(self.names)
            self.names.append(name)
            self.phase.append(phase)
            self.bus.append(bus)
            self.g.append(0.0)
            self.b.append(0.0)
            self.dss.append((name,) if dss_nodes is None else dss_nodes)
        return self.index[name]

    def element(
        self,
        name,
        src,
        dst,
        z,
        cur,
        *,
        ratio2=1.0,
        group=-1,
        loss=True,
        delta_up=False,
        vref_to=False,
    ):
        """``cur``: (1-based terminal, conductor indices in ``dst`` order) whose OpenDSS
        currents give the element's phase currents."""
        z = np.atleast_2d(np.asarray(z, dtype=complex))
        if np.abs(z).max() < self.z_ideal:
            z = np.zeros_like(z)
        self.elems.append(
            dict(
                name=name,
                src=list(src),
                dst=list(dst),
                z=z,
                ratio2=float(ratio2),
                group=group,
                loss=loss,
                delta_up=delta_up,
                cur=cur,
                vref_to=vref_to,
            )
        )

    def shunt(self, nodes, y: np.ndarray) -> None:
        """A phase-frame shunt admittance matrix (pu) at ``nodes``."""
        if np.abs(y).max() > 0:
            self.shunts.append((tuple(nodes), np.asarray(y, dtype=complex)))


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
            buses = [_bus(b) for b in dss.CktElement.BusNames()]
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
    """Breadth-first depth of every bus from the source and each element's upstream terminal."""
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


# ---------------------------------------------------------------------------------- extraction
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
    where = f"case {case.name!r}"
    engine.solve(engine.default_scenario())
    kv_base: dict[str, float] = {}
    for bus in dss.Circuit.AllBusNames():
        dss.Circuit.SetActiveBus(bus)
        kv_base[bus.lower()] = dss.Bus.kVBase()

    def zbase(bus: str) -> float:
        if kv_base.get(bus, 0.0) <= 0:
            raise ValueError(f"{where}: bus {bus!r} has no voltage base (set VoltageBases)")
        return (kv_base[bus] * 1e3) ** 2 / (s_base_kva * 1e3)

    bld = _Builder(z_ideal)
    dss.Vsources.First()
    vs_name = f"Vsource.{dss.Vsources.Name().lower()}"
    source = _bus(dss.CktElement.BusNames()[0])
    src_nodes = [p for p in dss.CktElement.NodeOrder()[: dss.CktElement.NumPhases()]]
    y_src = _yprim(dss)[: len(src_nodes), : len(src_nodes)]
    emf = [bld.node(f"emf.{p}", "emf", p - 1, ()) for p in src_nodes]
    at_source = [bld.node(f"{source}.{p}", source, p - 1) for p in src_nodes]
    bld.element(
        vs_name,
        emf,
        at_source,
        np.linalg.inv(y_src) / zbase(source),
        (1, tuple(range(len(src_nodes)))),
        loss=False,
        vref_to=True,
    )

    regulator_group = {t: g for g, grp in enumerate(case.regulators) for t in grp.transformers}
    elements = _series_elements(dss)
    depth, seq = _orient(elements, source)
    secondary: dict[str, int] = {}  # secondary bus -> its equivalent (or lumped primary) node
    notes: list[str] = []
    for k in seq:
        name, buses, terms = elements[k]
        up_t = int(np.argmin([depth.get(b, 1 << 30) for b in buses]))
        dss.Circuit.SetActiveElement(name)
        if name.startswith("Transformer."):
            _transformer(
                dss,
                bld,
                name,
                buses,
                terms,
                up_t,
                kv_base,
                zbase,
                s_base_kva,
                regulator_group,
                secondaries,
                secondary,
                where,
            )
        else:
            _line(dss, bld, name, buses, terms, up_t, zbase, secondaries, secondary, where)

    _project_delta_upstream(bld)
    if secondaries == "equivalent" and secondary:
        notes.append(f"{len(secondary)} split-phase secondary buses as single-phase equivalents")
    if secondaries == "primary" and secondary:
        notes.append(f"{len(secondary)} split-phase secondary buses lumped onto their primary")
    from jaxvvo.micp.devices import assemble

    return assemble(engine, bld, s_base_kva, kv_base, secondary, notes, where)


def _transformer(
    dss,
    bld,
    name,
    buses,
    terms,
    up_t,
    kv_base,
    zbase,
    s_base,
    regulator_group,
    secondaries,
    secondary,
    where,
):
    short = name.split(".", 1)[1]
    t = dss.Transformers
    t.Name(short)
    nw, phases = t.NumWindings(), dss.CktElement.NumPhases()
    kva, pct_r, kvs, taps, delta = [], [], [], [], []
    for w in range(1, nw + 1):
        t.Wdg(w)
        kva.append(t.kVA())
        pct_r.append(t.R())
        kvs.append(t.kV() / (math.sqrt(3) if phases == 3 else 1.0))
        taps.append(t.Tap())
        delta.append(t.IsDelta())
    nll = _prop(dss, name, "%noloadloss") / 100 * kva[0] / s_base / phases
    imag = _prop(dss, name, "%imag") / 100 * kva[0] / s_base / phases
    if nw == 3 and phases == 1 and buses[1] == buses[2] and up_t == 0:
        prim = terms[0][0]
        up, x = buses[0], buses[1]
        if up in secondary:
            raise ValueError(f"{where}: {name} is fed from a split-phase secondary")
        src = bld.node(f"{up}.{prim}", up, prim - 1)
        if secondaries == "primary":
            secondary[x] = src
            bld.g[src] += nll
            bld.b[src] -= imag
            return
        xh, xt, xl = t.Xhl(), t.Xht(), t.Xlt()
        zh = (pct_r[0] + 1j * (xh + xt - xl) / 2) / 100
        zx = (pct_r[1] + 1j * (xh + xl - xt) / 2) / 100
        z = (zh + zx / 2) * s_base / kva[0]
        ratio = (kvs[1] * taps[1] / kv_base[x]) / (kvs[0] * taps[0] / kv_base[up])
        node = bld.node(f"{x}~s", x, prim - 1, tuple(f"{x}.{p}" for p in (1, 2)))
        secondary[x] = node
        bld.element(name, [src], [node], z, (2, (0,)), ratio2=ratio**2, vref_to=True)
        bld.g[node] += nll
        bld.b[node] -= imag
        return
    if nw != 2:
        raise ValueError(
            f"{where}: {name} has {nw} windings; the DistFlow model takes two-winding "
            "units and split-phase (center-tap) service transformers"
        )
    group = regulator_group.get(short, -1)
    if up_t != 0 and group >= 0:
        raise ValueError(
            f"{where}: regulator {name} is fed from its tapped winding; reverse "
            "regulators are not modelled"
        )
    if phases == 1 and any(delta):
        raise ValueError(f"{where}: single-phase delta {name} is not modelled")
    if up_t == 1:
        kvs, taps, delta = kvs[::-1], taps[::-1], delta[::-1]
    up, dn = buses[up_t], buses[1 - up_t]
    if up in secondary:
        raise ValueError(f"{where}: {name} is fed from a split-phase secondary")
    ph_up, ph_dn = terms[up_t][:phases], terms[1 - up_t][:phases]
    z = np.eye(phases) * (sum(pct_r) / 100 + 1j * t.Xhl() / 100) * s_base / (kva[0] / phases)
    if group >= 0:  # the tap is the decision; the model multiplies by tap^2
        ratio = (kvs[1] / kv_base[dn]) / (kvs[0] / kv_base[up])
    else:
        ratio = (kvs[1] * taps[1] / kv_base[dn]) / (kvs[0] * taps[0] / kv_base[up])
    src = [bld.node(f"{up}.{p}", up, p - 1) for p in ph_up]
    dst = [bld.node(f"{dn}.{p}", dn, p - 1) for p in ph_dn]
    bld.element(
        name,
        src,
        dst,
        z,
        (2 - up_t, tuple(range(phases))),
        ratio2=ratio**2,
        group=group,
        delta_up=bool(delta[0]) and phases == 3,
        vref_to=True,
    )
    for d in dst:
        bld.g[d] += nll
        bld.b[d] -= imag


def _line(dss, bld, name, buses, terms, up_t, zbase, secondaries, secondary, where):
    up, dn = buses[up_t], buses[1 - up_t]
    y = _yprim(dss)
    nc = len(terms[0])
    sel = [c for c in range(nc) if terms[0][c] > 0 and terms[1][c] > 0]
    s_up = [c + up_t * nc for c in sel]
    s_dn = [c + (1 - up_t) * nc for c in sel]
    ys = -y[np.ix_(s_up, s_dn)]
    z = np.linalg.inv(ys)
    p_up = [terms[up_t][c] for c in sel]
    p_dn = [terms[1 - up_t][c] for c in sel]
    if up in secondary:
        node = secondary[up]
        if secondaries == "primary":
            secondary[dn] = node
            return
        zb = zbase(dn)
        if len(sel) == 2:
            zeq = (z[0, 0] + z[1, 1] - z[0, 1] - z[1, 0]) / 4 / zb
        else:  # a single 120 V conductor: its own impedance (approximate)
            zeq = z[0, 0] / zb
        new = bld.node(f"{dn}~s", dn, bld.phase[node], tuple(f"{dn}.{p}" for p in (1, 2)))
        secondary[dn] = new
        bld.element(name, [node], [new], zeq, (2 - up_t, (sel[0],)))
        return
    srt = np.argsort(p_dn)
    zb_up, zb_dn = zbase(up), zbase(dn)
    src = [bld.node(f"{up}.{p_up[s]}", up, p_up[s] - 1) for s in srt]
    dst = [bld.node(f"{dn}.{p_dn[s]}", dn, p_dn[s] - 1) for s in srt]
    bld.element(
        name, src, dst, z[np.ix_(srt, srt)] / zb_dn, (2 - up_t, tuple(int(sel[s]) for s in srt))
    )
    sh_up = (y[np.ix_(s_up, s_up)] - ys)[np.ix_(srt, srt)] * zb_up
    sh_dn = (y[np.ix_(s_dn, s_dn)] - ys)[np.ix_(srt, srt)] * zb_dn
    bld.shunt(src, sh_up)
    bld.shunt(dst, sh_dn)


def _project_delta_upstream(bld) -> None:
    """Remove the zero sequence from elements that carry only a delta primary's flow."""
    feeding = {}
    children: dict[str, int] = {}
    for e, el in enumerate(bld.elems):
        for d in el["dst"]:
            feeding.setdefault(d, e)
        for b in {bld.bus[s] for s in el["src"]}:
            children[b] = children.get(b, 0) + 1
    proj = np.eye(3) - np.ones((3, 3)) / 3
    for el in bld.elems:
        if not el["delta_up"]:
            continue
        bus = bld.bus[el["src"][0]]
        e = feeding.get(el["src"][0])
        while e is not None and children.get(bus, 0) == 1:
            anc = bld.elems[e]
            if len(anc["dst"]) != 3:
                break
            anc["z"] = proj @ anc["z"] @ proj
            bus = bld.bus[anc["src"][0]]
            e = feeding.get(anc["src"][0])
