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
:func:`powerflow.kernels._dense_kernel`), and Anderson mixing. Same fixed point and iterates as
the sweep kernel. Readout matrices ``(Zr, Hr, Wr)`` then give every node voltage of a region from
the converged sources and its top voltages, and the root's ``K`` the current drawn from the
source, so no sweep runs at all. Built in float64 from row-combined sources and outputs, they
keep float32 accurate where a sweep is ill-conditioned (a floating delta winding's zero
sequence, fixed only by ppm_antifloat).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

__all__ = ["DensePlan", "DenseRegion", "build_dense"]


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
    """

    regions: tuple
    edges: tuple
    n_y: int
    y_base: np.ndarray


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
      rows_of: per bus with nodes, its network rows (one per present slot, in slot order).
      n_rows: the network's row count (ground last).

    Returns (DensePlan, params per region ``(Zt, Ht, Kt, W, Zrt, Hrt, Wr)`` transposed for
    ``y @ M``; ``Kt`` is, at the root, the current the sources draw from the source, in the
    root's compact slots; ``(Zrt, Hrt, Wr)`` read the region's node voltages).
    """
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
    tops = [tree.root] + [c for c, _, _ in ideal_edges]
    region = np.full(n, -1, dtype=np.int64)
    for r, t in enumerate(tops):
        region[t] = r
    for b in order:
        if region[b] < 0:
            region[b] = region[tree.parent[b]]
    edge_of_top = {c: k for k, (c, _, _) in enumerate(ideal_edges)}
    rs = slots[tree.root]
    zr = np.zeros((3, 3), complex)
    zr[np.ix_(rs, rs)] = np.linalg.inv(root_y3[np.ix_(rs, rs)])
    er = zr @ e_full3

    def reg_of_row(k):
        a, b = row_nodes[k]
        return region[(a or b)[0]]

    rows_in = [[k for k in range(len(row_nodes)) if reg_of_row(k) == r] for r in range(len(tops))]
    lags_in = [[k for k, b in enumerate(lag_buses) if region[b] == r] for r in range(len(tops))]
    edges_in = [
        [k for k, (c, _, _) in enumerate(ideal_edges) if region[tree.parent[c]] == r]
        for r in range(len(tops))
    ]
    down = sorted(range(len(tops)), key=lambda r: depth[tops[r]])  # top-down
    starts, y_pos = {}, 0
    for r in down:
        starts[r] = y_pos
        y_pos += len(rows_in[r]) + 3 * len(lags_in[r]) + 3 * len(edges_in[r])
    y_base = np.ones(y_pos)
    edge_off = {}
    for r in down:
        p = starts[r]
        for k in rows_in[r]:
            y_base[p] = bus_base[(row_nodes[k][0] or row_nodes[k][1])[0]]
            p += 1
        for k in lags_in[r]:
            y_base[p : p + 3] = bus_base[lag_buses[k]]
            p += 3
        for k in edges_in[r]:
            edge_off[k] = p - starts[r]
            y_base[p : p + 3] = bus_base[tree.parent[ideal_edges[k][0]]]
            p += 3

    cdt = jnp.complex128 if jnp.dtype(dtype) == jnp.float64 else jnp.complex64
    infos, params = [], []
    for r in reversed(down):  # bottom-up
        top, root = tops[r], r == 0
        buses = [b for b in range(n) if region[b] == r]
        # sources, as drawn node currents: rows (+a, -b), lag entries (3), edge primaries (3)
        srcs = []
        for k in rows_in[r]:
            srcs.append(
                [
                    (nd, sign)
                    for nd, sign in zip(row_nodes[k], (1.0, -1.0), strict=True)
                    if nd is not None
                ]
            )
        for k in lags_in[r]:  # compact slots of the bus, as the network's lag_y
            bs = slots[lag_buses[k]]
            srcs.extend([[((lag_buses[k], bs[c]), 1.0)] if c < len(bs) else [] for c in range(3)])
        for k in edges_in[r]:
            p = tree.parent[ideal_edges[k][0]]
            srcs.extend([[((p, s), 1.0)] for s in range(3)])
        outs = srcs  # outputs read the same combinations (row voltage = V_a - V_b)
        m = len(srcs)
        src = np.zeros((n, 3, m), complex)
        for i, terms in enumerate(srcs):
            for (b, s), sign in terms:
                if s in slots[b]:
                    src[b, s, i] += sign

        def read(v, outs=outs):
            out = np.zeros((len(outs), v.shape[-1]), complex)
            for i, terms in enumerate(outs):
                for (b, s), sign in terms:
                    out[i] += sign * v[b, s]
            return out

        out_rows = [(b, s_) for b in buses if b in rows_of for s_ in slots[b]]

        def read_rows(v, out_rows=out_rows):
            return (
                np.stack([v[b, s_] for b, s_ in out_rows])
                if out_rows
                else np.zeros((0, *v.shape[2:]), complex)
            )

        if root:
            v, e = _probe(tree, ports, buses, top, True, src, None, zr, np.zeros(3), depth)
            v0, _ = _probe(
                tree, ports, buses, top, True, np.zeros((n, 3, 1), complex), None, zr, er, depth
            )
            z, w = read(v), read(v0)[:, 0]
            h = np.zeros((m, 3), complex)
            kmat = np.zeros((3, m), complex)
            kmat[: len(rs)] = e[rs]  # compact slots of the root, as the network's root rows
            zrd, hrd, wrd = read_rows(v), np.zeros((len(out_rows), 3), complex), read_rows(v0)[:, 0]
        else:
            v, e = _probe(tree, ports, buses, top, False, src, np.zeros((3, m)), None, None, depth)
            vt, _ = _probe(
                tree,
                ports,
                buses,
                top,
                False,
                np.zeros((n, 3, 3), complex),
                np.eye(3, dtype=complex),
                None,
                None,
                depth,
            )
            z, h, w, kmat = read(v), read(vt), np.zeros(m, complex), e
            zrd, hrd, wrd = read_rows(v), read_rows(vt), np.zeros(len(out_rows), complex)
        edge = edge_of_top.get(top, -1)
        infos.append(
            DenseRegion(
                rows=np.asarray(rows_in[r], dtype=np.int64),
                lags=np.asarray(lags_in[r], dtype=np.int64),
                edges=np.asarray(edges_in[r], dtype=np.int64),
                y_start=starts[r],
                y_size=m,
                edge=edge,
                out_rows=np.asarray(
                    [rows_of[b][slots[b].index(s_)] for b, s_ in out_rows], dtype=np.int64
                ),
            )
        )
        params.append(
            tuple(jnp.asarray(x, dtype=cdt) for x in (z.T, h.T, kmat.T, w, zrd.T, hrd.T, wrd))
        )
    edges = []
    for k, (c, g, inv) in enumerate(ideal_edges):
        valid = np.asarray([s in slots[c] for s in range(3)])
        edges.append(
            (
                starts[region[tree.parent[c]]],
                edge_off[k],
                np.where(valid, g, 0),
                np.full(3, bool(inv)),
                valid,
            )
        )
    present = np.sort([rows_of[b][c] for b in rows_of for c in range(len(slots[b]))])
    covered = np.sort(np.concatenate([r.out_rows for r in infos]))
    if not np.array_equal(covered, present) or present[-1] >= n_rows - 1:
        raise AssertionError("dense regions must read every node row once")
    plan = DensePlan(
        regions=tuple(infos),
        edges=tuple(edges),
        n_y=y_pos,
        y_base=np.where(y_base > 0, y_base, 1.0),
    )
    return plan, tuple(params)
