"""The tree a walk of a compiled circuit collects: phase nodes, series elements and shunts.

:func:`jaxvvo.micp.walk.walk` fills a :class:`Tree` from the source outwards (one
:class:`Element` per series element); :mod:`jaxvvo.micp.devices` places loads, PV units and
capacitors on its nodes (:meth:`Tree.node_at`); :func:`jaxvvo.micp.network.from_opendss` turns
it into a :class:`~jaxvvo.micp.network.BranchNetwork`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Element", "Tree", "bus_name"]


def bus_name(name: str) -> str:
    """The bus of an OpenDSS bus reference (``"b1.1.2"`` -> ``"b1"``), lower case."""
    return name.split(".")[0].lower()


@dataclass(eq=False)
class Element:
    """One series element of the tree.

    Attributes:
      name: OpenDSS name (``Line.l1``).
      src, dst: upstream and downstream nodes, one per branch phase (same order).
      z: series impedance matrix (pu), branch-phase order; zero for an ideal conductor.
      current: (1-based terminal, conductor indices in ``dst`` order) of the OpenDSS currents
        that give the element's phase currents.
      ratio2: squared fixed ratio on the upstream side.
      group: regulator group of a variable tap, -1 for none.
      loss: counts in the loss total (OpenDSS counts power-delivery elements only).
      delta_up: a three-phase unit with a delta primary (its feeding elements lose the zero
        sequence).
      vref_to: take reference voltage ratios at the downstream node.
    """

    name: str
    src: list[int]
    dst: list[int]
    z: np.ndarray
    current: tuple[int, tuple[int, ...]]
    ratio2: float = 1.0
    group: int = -1
    loss: bool = True
    delta_up: bool = False
    vref_to: bool = False


@dataclass(eq=False)
class Tree:
    """Nodes, elements and shunts collected while walking, with the case data the walk reads.

    Nodes (parallel lists, in creation order): ``names`` (``bus.k``, ``bus~s``, ``emf.k``),
    ``phase`` (0, 1, 2), ``bus``, ``g`` and ``b`` (constant diagonal shunt admittance, pu),
    ``dss`` (the OpenDSS node names each stands for); ``index`` maps a name to its node.
    ``secondary`` maps a split-phase secondary bus to the node standing for it (its equivalent,
    or the lumped primary node); ``notes`` are remarks for the network's report.
    """

    kv_base: dict[str, float]
    s_base_kva: float
    secondaries: str
    z_ideal: float
    regulator_group: dict[str, int]
    where: str
    index: dict[str, int] = field(default_factory=dict)
    names: list[str] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)
    bus: list[str] = field(default_factory=list)
    g: list[float] = field(default_factory=list)
    b: list[float] = field(default_factory=list)
    dss: list[tuple[str, ...]] = field(default_factory=list)
    elements: list[Element] = field(default_factory=list)
    shunts: list[tuple[tuple[int, ...], np.ndarray]] = field(default_factory=list)
    secondary: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def z_base(self, bus: str) -> float:
        """Impedance base (ohm) of ``bus`` at the per-phase power base."""
        if self.kv_base.get(bus, 0.0) <= 0:
            raise ValueError(f"{self.where}: bus {bus!r} has no voltage base (set VoltageBases)")
        return (self.kv_base[bus] * 1e3) ** 2 / (self.s_base_kva * 1e3)

    def node(self, name: str, bus: str, phase: int, dss_nodes: tuple[str, ...] | None = None):
        """The node called ``name``, created on first use."""
        if name not in self.index:
            self.index[name] = len(self.names)
            self.names.append(name)
            self.phase.append(phase)
            self.bus.append(bus)
            self.g.append(0.0)
            self.b.append(0.0)
            self.dss.append((name,) if dss_nodes is None else dss_nodes)
        return self.index[name]

    def node_at(self, bus: str, phase_node: int, what: str) -> int:
        """The node of OpenDSS node ``bus.phase_node`` that a device ``what`` sits on."""
        if bus in self.secondary:
            return self.secondary[bus]
        key = f"{bus}.{phase_node}"
        if key not in self.index:
            raise ValueError(
                f"{self.where}: {what} sits on node {key}, which the walk from the source did "
                "not reach"
            )
        return self.index[key]

    def add_element(self, name, src, dst, z, current, **attributes) -> None:
        """A series element (:class:`Element`'s fields); impedances below ``z_ideal`` vanish."""
        z = np.atleast_2d(np.asarray(z, dtype=complex))
        if np.abs(z).max() < self.z_ideal:
            z = np.zeros_like(z)
        if "ratio2" in attributes:
            attributes["ratio2"] = float(attributes["ratio2"])
        self.elements.append(Element(name, list(src), list(dst), z, current, **attributes))

    def add_shunt(self, nodes, y: np.ndarray) -> None:
        """A phase-frame shunt admittance matrix (pu) at ``nodes``."""
        if np.abs(y).max() > 0:
            self.shunts.append((tuple(nodes), np.asarray(y, dtype=complex)))

    def add_no_load(self, node: int, g: float, b_magnetizing: float) -> None:
        """A transformer's no-load branch at ``node``: conductance ``g``, susceptance
        ``-b_magnetizing`` (pu)."""
        self.g[node] += g
        self.b[node] -= b_magnetizing
