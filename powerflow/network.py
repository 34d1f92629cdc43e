"""The network as the solver sees it: a static sweep plan plus numeric arrays.

:func:`from_arrays` builds a :class:`Network` from a feeder's extracted arrays
(:func:`powerflow.extract`). The network is a pytree whose leaves are the numeric parameters
(two-port blocks, source, load constants; float64 or float32) and whose static part, the
:class:`Plan`, fixes the topology: node layout, sweep stages and index tables. One jitted solve
serves every scenario of a network, and the numeric leaves can be vmapped (perturbed feeders).

Layout (batch-last, one row per node): each bus keeps its nodes in compact slots
``c = 0..p-1`` (its present nodes 1..3 in order), each node is one row of every state array
``[NR, B]``, and the last row is ground (always zero). Every sweep step owns a contiguous
range of rows (:mod:`powerflow.plan`), so it reads and writes its state with one slice each.
The two-ports are Norton-folded (:func:`powerflow.topology.fold`) and computed in float64 on
the host, then stored in the network's dtype.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from powerflow.dense import build_dense
from powerflow.extract import FeederArrays, UnsupportedElementError
from powerflow.plan import Block, IdealStage, Plan, Run, plan_stages, run_layout
from powerflow.topology import build_tree, fold

__all__ = ["Block", "IdealStage", "Network", "Plan", "Run", "default_float", "from_arrays"]


@struct.dataclass
class Network:
    """A feeder ready to solve: static :class:`Plan` plus numeric leaves (see module doc).

    Attributes (leaves):
      stage_params: per stage, its two-port blocks ``(A, B, C)`` (blocks: A [pd, pu, W],
        B [pd, pd, W], C [pu, pd, W]; runs: ``(A1, B1, C1)`` [K, w1] and ``(A3, B3, C3)``
        [K, 3, 3, w3]); ``()`` for ideal stages.
      dense_params: per dense region ``(Z, H, K, W, Zr, Hr, Wr)`` (see :mod:`powerflow.dense`).
      root_e, root_z: [3] Thevenin EMF (V) and [3, 3] impedance (ohm) at the root (source and
        the root's fixed shunts together).
      src_e, src_y: [3] the source's EMF (V) and [3, 3] admittance (S) alone.
      root_yf: [3, 3] what the network presents at the root besides its current sources
        (the folded subtrees and the root's shunts), for the source power.
      out_base: [N] line-to-neutral base voltage (V) of each output node.
      lag_y: [n, 3, 3] lagged shunt admittances (S).
      shunt_y: [s, 3, 3] shunt-element admittances (S), for the loss accounting.
      base: [NR] line-to-neutral base voltage (V) per row (1 where no node).
      row_share, row_vbase, row_vmin, row_vmax, row_vlow: [R] injection-row constants.
      row_model: [R] int 1 (PQ), 2 (Z), 5 (|I|), 11 (generator PQ).
      row_element: [R] int index into ``[loads, PV units, fixed generators]``.
      row_sign: [R] +1 draws (loads), -1 injects (generators).
      gen_fixed_kw, gen_fixed_kvar: [F] output of generators that are not PV units.
      tap_ratio0, cap_on0: [R], [C] the compiled controls (defaults).
    """

    plan: Plan = struct.field(pytree_node=False)
    stage_params: tuple
    dense_params: tuple
    root_e: jnp.ndarray
    root_z: jnp.ndarray
    src_e: jnp.ndarray
    src_y: jnp.ndarray
    root_yf: jnp.ndarray
    out_base: jnp.ndarray
    lag_y: jnp.ndarray
    shunt_y: jnp.ndarray
    base: jnp.ndarray
    row_share: jnp.ndarray
    row_vbase: jnp.ndarray
    row_vmin: jnp.ndarray
    row_vmax: jnp.ndarray
    row_vlow: jnp.ndarray
    row_model: jnp.ndarray
    row_element: jnp.ndarray
    row_sign: jnp.ndarray
    gen_fixed_kw: jnp.ndarray
    gen_fixed_kvar: jnp.ndarray
    tap_ratio0: jnp.ndarray
    cap_on0: jnp.ndarray

    @property
    def nodes(self) -> tuple[str, ...]:
        return self.plan.nodes

    @property
    def dtype(self):
        return self.base.dtype

    def scale_source(self, factor) -> Network:
        """The same feeder with the source EMF scaled by ``factor`` (e.g. its per-unit
        setting); jittable and vmappable, and it keeps the compiled plan."""
        # only the root region has no-load voltages W
        dense = tuple(
            (z, h, k, w * factor, zr, hr, wr * factor)
            for z, h, k, w, zr, hr, wr in self.dense_params
        )
        return self.replace(
            root_e=self.root_e * factor, src_e=self.src_e * factor, dense_params=dense
        )


# --------------------------------------------------------------------------- building
def default_float(dtype=None):
    """``dtype``, or float64 when x64 is enabled and float32 otherwise."""
    return (
        jnp.dtype(dtype)
        if dtype is not None
        else jnp.dtype(jax.dtypes.canonicalize_dtype(jnp.float64))
    )


def from_arrays(
    fa: FeederArrays,
    *,
    nodes: tuple[str, ...],
    n_pvs: int,
    n_groups: int,
    tap_ratio0: np.ndarray,
    cap_on0: np.ndarray,
    name: str = "circuit",
    dtype=None,
    width: int = 16,
    block_min: int = 48,
    dense_max: int = 64,
) -> Network:
    """Build a :class:`Network` from extracted arrays (see :func:`from_opendss`)."""
    dtype = default_float(dtype)
    tree = build_tree(fa, label=name)
    n = tree.parent.size
    shunt = np.zeros((n, 3, 3), complex)
    shunt[: len(fa.bus_names)] = fa.shunt
    ports, lag_norton, root_y = fold(tree, shunt)
    stages, slots, _h = plan_stages(tree, ports, width=width, block_min=block_min)

    # rows: root first, then stage by stage (backward order); every sweep step owns one
    # contiguous range of rows so that it reads and writes its state with single slices
    rows_of: dict[int, list[int]] = {tree.root: [0, 1, 2]}
    nxt = 3
    laid = []
    for kind, content in stages:
        if kind == "block":
            w, pd = len(content), content[0].pd
            for i, bus in enumerate(content):
                rows_of[bus.index] = [nxt + c * w + i for c in range(pd)]
            laid.append((kind, content, nxt))
            nxt += pd * w
        elif kind == "ideal":
            for b in content:
                rows_of[b] = [nxt + c for c in range(len(slots[b]))]
                nxt += len(slots[b])
            laid.append((kind, content, None))
        else:
            steps, w1, w3 = run_layout(content, width)
            unit = w1 + 3 * w3
            for k, (ones, many) in enumerate(steps):
                base = nxt + k * unit
                for i, bus in enumerate(ones):
                    rows_of[bus.index] = [base + i]
                for i, bus in enumerate(many):
                    rows_of[bus.index] = [base + w1 + c * w3 + i for c in range(bus.pd)]
            laid.append((kind, (steps, w1, w3), nxt))
            nxt += len(steps) * unit
    ground = nxt
    n_rows = nxt + 1

    def row(b: int, c: int) -> int:
        return rows_of[b][c]

    cdt = jnp.complex128 if jnp.dtype(dtype) == jnp.float64 else jnp.complex64

    def cz(x):
        return np.asarray(x, dtype=np.complex128)

    stage_list, params = [], []
    for kind, content, start in laid:
        if kind == "block":
            w = len(content)
            pu, pd = content[0].pu, content[0].pd
            up = np.array(
                [
                    [row(tree.parent[bus.index], int(bus.up_slots[j])) for bus in content]
                    for j in range(pu)
                ],
                dtype=np.int64,
            )
            mats = [np.stack([bus.ports[m] for bus in content], axis=-1) for m in range(4)]
            stage_list.append(Block(pu=pu, pd=pd, width=w, start=start, up_rows=up))
            params.append(tuple(jnp.asarray(cz(m), dtype=cdt) for m in mats[:3]))
        elif kind == "ideal":
            child, parent, group, inverse = [], [], [], []
            for b in content:
                p = tree.parent[b]
                for c, s in enumerate(slots[b]):
                    if tree.ideal[b][s] < 0:
                        raise UnsupportedElementError(f"bus {tree.names[b]!r}: unregulated node")
                    child.append(row(b, c))
                    parent.append(row(p, slots[p].index(s)))
                    group.append(tree.ideal[b][s])
                    inverse.append(bool(tree.ideal_inverse[b]))
            stage_list.append(
                IdealStage(
                    child=np.asarray(child),
                    parent=np.asarray(parent),
                    group=np.asarray(group),
                    inverse=np.asarray(inverse),
                )
            )
            params.append(())
        else:
            steps, w1, w3 = content
            k = len(steps)
            up1 = np.full((k, max(w1, 1)), ground, dtype=np.int64)
            up3 = np.full((k, 3, max(w3, 1)), ground, dtype=np.int64)
            m1 = [np.zeros((k, max(w1, 1)), complex) for _ in range(4)]
            m3 = [np.zeros((k, 3, 3, max(w3, 1)), complex) for _ in range(4)]
            for i, (ones, many) in enumerate(steps):
                for j, bus in enumerate(ones):
                    up1[i, j] = row(tree.parent[bus.index], int(bus.up_slots[0]))
                    for m in range(4):
                        m1[m][i, j] = bus.ports[m][0, 0]
                for j, bus in enumerate(many):
                    p = tree.parent[bus.index]
                    for c in range(bus.pu):
                        up3[i, c, j] = row(p, int(bus.up_slots[c]))
                    pa, pb, pc, pdm = bus.ports
                    m3[0][i, : bus.pd, : bus.pu, j] = pa
                    m3[1][i, : bus.pd, : bus.pd, j] = pb
                    m3[2][i, : bus.pu, : bus.pd, j] = pc
                    m3[3][i, : bus.pu, : bus.pu, j] = pdm
            up_all = np.concatenate([up1[:, :w1], up3[:, :, :w3].reshape(k, 3 * w3)], axis=1)
            stage_list.append(Run(steps=k, w1=w1, w3=w3, start=start, up=up_all))
            params.append(
                (
                    tuple(jnp.asarray(m, dtype=cdt) for m in m1[:3]),
                    tuple(jnp.asarray(m, dtype=cdt) for m in m3[:3]),
                )
            )

    # root
    rs = slots[tree.root]
    root_rows = np.full(3, ground, dtype=np.int64)
    root_rows[: len(rs)] = [row(tree.root, c) for c in range(len(rs))]
    yr = root_y[np.ix_(rs, rs)]
    zr = np.zeros((3, 3), complex)
    zr[: len(rs), : len(rs)] = np.linalg.inv(yr)
    e_full = fa.source_y @ fa.source_e
    er = np.zeros(3, complex)
    er[: len(rs)] = zr[: len(rs), : len(rs)] @ e_full[rs]
    src_e = np.zeros(3, complex)
    src_e[: len(rs)] = fa.source_e[rs]
    src_y = np.zeros((3, 3), complex)
    src_y[: len(rs), : len(rs)] = fa.source_y[np.ix_(rs, rs)]
    yf = np.zeros((3, 3), complex)
    yf[: len(rs), : len(rs)] = (root_y - fa.source_y)[np.ix_(rs, rs)]

    # map feeder padded nodes (3*bus + slot) to rows
    nbus_f = len(fa.bus_names)

    def frow(padded: int) -> int:
        if padded >= 3 * nbus_f:
            return ground
        b, s = divmod(int(padded), 3)
        if s not in slots[b]:
            raise UnsupportedElementError(f"bus {fa.bus_names[b]!r} has no node {s + 1}")
        return row(b, slots[b].index(s))

    # injection rows (loads then generators)
    L, G = fa.loads, fa.gens
    n_loads = len(fa.load_names)
    ra = [frow(x) for x in np.r_[L.node_a, G.node_a]]
    rb = [frow(x) for x in np.r_[L.node_b, G.node_b]]
    k_rows = np.asarray(sorted({r for r in ra + rb if r != ground}), dtype=np.int64)
    kidx = {r: i for i, r in enumerate(k_rows)}
    kg = len(k_rows)
    row_a = np.asarray([kidx.get(r, kg) for r in ra], dtype=np.int64)
    row_b = np.asarray([kidx.get(r, kg) for r in rb], dtype=np.int64)
    model = np.r_[L.model, np.full(G.model.size, 11)]
    element = np.r_[L.element, G.element + n_loads]
    sign = np.r_[np.ones(L.model.size), -np.ones(G.model.size)]

    # lagged shunts: switched capacitors and regulator ppm/magnetising terms
    lag_rows, lag_y, lag_unit, lag_bus = [], [], [], []
    sh_rows, sh_y, sh_unit, sh_bus = [], [], [], []

    def add(lists, b, y, unit):
        s = slots[b]
        if not s or np.abs(y).max() == 0:
            return
        r = np.full(3, ground, dtype=np.int64)
        r[: len(s)] = [row(b, c) for c in range(len(s))]
        m = np.zeros((3, 3), complex)
        m[: len(s), : len(s)] = y[np.ix_(s, s)]
        for lst, item in zip(lists, (r, m, unit, b), strict=True):
            lst.append(item)

    for b in range(n):
        add((lag_rows, lag_y, lag_unit, lag_bus), b, lag_norton[b], -1)
    for b in range(nbus_f):
        add((sh_rows, sh_y, sh_unit, sh_bus), b, fa.shunt[b], -1)
    for u in range(fa.cap_delta.shape[0]):
        for b in np.flatnonzero(np.abs(fa.cap_delta[u]).reshape(nbus_f, -1).max(axis=1) > 0):
            add((lag_rows, lag_y, lag_unit, lag_bus), int(b), fa.cap_delta[u, b], u)
            add((sh_rows, sh_y, sh_unit, sh_bus), int(b), fa.cap_delta[u, b], u)
    for lists in ((lag_rows, lag_y, lag_unit, lag_bus), (sh_rows, sh_y, sh_unit, sh_bus)):
        if not lists[0]:  # one inert entry keeps the arrays non-empty
            lists[0].append(np.full(3, ground))
            lists[1].append(np.zeros((3, 3)))
            lists[2].append(-1)
            lists[3].append(tree.root)

    base = np.ones(n_rows)
    real_rows = []
    kv_bus = np.r_[fa.bus_kv, np.zeros(n - nbus_f)]
    for b in range(n):
        if b not in rows_of:
            continue
        for c in range(len(slots[b])):
            base[row(b, c)] = kv_bus[b] * 1e3 if kv_bus[b] > 0 else 1.0
            if b < nbus_f:
                real_rows.append(row(b, c))
    for b in range(nbus_f, n):  # virtual buses: the base of their feeder bus
        for c in range(len(slots[b])):
            base[row(b, c)] = base[row(tree.parent[b], 0)] if tree.parent[b] >= 0 else 1.0
    out_rows = np.asarray([frow(x) for x in fa.node_index], dtype=np.int64)
    recovery = tuple(
        (pos_, np.asarray([frow(x) for x in src]), coef) for pos_, src, coef in fa.recovery
    )

    # dense kernel for small feeders (see powerflow.dense)
    dense_plan, dense_params = None, ()
    ideal_edges = [
        (b, tree.ideal[b], bool(tree.ideal_inverse[b])) for b in range(n) if tree.ideal[b][0] != -2
    ]
    lag_buses = lag_bus
    n_o = len(ra) + 3 * len(lag_buses) + 3 * len(ideal_edges)
    if dense_max and n_o <= dense_max:

        def node(x):
            if x >= 3 * nbus_f:
                return None
            return divmod(int(x), 3)

        row_nodes = [
            (node(x), node(y))
            for x, y in zip(np.r_[L.node_a, G.node_a], np.r_[L.node_b, G.node_b], strict=True)
        ]
        bus_base = np.zeros(n)
        for b in range(n):
            bus_base[b] = base[row(b, 0)] if slots[b] and b in rows_of else 1.0
        dense_plan, dense_params = build_dense(
            tree,
            ports,
            slots,
            root_y,
            e_full,
            row_nodes,
            lag_buses,
            ideal_edges,
            bus_base,
            dtype,
            {b: rows_of[b] for b in rows_of},
            n_rows,
        )

    plan = Plan(
        name=name,
        n_rows=n_rows,
        stages=tuple(stage_list),
        root_rows=root_rows,
        k_rows=k_rows,
        row_a=row_a,
        row_b=row_b,
        inj_a=np.asarray(ra, dtype=np.int64),
        inj_b=np.asarray(rb, dtype=np.int64),
        lag_rows=np.asarray(lag_rows, dtype=np.int64),
        lag_unit=np.asarray(lag_unit, dtype=np.int64),
        shunt_rows=np.asarray(sh_rows, dtype=np.int64),
        shunt_unit=np.asarray(sh_unit, dtype=np.int64),
        real_rows=np.asarray(real_rows, dtype=np.int64),
        out_rows=out_rows,
        recovery=recovery,
        n_loads=n_loads,
        n_pvs=n_pvs,
        n_groups=n_groups,
        n_caps=int(fa.cap_delta.shape[0]),
        nodes=tuple(nodes),
        dense=dense_plan,
    )
    f = jnp.dtype(dtype)
    return Network(
        plan=plan,
        stage_params=tuple(params),
        dense_params=dense_params,
        root_e=jnp.asarray(er, dtype=cdt),
        root_z=jnp.asarray(zr, dtype=cdt),
        src_e=jnp.asarray(src_e, dtype=cdt),
        src_y=jnp.asarray(src_y, dtype=cdt),
        root_yf=jnp.asarray(yf, dtype=cdt),
        out_base=jnp.asarray(fa.node_kv * 1e3, dtype=f),
        lag_y=jnp.asarray(np.asarray(lag_y, dtype=complex), dtype=cdt),
        shunt_y=jnp.asarray(np.asarray(sh_y, dtype=complex), dtype=cdt),
        base=jnp.asarray(base, dtype=f),
        row_share=jnp.asarray(np.r_[L.share, G.share], dtype=f),
        row_vbase=jnp.asarray(np.r_[L.vbase, G.vbase], dtype=f),
        row_vmin=jnp.asarray(np.r_[L.vminpu, G.vminpu], dtype=f),
        row_vmax=jnp.asarray(np.r_[L.vmaxpu, G.vmaxpu], dtype=f),
        row_vlow=jnp.asarray(np.r_[L.vlowpu, G.vlowpu], dtype=f),
        row_model=jnp.asarray(model, dtype=jnp.int32),
        row_element=jnp.asarray(element, dtype=jnp.int32),
        row_sign=jnp.asarray(sign, dtype=f),
        gen_fixed_kw=jnp.asarray(fa.gen_fixed_kw, dtype=f),
        gen_fixed_kvar=jnp.asarray(fa.gen_fixed_kvar, dtype=f),
        tap_ratio0=jnp.asarray(tap_ratio0, dtype=f),
        cap_on0=jnp.asarray(cap_on0, dtype=f),
    )
