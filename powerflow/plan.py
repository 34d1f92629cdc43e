"""The static part of a network: its sweep plan, node layout and index tables.

Buses are grouped by *height* (the longest distance to a leaf below them), so the backward
sweep runs height 0, 1, ... and the forward sweep the reverse, and all leaves are one stage
however deep they sit. Wide heights become single :class:`Block` steps with exact node counts
per class ``(p_u, p_d)`` (nodes touched at the parent, nodes of the bus); runs of narrow heights
become :class:`Run` stages scanned step by step at a fixed width, with a one-node and a
three-node class; regulators are :class:`IdealStage` stages in between. Every step owns one
contiguous range of state rows (:func:`lay_out_rows`: the root first, then stage by stage in
backward order), so that it reads and writes its state with single slices; :func:`build_stages`
gives each stage its index tables and two-port blocks. A :class:`Plan` is hashed by identity,
so a jitted solve compiles once per network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from powerflow.dense import DensePlan
from powerflow.elements import UnsupportedElementError
from powerflow.topology import Tree, compact_ports, heights

__all__ = [
    "Block",
    "IdealStage",
    "LaidStage",
    "Plan",
    "RowLayout",
    "Run",
    "build_stages",
    "heights",
    "lay_out_rows",
    "plan_stages",
    "run_layout",
]


@dataclass(frozen=True, eq=False)
class Block:
    """One sweep step with exact node counts: ``width`` buses of class ``(pu, pd)``.

    The step owns rows ``start + c * width + i`` (slot ``c`` of bus ``i``); ``up_rows``
    [pu, width] are the parent rows each branch touches (ground-padded).
    """

    pu: int
    pd: int
    width: int
    start: int
    up_rows: np.ndarray


@dataclass(frozen=True, eq=False)
class Run:
    """``steps`` sweep steps of a one-node class (``w1`` wide) and a three-node class (``w3``).

    Step ``k`` owns rows ``start + k * unit + ...`` (``unit = w1 + 3 * w3``): the one-node
    buses, then slot ``c`` of the three-node buses at ``w1 + c * w3 + i``. ``up`` [K, unit]
    are the parent rows in the same order.
    """

    steps: int
    w1: int
    w3: int
    start: int
    up: np.ndarray

    @property
    def unit(self) -> int:
        return self.w1 + 3 * self.w3


@dataclass(frozen=True, eq=False)
class IdealStage:
    """Ideal-transformer edges (regulators), one entry per regulated node.

    ``child`` / ``parent`` [n] rows, ``group`` [n] regulator group, ``inverse`` [n] (scale by
    ``1/t`` instead of ``t``). With line-to-line units (open-delta pairs), ``ref`` /
    ``ref_child`` [n] are the parent's / child's rows of each entry's reference node, and an
    entry with scale ``s`` is ``V_child = s V_parent + (1 - s) V_parent[ref]`` (the ground row
    for a line-to-ground entry, its own row for the common phase, which passes through);
    ``None`` where every unit is line-to-ground (``V_child = s V_parent``).
    """

    child: np.ndarray
    parent: np.ndarray
    group: np.ndarray
    inverse: np.ndarray
    ref: np.ndarray | None = None
    ref_child: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Plan:
    """Static structure of a network (hashed by identity: one compile per network).

    Attributes:
      name: the circuit's name.
      n_rows: rows of every state array ``NR``; the last one is ground.
      stages: backward-sweep order of :class:`Block`, :class:`Run`, :class:`IdealStage`.
      root_rows: [3] the root's rows (ground-padded).
      k_rows: [K] rows of the nodes loads and generators connect to.
      row_a, row_b: [R] per injection row, index into ``k_rows`` (``K``: ground).
      inj_a, inj_b: [R] the same nodes as state rows.
      lag_rows: [n, 3] rows of lagged shunts (capacitors, regulator ppm).
      lag_unit: [n] capacitor unit of each lagged shunt, ``-1`` for fixed.
      shunt_rows: [s, 3] rows of shunt elements (OpenDSS leaves them out of circuit losses).
      shunt_unit: [s] their capacitor unit, ``-1`` for fixed shunts.
      real_rows: [M] rows that carry a node (for the convergence test).
      out_rows: [N] row of each output node (``engine.nodes`` order).
      recovery: per eliminated node ``(position, rows [m], coef [m])``.
      n_loads, n_pvs, n_groups, n_caps: input sizes L, G, R, C.
      nodes: output node names.
      dense: the dense kernel's plan (:mod:`powerflow.dense`), ``None`` for large feeders.
    """

    name: str
    n_rows: int
    stages: tuple
    root_rows: np.ndarray
    k_rows: np.ndarray
    row_a: np.ndarray
    row_b: np.ndarray
    inj_a: np.ndarray
    inj_b: np.ndarray
    lag_rows: np.ndarray
    lag_unit: np.ndarray
    shunt_rows: np.ndarray
    shunt_unit: np.ndarray
    real_rows: np.ndarray
    out_rows: np.ndarray
    recovery: tuple
    n_loads: int
    n_pvs: int
    n_groups: int
    n_caps: int
    nodes: tuple = field(default=())
    dense: DensePlan | None = None

    @property
    def ground(self) -> int:
        return self.n_rows - 1


def plan_stages(tree: Tree, ports, *, width: int, block_min: int):
    """Group buses by height into blocks, runs and ideal stages (backward order)."""
    n = tree.parent.size
    slots = [list(np.flatnonzero(tree.slots[b])) for b in range(n)]
    h = heights(tree.parent, tree.root)
    buses = {}
    ideal = {}
    for b in range(n):
        if b == tree.root:
            continue
        if tree.ideal[b][0] != -2:
            ideal.setdefault(h[b], []).append(b)
        else:
            buses.setdefault(h[b], []).append(compact_ports(tree, b, slots, ports[b]))
    stages = []  # ("block", [bus...]) | ("run", [[bus per height]...]) | ("ideal", [b])
    run: list = []
    for level in range(h.max() + 1):
        group = buses.get(level, [])
        if len(group) > block_min:
            if run:
                stages.append(("run", run))
                run = []
            by_class = {}
            for bus in group:
                by_class.setdefault((bus.pu, bus.pd), []).append(bus)
            for key in sorted(by_class):
                stages.append(("block", by_class[key]))
        elif group:
            run.append(group)
        if level in ideal:
            if run:
                stages.append(("run", run))
                run = []
            stages.append(("ideal", ideal[level]))
    if run:
        stages.append(("run", run))
    return stages, slots, h


def run_layout(levels, width):
    """Steps of one run: per height, chunks of one-node and three-node buses."""
    steps = []
    for group in levels:
        ones = [b for b in group if b.pu == 1 and b.pd == 1]
        many = [b for b in group if not (b.pu == 1 and b.pd == 1)]
        k = max(math.ceil(len(ones) / width), math.ceil(len(many) / width), 1)
        w1 = math.ceil(len(ones) / k) if ones else 0
        w3 = math.ceil(len(many) / k) if many else 0
        for i in range(k):
            steps.append(
                (
                    ones[i * w1 : (i + 1) * w1] if w1 else [],
                    many[i * w3 : (i + 1) * w3] if w3 else [],
                )
            )
    w1 = max(len(s[0]) for s in steps)
    w3 = max(len(s[1]) for s in steps)
    return steps, w1, w3


# --------------------------------------------------------------------------- row layout
class LaidStage(NamedTuple):
    """One stage of :func:`plan_stages` placed on the rows: ``kind`` ``"block"`` (``content``
    its buses), ``"ideal"`` (its bus indices) or ``"run"`` (``(steps, w1, w3)`` of
    :func:`run_layout`); ``start`` its first row (``None`` for ideal stages, whose buses own
    scattered rows)."""

    kind: str
    content: object
    start: int | None


@dataclass(frozen=True, eq=False)
class RowLayout:
    """Which state rows each bus owns.

    Attributes:
      rows_of: bus -> its rows, one per present slot in slot order (the root: 0, 1, 2).
      stages: the stages placed, backward order.
      n_rows: rows of every state array ``NR``, ground (the last) included.
    """

    rows_of: dict[int, list[int]]
    stages: tuple[LaidStage, ...]
    n_rows: int

    @property
    def ground(self) -> int:
        return self.n_rows - 1

    def row(self, bus: int, slot: int) -> int:
        """The row of compact slot ``slot`` of ``bus``."""
        return self.rows_of[bus][slot]


def lay_out_rows(tree: Tree, stages, slots, *, width: int) -> RowLayout:
    """Rows of every bus: the root first, then stage by stage in backward order, each sweep
    step one contiguous range (a block's slot ``c`` of bus ``i`` at ``start + c * width + i``,
    a run as :class:`Run` describes)."""
    rows_of: dict[int, list[int]] = {tree.root: [0, 1, 2]}
    nxt = 3
    laid = []
    for kind, content in stages:
        if kind == "block":
            w, pd = len(content), content[0].pd
            for i, bus in enumerate(content):
                rows_of[bus.index] = [nxt + c * w + i for c in range(pd)]
            laid.append(LaidStage(kind, content, nxt))
            nxt += pd * w
        elif kind == "ideal":
            for b in content:
                rows_of[b] = [nxt + c for c in range(len(slots[b]))]
                nxt += len(slots[b])
            laid.append(LaidStage(kind, content, None))
        else:
            steps, w1, w3 = run_layout(content, width)
            unit = w1 + 3 * w3
            for k, (ones, many) in enumerate(steps):
                base = nxt + k * unit
                for i, bus in enumerate(ones):
                    rows_of[bus.index] = [base + i]
                for i, bus in enumerate(many):
                    rows_of[bus.index] = [base + w1 + c * w3 + i for c in range(bus.pd)]
            laid.append(LaidStage(kind, (steps, w1, w3), nxt))
            nxt += len(steps) * unit
    return RowLayout(rows_of=rows_of, stages=tuple(laid), n_rows=nxt + 1)


# --------------------------------------------------------------------------- stages
def _block_stage(tree: Tree, layout: RowLayout, buses, start: int):
    pu, pd = buses[0].pu, buses[0].pd
    up = np.array(
        [
            [layout.row(tree.parent[bus.index], int(bus.up_slots[j])) for bus in buses]
            for j in range(pu)
        ],
        dtype=np.int64,
    )
    blocks = tuple(
        np.asarray(np.stack([bus.ports[m] for bus in buses], axis=-1), dtype=np.complex128)
        for m in range(3)
    )
    return Block(pu=pu, pd=pd, width=len(buses), start=start, up_rows=up), blocks


def _ideal_stage(tree: Tree, layout: RowLayout, slots, buses) -> IdealStage:
    child, parent, group, inverse, ref, ref_child = [], [], [], [], [], []
    for b in buses:
        p = tree.parent[b]
        for c, s in enumerate(slots[b]):
            if tree.ideal[b][s] < 0:
                raise UnsupportedElementError(f"bus {tree.names[b]!r}: unregulated node")
            child.append(layout.row(b, c))
            parent.append(layout.row(p, slots[p].index(s)))
            group.append(tree.ideal[b][s])
            inverse.append(bool(tree.ideal_inverse[b]))
            r = tree.ideal_ref[b][s]
            ref.append(layout.ground if r < 0 else layout.row(p, slots[p].index(r)))
            ref_child.append(layout.ground if r < 0 else layout.row(b, slots[b].index(r)))
    line_to_line = bool((tree.ideal_ref[list(buses)] >= 0).any())
    return IdealStage(
        child=np.asarray(child),
        parent=np.asarray(parent),
        group=np.asarray(group),
        inverse=np.asarray(inverse),
        ref=np.asarray(ref) if line_to_line else None,
        ref_child=np.asarray(ref_child) if line_to_line else None,
    )


def _run_stage(tree: Tree, layout: RowLayout, steps, w1: int, w3: int, start: int):
    k = len(steps)
    up1 = np.full((k, max(w1, 1)), layout.ground, dtype=np.int64)
    up3 = np.full((k, 3, max(w3, 1)), layout.ground, dtype=np.int64)
    one_node = [np.zeros((k, max(w1, 1)), complex) for _ in range(3)]  # A1, B1, C1
    three_node = [np.zeros((k, 3, 3, max(w3, 1)), complex) for _ in range(3)]  # A3, B3, C3
    for i, (ones, many) in enumerate(steps):
        for j, bus in enumerate(ones):
            up1[i, j] = layout.row(tree.parent[bus.index], int(bus.up_slots[0]))
            for m in range(3):
                one_node[m][i, j] = bus.ports[m][0, 0]
        for j, bus in enumerate(many):
            p = tree.parent[bus.index]
            for c in range(bus.pu):
                up3[i, c, j] = layout.row(p, int(bus.up_slots[c]))
            a, b, c_, _d = bus.ports
            three_node[0][i, : bus.pd, : bus.pu, j] = a
            three_node[1][i, : bus.pd, : bus.pd, j] = b
            three_node[2][i, : bus.pu, : bus.pd, j] = c_
    up = np.concatenate([up1[:, :w1], up3[:, :, :w3].reshape(k, 3 * w3)], axis=1)
    return Run(steps=k, w1=w1, w3=w3, start=start, up=up), (tuple(one_node), tuple(three_node))


def build_stages(tree: Tree, layout: RowLayout, slots):
    """The sweep's stages and, per stage, its two-port blocks (complex128, host side): a
    block's ``(A, B, C)`` [p, q, W], a run's ``((A1, B1, C1) [K, w1], (A3, B3, C3)
    [K, 3, 3, w3])``, ``()`` for an ideal stage (see :class:`powerflow.network.Network`).

    Raises:
      UnsupportedElementError: a regulated bus has a node no regulator feeds.
    """
    stages, params = [], []
    for kind, content, start in layout.stages:
        if kind == "block":
            stage, blocks = _block_stage(tree, layout, content, start)
        elif kind == "ideal":
            stage, blocks = _ideal_stage(tree, layout, slots, content), ()
        else:
            stage, blocks = _run_stage(tree, layout, *content, start)
        stages.append(stage)
        params.append(blocks)
    return tuple(stages), tuple(params)
