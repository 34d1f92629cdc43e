"""The static part of a network: its sweep plan, node layout and index tables.

Buses are grouped by *height* (the longest distance to a leaf below them), so the backward
sweep runs height 0, 1, ... and the forward sweep the reverse, and all leaves are one stage
however deep they sit. Wide heights become single :class:`Block` steps with exact node counts
per class ``(p_u, p_d)`` (nodes touched at the parent, nodes of the bus); runs of narrow heights
become :class:`Run` stages scanned step by step at a fixed width, with a one-node and a
three-node class; regulators are :class:`IdealStage` stages in between. Every step owns one
contiguous range of state rows. A :class:`Plan` is hashed by identity, so a jitted solve
compiles once per network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from powerflow.topology import Tree, compact_ports, heights

if TYPE_CHECKING:
    from powerflow.dense import DensePlan

__all__ = ["Block", "IdealStage", "Plan", "Run", "heights", "plan_stages", "run_layout"]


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
    ``1/t`` instead of ``t``).
    """

    child: np.ndarray
    parent: np.ndarray
    group: np.ndarray
    inverse: np.ndarray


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
