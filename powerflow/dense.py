"""Dense kernel for small feeders: the linear network as a few matrix products per iteration.

On a small feeder the sweep's cost is the number of XLA operations it takes (one per tree level
and class), not arithmetic. Here the network is cut at its regulators (ideal transformers) into
*regions*; inside a region everything is linear and fixed, so the map from current sources to
the voltages the iteration needs is precomputed as dense matrices (float64, host side, by
probing the exact Norton-folded sweep of :mod:`powerflow.network`):

* ``e_r = K_r s_r``: current a region draws at its top from the ideal transformer above it;
* ``V_r = H_r v_top + Z_r s_r`` (+ the source's no-load voltages ``W`` in the root region),

over the nodes ``O`` that matter to the iteration: the loads' and generators' nodes, the lagged
shunts' nodes and the regulators' primary nodes. An iteration is then the load currents, the
regions bottom-up (``e``, scaled by the tap into the parent) and top-down (``V``), each a
small matrix product on ``[n, B]`` batch-last arrays, and Anderson mixing. The converged
injections go through one sparse sweep for the voltages of every node. Same fixed point, same
iterates as the sweep kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

__all__ = ["DensePlan", "build_dense"]


@dataclass(frozen=True, eq=False)
class DenseRegion:
    """One region: ``o`` [n] its O nodes (contiguous, in order); for a region below a
    regulator, per actual slot of its top bus: ``parent_o`` [3] the O node feeding it,
    ``group`` [3] the regulator group, ``inverse`` [3] (scale by 1/t), ``valid`` [3]."""

    o: np.ndarray
    parent_o: np.ndarray
    group: np.ndarray
    inverse: np.ndarray
    valid: np.ndarray
    root: bool


@dataclass(frozen=True, eq=False)
class DensePlan:
    """Static part of the dense kernel.

    Attributes:
      o_rows: [n_O] sparse-state row of each O node.
      regions: bottom-up order (children before parents); the root region last.
      row_a, row_b: [R] injection rows' nodes as O indices (``n_O``: ground).
      lag_o: [n, 3] lagged shunts' nodes as O indices (``n_O``: ground).
    """

    o_rows: np.ndarray
    regions: tuple
    row_a: np.ndarray
    row_b: np.ndarray
    lag_o: np.ndarray


def _probe(tree, ports, buses, top, root, src, probes, root_z, root_e):
    """Run the exact region sweep of the feeder tree on numpy arrays.

    ``src`` [nb, 3, P] current sources; ``probes`` [3, P] top voltages (non-root regions).
    Returns (V [nb, 3, P], exit current at the top [3, P]).
    """
    order = sorted(buses, key=lambda b: -_depth(tree, b))  # deepest first
    j = src.copy()
    for b in order:
        if b == top:
            continue
        j[tree.parent[b]] += ports[b][2] @ j[b]
    v = np.zeros_like(src)
    if root:
        v[top] = root_e[:, None] - root_z @ j[top]
    else:
        v[top] = probes
    for b in reversed(order):
        if b == top:
            continue
        a, bb = ports[b][0], ports[b][1]
        v[b] = a @ v[tree.parent[b]] + bb @ j[b]
    return v, j[top]


_DEPTH: dict = {}


def _depth(tree, b):
    key = (id(tree), b)
    if key not in _DEPTH:
        d, x = 0, b
        while tree.parent[x] >= 0:
            x = tree.parent[x]
            d += 1
        _DEPTH[key] = d
    return _DEPTH[key]


def build_dense(tree, ports, slots, rows_of, root_y3, e_full3, o_nodes, ideal_edges, dtype):
    """Dense matrices of every region.

    Args:
      tree, ports: the Norton-folded tree (ports per bus on the 3 actual slots, ``None`` for
        ideal-edge buses).
      slots: per bus its present actual slots.
      rows_of: per bus its sparse-state rows (compact slots).
      root_y3, e_full3: [3, 3] root admittance (folded) and [3] source current ``Y E``.
      o_nodes: set of (bus, compact slot) the iteration needs.
      ideal_edges: list of (child bus, per-slot group, inverse) regulator edges.

    Returns (o_nodes ordered region by region top-down, regions bottom-up, params per region).
    """
    n = tree.parent.size
    ideal_child = {c: (g, inv) for c, g, inv in ideal_edges}
    tops = [tree.root] + [c for c, _, _ in ideal_edges]
    region = np.full(n, -1, dtype=np.int64)
    for r, t in enumerate(tops):
        region[t] = r
    for b in sorted(range(n), key=lambda x: _depth(tree, x)):
        if region[b] < 0:
            region[b] = region[tree.parent[b]]
    down = sorted(range(len(tops)), key=lambda r: _depth(tree, tops[r]))  # top-down
    o_nodes = sorted(o_nodes, key=lambda x: (down.index(region[x[0]]), rows_of[x[0]][x[1]]))
    o_index = {node: i for i, node in enumerate(o_nodes)}
    rs = slots[tree.root]
    zr = np.zeros((3, 3), complex)
    zr[np.ix_(rs, rs)] = np.linalg.inv(root_y3[np.ix_(rs, rs)])
    er = zr @ e_full3
    cdt = jnp.complex128 if jnp.dtype(dtype) == jnp.float64 else jnp.complex64

    infos, params = [], []
    for r in reversed(down):  # bottom-up
        top = tops[r]
        buses = [b for b in range(n) if region[b] == r]
        o_r = [node for node in o_nodes if region[node[0]] == r]
        m = len(o_r)
        src = np.zeros((n, 3, m), complex)
        for k, (b, c) in enumerate(o_r):
            src[b, slots[b][c], k] = 1.0
        root = r == 0
        pick = lambda v, k, o_r=o_r: np.array([v[b, slots[b][c], k] for b, c in o_r])  # noqa: E731
        if root:
            v, e = _probe(tree, ports, buses, top, True, src, None, zr, np.zeros(3))
            v0, _ = _probe(
                tree, ports, buses, top, True, np.zeros((n, 3, 1), complex), None, zr, er
            )
            hv = np.zeros((m, 3), complex)
            w = pick(v0, 0) if m else np.zeros(0, complex)
            kmat = np.zeros((3, m), complex)
        else:
            v, e = _probe(tree, ports, buses, top, False, src, np.zeros((3, m)), None, None)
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
            )
            hv = np.stack([pick(vt, s) for s in range(3)], axis=1) if m else np.zeros((0, 3))
            w = np.zeros(m, complex)
            kmat = e
        z = np.stack([pick(v, k) for k in range(m)], axis=1) if m else np.zeros((0, 0))
        parent_o = np.zeros(3, dtype=np.int64)
        group = np.zeros(3, dtype=np.int64)
        inverse = np.zeros(3, dtype=bool)
        valid = np.zeros(3, dtype=bool)
        if not root:
            g, inv = ideal_child[top]
            p = tree.parent[top]
            for s in slots[top]:
                parent_o[s] = o_index[(p, slots[p].index(s))]
                group[s], inverse[s], valid[s] = g[s], inv, True
        infos.append(
            DenseRegion(
                o=np.asarray([o_index[x] for x in o_r], dtype=np.int64),
                parent_o=parent_o,
                group=group,
                inverse=inverse,
                valid=valid,
                root=root,
            )
        )
        params.append(tuple(jnp.asarray(x, dtype=cdt) for x in (z, hv, kmat, w)))
    return o_nodes, tuple(infos), tuple(params)
