"""Dense kernel for small feeders: the linear network as a few matrix products per iteration.

On a small feeder the sweep's cost is the number of XLA operations it takes (one per tree level
and class), not arithmetic. Here the network is cut at its regulators (ideal transformers) into
*regions*; inside a region everything is linear and fixed, so the map from current sources to
the voltages the iteration needs is precomputed as dense matrices (float64, host side, by
probing the exact Norton-folded sweep of :mod:`powerflow.network`).

The iteration lives in *row space*: its state ``y`` is, region by region, the voltage across
each load and generator row, the voltages of the lagged shunts' nodes (switched capacitors, the
subtree behind a regulator) and of the regulators' primary nodes. Its sources are the row
currents, the lagged shunts' currents and, for a region with regulators below it, their draws.
Per region, with ``P`` placing sources on nodes and ``O`` reading outputs off them:

* ``e = K' s`` (``K' = K P``): the current the region draws at its top;
* ``y = W' + Z' s + H' v_top`` (``Z' = O Z P``, ``H' = O H``, ``W' = O W``).

An iteration is the load model, the regions bottom-up (``e``, times the tap, into the parent)
and top-down (``y``), each one matrix product (in real arithmetic, batch-last, see
:mod:`powerflow.dense_kernel`), and Anderson mixing. Same fixed point and iterates as
the sweep kernel. Readout matrices ``(Zr, Hr, Wr)`` then give every node voltage of a region from
the converged sources and its top voltages, and the root's ``K`` the current drawn from the
source, so no sweep runs at all. Built in float64 from row-combined sources and outputs, they
keep float32 accurate where a sweep is ill-conditioned (a floating delta winding's zero
sequence, fixed only by ppm_antifloat). :func:`build_dense` cuts the tree into regions, lays
out the state region by region and probes each region for its :class:`RegionMatrices`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from powerflow.types import complex_dtype

__all__ = ["DensePlan", "DenseRegion", "RegionMatrices", "build_dense"]


@dataclass(frozen=True, eq=False)
class DenseRegion:
    """One region of the dense kernel (bottom-up order in :class:`DensePlan`).

    Attributes:
      rows: [r] injection rows of the region (indices into the network's rows).
      lags: [l] lagged-shunt entries of the region.
      edges: [c] regulator edges below the region (indices into ``DensePlan.edges``).
      y_start, y_size: the region's block of the state ``y``: rows, then 3 per lag entry,
        then 3 per edge (its primary nodes).
      edge: the edge feeding this region (``-1`` at the root).
      out_rows: [o] the network rows (node voltages) of the region's buses, which the readout
        matrices ``(Zr, Hr, Wr)`` give once the iteration has converged.
    """

    rows: np.ndarray
    lags: np.ndarray
    edges: np.ndarray
    y_start: int
    y_size: int
    edge: int
    out_rows: np.ndarray


@dataclass(frozen=True, eq=False)
class DensePlan:
    """Static part of the dense kernel.

    Attributes:
      regions: bottom-up (children before parents), the root region last.
      edges: per regulator edge ``(start of the parent region's block, offset of its primary
        nodes in that block, group[3], inverse[3], valid[3])`` per actual slot of the regulated
        bus.
      n_y: size of the state.
      y_base: [n_y] line-to-neutral base voltage (V) of each entry, for the per-unit test.
      y_rows: [n_y, 2] the network rows whose voltages give each entry, ``v[a] - v[b]``
        (ground where a side is absent): the state of given node voltages (a warm start).
    """

    regions: tuple
    edges: tuple
    n_y: int
    y_base: np.ndarray
    y_rows: np.ndarray | None = None


class RegionMatrices(NamedTuple):
    """One region's matrices (complex, the network's dtype), each stored transposed,
    ``[inputs, outputs]``, for ``inputs @ M``; ``m`` the region's state entries (and
    sources), ``o`` its node rows.

    Attributes:
      state_sources: [m, m] ``Z'^T``, the state from the region's sources.
      state_top: [3, m] ``H'^T``, the state from its top voltages (zero at the root).
      draw_sources: [m, 3] ``K'^T``, the current the region draws at its top; at the root,
        from the source, in the root's compact slots.
      state_no_load: [m] ``W'``, the state without sources (zero below a regulator).
      nodes_sources: [m, o] ``Zr^T``, the node voltages from the sources (readout).
      nodes_top: [3, o] ``Hr^T``, from the top voltages.
      nodes_no_load: [o] ``Wr``, without sources.
    """

    state_sources: jnp.ndarray
    state_top: jnp.ndarray
    draw_sources: jnp.ndarray
    state_no_load: jnp.ndarray
    nodes_sources: jnp.ndarray
    nodes_top: jnp.ndarray
    nodes_no_load: jnp.ndarray


def _probe(tree, ports, buses, top, root, src, probes, root_z, root_e, depth):
    """The exact region sweep on numpy arrays: ``src`` [nb, 3, P] drawn currents, ``probes``
    [3, P] top voltages (non-root). Returns (V [nb, 3, P], current drawn at the top [3, P])."""
    order = sorted(buses, key=lambda b: -depth[b])
    j = src.copy()
    for b in order:
        if b != top:
            j[tree.parent[b]] += ports[b][2] @ j[b]
    v = np.zeros_like(src)
    v[top] = root_e[:, None] - root_z @ j[top] if root else probes
    for b in reversed(order):
        if b != top:
            v[b] = ports[b][0] @ v[tree.parent[b]] + ports[b][1] @ j[b]
    return v, j[top]


class _Regions(NamedTuple):
    """The tree cut at its regulators.

    Attributes:
      tops: per region its top bus (the root first, then each edge's regulated bus).
      of_bus: [nb] each bus's region.
      rows, lags, edges: per region its injection rows, lagged-shunt entries and the regulator
        edges right below it.
      top_down: the regions by the depth of their tops.
      depth: [nb] each bus's depth in the tree.
    """

    tops: list
    of_bus: np.ndarray
    rows: list
    lags: list
    edges: list
    top_down: list
    depth: np.ndarray


class _StateLayout(NamedTuple):
    """Where each region's block starts in the state (``start``), each edge's primary nodes
    in its parent's block (``edge_offset``), and the base voltage (V) of every entry."""

    start: dict
    edge_offset: dict
    y_base: np.ndarray


def _depths(tree):
    """``(breadth-first order from the root, depth [nb])``."""
    n = tree.parent.size
    depth = np.zeros(n, dtype=np.int64)
    order = [tree.root]
    children = [[] for _ in range(n)]
    for b in range(n):
        if tree.parent[b] >= 0:
            children[tree.parent[b]].append(b)
    for b in order:
        for c in children[b]:
            depth[c] = depth[b] + 1
            order.append(c)
    return order, depth


def _regions(tree, row_nodes, lag_buses, ideal_edges) -> _Regions:
    """Cut the tree at every regulator edge and sort rows, lags and edges into the regions."""
    order, depth = _depths(tree)
    tops = [tree.root] + [c for c, _, _ in ideal_edges]
    of_bus = np.full(tree.parent.size, -1, dtype=np.int64)
    for r, t in enumerate(tops):
        of_bus[t] = r
    for b in order:
        if of_bus[b] < 0:
            of_bus[b] = of_bus[tree.parent[b]]
    regions = range(len(tops))
    row_region = [of_bus[(a or b)[0]] for a, b in row_nodes]
    return _Regions(
        tops=tops,
        of_bus=of_bus,
        rows=[[k for k, rr in enumerate(row_region) if rr == r] for r in regions],
        lags=[[k for k, b in enumerate(lag_buses) if of_bus[b] == r] for r in regions],
        edges=[
            [k for k, (c, _, _) in enumerate(ideal_edges) if of_bus[tree.parent[c]] == r]
            for r in regions
        ],
        top_down=sorted(regions, key=lambda r: depth[tops[r]]),
        depth=depth,
    )


def _state_layout(tree, regions: _Regions, row_nodes, lag_buses, ideal_edges, bus_base):
    """Blocks of the state, top-down: per region its rows, 3 per lag entry, 3 per edge."""
    start, pos = {}, 0
    for r in regions.top_down:
        start[r] = pos
        pos += len(regions.rows[r]) + 3 * len(regions.lags[r]) + 3 * len(regions.edges[r])
    y_base = np.ones(pos)
    edge_offset = {}
    for r in regions.top_down:
        p = start[r]
        for k in regions.rows[r]:
            y_base[p] = bus_base[(row_nodes[k][0] or row_nodes[k][1])[0]]
            p += 1
        for k in regions.lags[r]:
            y_base[p : p + 3] = bus_base[lag_buses[k]]
            p += 3
        for k in regions.edges[r]:
            edge_offset[k] = p - start[r]
            y_base[p : p + 3] = bus_base[tree.parent[ideal_edges[k][0]]]
            p += 3
    return _StateLayout(start=start, edge_offset=edge_offset, y_base=y_base)


def _region_terms(tree, slots, regions: _Regions, r, row_nodes, lag_buses, ideal_edges):
    """Region ``r``'s sources as drawn node currents, ``[((bus, slot), sign), ...]`` each:
    rows (+a, -b), lag entries (3, the bus's compact slots as the network's ``lag_y``), edge
    primaries (3). The state reads the same combinations (a row's voltage is V_a - V_b)."""
    terms = []
    for k in regions.rows[r]:
        terms.append(
            [
                (nd, sign)
                for nd, sign in zip(row_nodes[k], (1.0, -1.0), strict=True)
                if nd is not None
            ]
        )
    for k in regions.lags[r]:
        bs = slots[lag_buses[k]]
        terms.extend([[((lag_buses[k], bs[c]), 1.0)] if c < len(bs) else [] for c in range(3)])
    for k in regions.edges[r]:
        p = tree.parent[ideal_edges[k][0]]
        terms.extend([[((p, s), 1.0)] for s in range(3)])
    return terms


def _combine(terms, v):
    """[len(terms), P] the combinations ``terms`` of node voltages ``v`` [nb, 3, P]."""
    out = np.zeros((len(terms), v.shape[-1]), complex)
    for i, combination in enumerate(terms):
        for (b, s), sign in combination:
            out[i] += sign * v[b, s]
    return out


def _at_nodes(nodes, v):
    """[o, P] the voltages ``v`` [nb, 3, P] at ``nodes`` ``[(bus, slot), ...]``."""
    if not nodes:
        return np.zeros((0, *v.shape[2:]), complex)
    return np.stack([v[b, s] for b, s in nodes])


def _region_matrices(
    tree, ports, slots, regions, r, terms, out_nodes, root_z, root_e
) -> RegionMatrices:
    """Region ``r``'s matrices (complex128, host side), from unit probes of the exact region
    sweep: unit sources, unit top voltages and, at the root, the source alone."""
    n, m = tree.parent.size, len(terms)
    top, buses = regions.tops[r], [b for b in range(n) if regions.of_bus[b] == r]
    src = np.zeros((n, 3, m), complex)
    for i, combination in enumerate(terms):
        for (b, s), sign in combination:
            if s in slots[b]:
                src[b, s, i] += sign

    def probe(sources, top_voltages, emf):
        return _probe(
            tree, ports, buses, top, r == 0, sources, top_voltages, root_z, emf, regions.depth
        )

    if r == 0:
        v, e = probe(src, None, np.zeros(3))
        v0, _ = probe(np.zeros((n, 3, 1), complex), None, root_e)
        draw = np.zeros((3, m), complex)
        rs = slots[tree.root]
        draw[: len(rs)] = e[rs]  # compact slots of the root, as the network's root rows
        return RegionMatrices(
            state_sources=_combine(terms, v).T,
            state_top=np.zeros((m, 3), complex).T,
            draw_sources=draw.T,
            state_no_load=_combine(terms, v0)[:, 0],
            nodes_sources=_at_nodes(out_nodes, v).T,
            nodes_top=np.zeros((len(out_nodes), 3), complex).T,
            nodes_no_load=_at_nodes(out_nodes, v0)[:, 0],
        )
    v, e = probe(src, np.zeros((3, m)), None)
    vt, _ = probe(np.zeros((n, 3, 3), complex), np.eye(3, dtype=complex), None)
    return RegionMatrices(
        state_sources=_combine(terms, v).T,
        state_top=_combine(terms, vt).T,
        draw_sources=e.T,
        state_no_load=np.zeros(m, complex),
        nodes_sources=_at_nodes(out_nodes, v).T,
        nodes_top=_at_nodes(out_nodes, vt).T,
        nodes_no_load=np.zeros(len(out_nodes), complex),
    )


def _edge_table(tree, slots, regions: _Regions, layout: _StateLayout, ideal_edges):
    """Per regulator edge ``(start of the parent region's block, offset of its primary
    nodes there, group[3], inverse[3], valid[3], ref[3])``, ``ref`` each slot's reference
    slot (:attr:`powerflow.topology.Tree.ideal_ref`; ``-1``: ground)."""
    edges = []
    for k, (c, g, inv) in enumerate(ideal_edges):
        valid = np.asarray([s in slots[c] for s in range(3)])
        edges.append(
            (
                layout.start[regions.of_bus[tree.parent[c]]],
                layout.edge_offset[k],
                np.where(valid, g, 0),
                np.full(3, bool(inv)),
                valid,
                np.where(valid, tree.ideal_ref[c], -1),
            )
        )
    return tuple(edges)


def build_dense(
    tree,
    ports,
    slots,
    root_y3,
    e_full3,
    row_nodes,
    lag_buses,
    ideal_edges,
    bus_base,
    dtype,
    rows_of,
    n_rows,
):
    """Dense row-space matrices of every region.

    Args:
      tree, ports: the Norton-folded tree (two-ports per bus on its 3 actual slots, ``None``
        for buses fed by an ideal transformer).
      slots: per bus its present actual slots.
      root_y3, e_full3: [3, 3] root admittance (folded) and [3] source current ``Y E``.
      row_nodes: per injection row ``((bus, slot) | None, (bus, slot) | None)``, actual slots,
        ``None`` for ground.
      lag_buses: per lagged-shunt entry its bus (3 actual-slot voltages each).
      ideal_edges: per regulator edge ``(child bus, group[3], inverse)``.
      bus_base: [nb] line-to-neutral base voltage (V) per bus.
      dtype: the network's float dtype (the matrices are its complex dtype).
      rows_of: per bus with nodes, its network rows (one per present slot, in slot order).
      n_rows: the network's row count (ground last).

    Returns ``(DensePlan, RegionMatrices per region)``, bottom-up.
    """
    regions = _regions(tree, row_nodes, lag_buses, ideal_edges)
    layout = _state_layout(tree, regions, row_nodes, lag_buses, ideal_edges, bus_base)
    rs = slots[tree.root]
    root_z = np.zeros((3, 3), complex)
    root_z[np.ix_(rs, rs)] = np.linalg.inv(root_y3[np.ix_(rs, rs)])
    root_e = root_z @ e_full3
    edge_of_top = {c: k for k, (c, _, _) in enumerate(ideal_edges)}
    cdt = complex_dtype(dtype)
    infos, params = [], []
    y_rows = np.full((layout.y_base.size, 2), n_rows - 1, dtype=np.int64)
    for r in reversed(regions.top_down):  # bottom-up
        terms = _region_terms(tree, slots, regions, r, row_nodes, lag_buses, ideal_edges)
        for i, combination in enumerate(terms):
            for (b, s), sign in combination:
                if b in rows_of and s in slots[b]:
                    y_rows[layout.start[r] + i, 0 if sign > 0 else 1] = rows_of[b][
                        slots[b].index(s)
                    ]
        buses = [b for b in range(tree.parent.size) if regions.of_bus[b] == r]
        out_nodes = [(b, s) for b in buses if b in rows_of for s in slots[b]]
        matrices = _region_matrices(
            tree, ports, slots, regions, r, terms, out_nodes, root_z, root_e
        )
        infos.append(
            DenseRegion(
                rows=np.asarray(regions.rows[r], dtype=np.int64),
                lags=np.asarray(regions.lags[r], dtype=np.int64),
                edges=np.asarray(regions.edges[r], dtype=np.int64),
                y_start=layout.start[r],
                y_size=len(terms),
                edge=edge_of_top.get(regions.tops[r], -1),
                out_rows=np.asarray(
                    [rows_of[b][slots[b].index(s)] for b, s in out_nodes], dtype=np.int64
                ),
            )
        )
        params.append(RegionMatrices(*(jnp.asarray(x, dtype=cdt) for x in matrices)))
    present = np.sort([rows_of[b][c] for b in rows_of for c in range(len(slots[b]))])
    covered = np.sort(np.concatenate([r.out_rows for r in infos]))
    if not np.array_equal(covered, present) or present[-1] >= n_rows - 1:
        raise AssertionError("dense regions must read every node row once")
    plan = DensePlan(
        regions=tuple(infos),
        edges=_edge_table(tree, slots, regions, layout, ideal_edges),
        n_y=layout.y_base.size,
        y_base=np.where(layout.y_base > 0, layout.y_base, 1.0),
        y_rows=y_rows,
    )
    return plan, tuple(params)
