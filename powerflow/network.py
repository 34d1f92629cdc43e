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

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from powerflow.dense import build_dense
from powerflow.elements import UnsupportedElementError
from powerflow.extract import FeederArrays
from powerflow.load_models import LoadFeatures, regime_table
from powerflow.plan import (
    Block,
    IdealStage,
    Plan,
    RowLayout,
    Run,
    build_stages,
    lay_out_rows,
    plan_stages,
)
from powerflow.topology import Tree, build_tree, fold
from powerflow.types import complex_dtype, default_float

__all__ = ["Block", "IdealStage", "Network", "Plan", "Run", "from_arrays"]


@struct.dataclass
class Network:
    """A feeder ready to solve: static :class:`Plan` plus numeric leaves (see module doc).

    Attributes (leaves):
      stage_params: per stage, its two-port blocks ``(A, B, C)`` (blocks: A [pd, pu, W],
        B [pd, pd, W], C [pu, pd, W]; runs: ``(A1, B1, C1)`` [K, w1] and ``(A3, B3, C3)``
        [K, 3, 3, w3]); ``()`` for ideal stages.
      dense_params: per dense region its :class:`powerflow.dense.RegionMatrices`.
      root_e, root_z: [3] Thevenin EMF (V) and [3, 3] impedance (ohm) at the root (source and
        the root's fixed shunts together).
      src_e, src_y: [3] the source's EMF (V) and [3, 3] admittance (S) alone.
      root_yf: [3, 3] what the network presents at the root besides its current sources
        (the folded subtrees and the root's shunts), for the source power.
      out_base: [N] line-to-neutral base voltage (V) of each output node.
      lag_y: [n, 3, 3] lagged shunt admittances (S).
      shunt_y: [s, 3, 3] shunt-element admittances (S), for the loss accounting.
      base: [NR] line-to-neutral base voltage (V) per row (1 where no node).
      row_share: [R] each injection row's share of its element's power.
      row_table: [R, K] the rows' load-model table (:mod:`powerflow.load_models`: regime
        thresholds, base voltage, sign, per-regime factors).
      row_model: [R] int OpenDSS load model 1-8, 11 (constant-PQ generator rows), 2 for
        constant-admittance generators.
      row_element: [R] int index into ``[loads, PV units, fixed generators]``.
      gen_fixed_kw, gen_fixed_kvar: [F] output of generators that are not PV units.
      tap_ratio0, cap_on0: [R], [C] the compiled controls (defaults).

    Static: ``plan`` (:class:`Plan`) and ``load_features``
    (:class:`powerflow.load_models.LoadFeatures`, the optional load-model terms the rows use).
    """

    plan: Plan = struct.field(pytree_node=False)
    load_features: LoadFeatures = struct.field(pytree_node=False)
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
    row_table: jnp.ndarray
    row_model: jnp.ndarray
    row_element: jnp.ndarray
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
        # only the root region has no-load voltages
        dense = tuple(
            m._replace(
                state_no_load=m.state_no_load * factor, nodes_no_load=m.nodes_no_load * factor
            )
            for m in self.dense_params
        )
        return self.replace(
            root_e=self.root_e * factor, src_e=self.src_e * factor, dense_params=dense
        )


# --------------------------------------------------------------------------- building
class _Root(NamedTuple):
    """The source at the root, in the root's compact slots (zero-padded to 3).

    Attributes:
      rows: [3] the root's rows (ground-padded).
      thevenin_e, thevenin_z: [3] EMF (V) and [3, 3] impedance (ohm) of everything at the
        root but its subtrees' current sources (source, fixed shunts, folded subtrees).
      source_e, source_y: [3] the source's EMF (V) and [3, 3] admittance (S) alone.
      presented_y: [3, 3] what the network presents at the root besides the source.
      source_current: [3] ``Y E``, the source's Norton current in the bus's padded slots.
    """

    rows: np.ndarray
    thevenin_e: np.ndarray
    thevenin_z: np.ndarray
    source_e: np.ndarray
    source_y: np.ndarray
    presented_y: np.ndarray
    source_current: np.ndarray


class _InjectionRows(NamedTuple):
    """Loads' then generators' rows (see :class:`Plan`): ``state_a``, ``state_b`` [R] their
    nodes' state rows, ``k_rows`` [K] the rows any of them touch, ``row_a``, ``row_b`` [R]
    indices into ``k_rows`` (``K``: ground), ``model``, ``element``, ``sign`` [R]."""

    state_a: list
    state_b: list
    k_rows: np.ndarray
    row_a: np.ndarray
    row_b: np.ndarray
    model: np.ndarray
    element: np.ndarray
    sign: np.ndarray


class _ShuntTable(NamedTuple):
    """Shunt entries, one per bus and unit: ``rows`` [3] each (ground-padded), ``y`` [3, 3]
    over the bus's compact slots, ``unit`` the capacitor unit (``-1``: fixed), ``bus``."""

    rows: list
    y: list
    unit: list
    bus: list


def _feeder_row(fa: FeederArrays, slots, layout: RowLayout, padded: int) -> int:
    """The state row of a feeder's padded node ``3 * bus + slot`` (ground past the buses)."""
    if padded >= 3 * len(fa.bus_names):
        return layout.ground
    b, s = divmod(int(padded), 3)
    if s not in slots[b]:
        raise UnsupportedElementError(f"bus {fa.bus_names[b]!r} has no node {s + 1}")
    return layout.row(b, slots[b].index(s))


def _root_equivalent(fa: FeederArrays, tree: Tree, slots, layout: RowLayout, root_y) -> _Root:
    rs = slots[tree.root]
    n = len(rs)
    rows = np.full(3, layout.ground, dtype=np.int64)
    rows[:n] = [layout.row(tree.root, c) for c in range(n)]
    z = np.zeros((3, 3), complex)
    z[:n, :n] = np.linalg.inv(root_y[np.ix_(rs, rs)])
    source_current = fa.source_y @ fa.source_e
    e = np.zeros(3, complex)
    e[:n] = z[:n, :n] @ source_current[rs]
    source_e = np.zeros(3, complex)
    source_e[:n] = fa.source_e[rs]
    source_y = np.zeros((3, 3), complex)
    source_y[:n, :n] = fa.source_y[np.ix_(rs, rs)]
    presented = np.zeros((3, 3), complex)
    presented[:n, :n] = (root_y - fa.source_y)[np.ix_(rs, rs)]
    return _Root(rows, e, z, source_e, source_y, presented, source_current)


def _injection_rows(fa: FeederArrays, feeder_row, ground: int) -> _InjectionRows:
    loads, gens = fa.loads, fa.gens
    state_a = [feeder_row(x) for x in np.r_[loads.node_a, gens.node_a]]
    state_b = [feeder_row(x) for x in np.r_[loads.node_b, gens.node_b]]
    k_rows = np.asarray(sorted({r for r in state_a + state_b if r != ground}), dtype=np.int64)
    k_index = {r: i for i, r in enumerate(k_rows)}
    return _InjectionRows(
        state_a=state_a,
        state_b=state_b,
        k_rows=k_rows,
        row_a=np.asarray([k_index.get(r, len(k_rows)) for r in state_a], dtype=np.int64),
        row_b=np.asarray([k_index.get(r, len(k_rows)) for r in state_b], dtype=np.int64),
        model=np.r_[loads.model, gens.model],
        element=np.r_[loads.element, gens.element + len(fa.load_names)],
        sign=np.r_[np.ones(loads.model.size), -np.ones(gens.model.size)],
    )


def _row_table(fa: FeederArrays, injection: _InjectionRows):
    """The injection rows' load-model table [R, K] and its features (loads, then
    generators)."""
    loads, gens = fa.loads, fa.gens
    cat = lambda field: np.concatenate([getattr(loads, field), getattr(gens, field)])  # noqa: E731
    return regime_table(
        model=injection.model,
        vbase=cat("vbase"),
        vmin=cat("vminpu"),
        vmax=cat("vmaxpu"),
        vlow=cat("vlowpu"),
        sign=injection.sign,
        cvr_watts=cat("cvr_watts"),
        cvr_vars=cat("cvr_vars"),
        zipv=np.concatenate([loads.zipv, gens.zipv]).reshape(-1, 7),
        qscale=cat("qscale"),
    )


def _add_shunt(table: _ShuntTable, b: int, y, unit: int, slots, layout: RowLayout) -> None:
    s = slots[b]
    if not s or np.abs(y).max() == 0:
        return
    rows = np.full(3, layout.ground, dtype=np.int64)
    rows[: len(s)] = [layout.row(b, c) for c in range(len(s))]
    compact = np.zeros((3, 3), complex)
    compact[: len(s), : len(s)] = y[np.ix_(s, s)]
    for column, item in zip(table, (rows, compact, unit, b), strict=True):
        column.append(item)


def _shunt_tables(fa: FeederArrays, tree: Tree, slots, layout: RowLayout, lag_norton):
    """``(lagged, shunts)``: the shunts the iteration lags (regulators' Norton admittances,
    switched capacitors) and the shunt elements the losses leave out (fixed shunts,
    capacitors)."""
    nbus = len(fa.bus_names)
    lagged, shunts = _ShuntTable([], [], [], []), _ShuntTable([], [], [], [])
    for b in range(tree.parent.size):
        _add_shunt(lagged, b, lag_norton[b], -1, slots, layout)
    for b in range(nbus):
        _add_shunt(shunts, b, fa.shunt[b], -1, slots, layout)
    for u in range(fa.cap_delta.shape[0]):
        for b in np.flatnonzero(np.abs(fa.cap_delta[u]).reshape(nbus, -1).max(axis=1) > 0):
            _add_shunt(lagged, int(b), fa.cap_delta[u, b], u, slots, layout)
            _add_shunt(shunts, int(b), fa.cap_delta[u, b], u, slots, layout)
    for table in (lagged, shunts):
        if not table.rows:  # one inert entry keeps the arrays non-empty
            for column, item in zip(
                table, (np.full(3, layout.ground), np.zeros((3, 3)), -1, tree.root), strict=True
            ):
                column.append(item)
    return lagged, shunts


def _row_bases(fa: FeederArrays, tree: Tree, slots, layout: RowLayout):
    """``(base [NR], real_rows)``: line-to-neutral base (V) per row (1 where none; a virtual
    bus that of its feeder bus) and the rows of the feeder's own nodes."""
    nbus, n = len(fa.bus_names), tree.parent.size
    base = np.ones(layout.n_rows)
    real_rows = []
    kv_bus = np.r_[fa.bus_kv, np.zeros(n - nbus)]
    for b in range(n):
        if b not in layout.rows_of:
            continue
        for c in range(len(slots[b])):
            base[layout.row(b, c)] = kv_bus[b] * 1e3 if kv_bus[b] > 0 else 1.0
            if b < nbus:
                real_rows.append(layout.row(b, c))
    for b in range(nbus, n):
        parent = tree.parent[b]
        for c in range(len(slots[b])):
            base[layout.row(b, c)] = base[layout.row(parent, 0)] if parent >= 0 else 1.0
    return base, real_rows


def _dense_kernel_plan(
    fa, tree, ports, slots, layout, root_y, root, lag_buses, base, dtype, dense_max
):
    """The dense kernel's plan and matrices (:mod:`powerflow.dense`), or ``(None, ())`` where
    its state would have more than ``dense_max`` entries."""
    n = tree.parent.size
    ideal_edges = [
        (b, tree.ideal[b], bool(tree.ideal_inverse[b])) for b in range(n) if tree.ideal[b][0] != -2
    ]
    node_a = np.r_[fa.loads.node_a, fa.gens.node_a]
    node_b = np.r_[fa.loads.node_b, fa.gens.node_b]
    n_state = len(node_a) + 3 * len(lag_buses) + 3 * len(ideal_edges)
    if not dense_max or n_state > dense_max:
        return None, ()
    nbus = len(fa.bus_names)

    def bus_slot(padded):
        return None if padded >= 3 * nbus else divmod(int(padded), 3)

    row_nodes = [(bus_slot(a), bus_slot(b)) for a, b in zip(node_a, node_b, strict=True)]
    bus_base = np.zeros(n)
    for b in range(n):
        bus_base[b] = base[layout.row(b, 0)] if slots[b] and b in layout.rows_of else 1.0
    return build_dense(
        tree,
        ports,
        slots,
        root_y,
        root.source_current,
        row_nodes,
        lag_buses,
        ideal_edges,
        bus_base,
        dtype,
        dict(layout.rows_of),
        layout.n_rows,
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
    """Build a :class:`Network` from extracted arrays (:func:`powerflow.extract`).

    Steps: the radial tree (:func:`powerflow.topology.build_tree`) and its Norton-folded
    two-ports (:func:`powerflow.topology.fold`); the sweep stages and their rows
    (:mod:`powerflow.plan`); the root's source, the injection rows, the lagged and loss-free
    shunts, the per-row bases; the dense kernel where the feeder is small.
    """
    dtype = default_float(dtype)
    cdt = complex_dtype(dtype)
    tree = build_tree(fa, label=name)
    shunt = np.zeros((tree.parent.size, 3, 3), complex)
    shunt[: len(fa.bus_names)] = fa.shunt
    ports, lag_norton, root_y = fold(tree, shunt)
    stage_groups, slots, _h = plan_stages(tree, ports, width=width, block_min=block_min)
    layout = lay_out_rows(tree, stage_groups, slots, width=width)
    stages, stage_blocks = build_stages(tree, layout, slots)
    root = _root_equivalent(fa, tree, slots, layout, root_y)
    injection = _injection_rows(
        fa, lambda padded: _feeder_row(fa, slots, layout, padded), layout.ground
    )
    lagged, shunts = _shunt_tables(fa, tree, slots, layout, lag_norton)
    base, real_rows = _row_bases(fa, tree, slots, layout)
    out_rows = np.asarray([_feeder_row(fa, slots, layout, x) for x in fa.node_index])
    recovery = tuple(
        (pos, np.asarray([_feeder_row(fa, slots, layout, x) for x in src]), coef)
        for pos, src, coef in fa.recovery
    )
    dense_plan, dense_params = _dense_kernel_plan(
        fa, tree, ports, slots, layout, root_y, root, lagged.bus, base, dtype, dense_max
    )
    plan = Plan(
        name=name,
        n_rows=layout.n_rows,
        stages=stages,
        root_rows=root.rows,
        k_rows=injection.k_rows,
        row_a=injection.row_a,
        row_b=injection.row_b,
        inj_a=np.asarray(injection.state_a, dtype=np.int64),
        inj_b=np.asarray(injection.state_b, dtype=np.int64),
        lag_rows=np.asarray(lagged.rows, dtype=np.int64),
        lag_unit=np.asarray(lagged.unit, dtype=np.int64),
        shunt_rows=np.asarray(shunts.rows, dtype=np.int64),
        shunt_unit=np.asarray(shunts.unit, dtype=np.int64),
        real_rows=np.asarray(real_rows, dtype=np.int64),
        out_rows=out_rows.astype(np.int64),
        recovery=recovery,
        n_loads=len(fa.load_names),
        n_pvs=n_pvs,
        n_groups=n_groups,
        n_caps=int(fa.cap_delta.shape[0]),
        nodes=tuple(nodes),
        dense=dense_plan,
    )
    f = jnp.dtype(dtype)
    loads, gens = fa.loads, fa.gens
    table, features = _row_table(fa, injection)
    return Network(
        plan=plan,
        load_features=features,
        stage_params=jax.tree_util.tree_map(lambda m: jnp.asarray(m, dtype=cdt), stage_blocks),
        dense_params=dense_params,
        root_e=jnp.asarray(root.thevenin_e, dtype=cdt),
        root_z=jnp.asarray(root.thevenin_z, dtype=cdt),
        src_e=jnp.asarray(root.source_e, dtype=cdt),
        src_y=jnp.asarray(root.source_y, dtype=cdt),
        root_yf=jnp.asarray(root.presented_y, dtype=cdt),
        out_base=jnp.asarray(fa.node_kv * 1e3, dtype=f),
        lag_y=jnp.asarray(np.asarray(lagged.y, dtype=complex), dtype=cdt),
        shunt_y=jnp.asarray(np.asarray(shunts.y, dtype=complex), dtype=cdt),
        base=jnp.asarray(base, dtype=f),
        row_share=jnp.asarray(np.r_[loads.share, gens.share], dtype=f),
        row_table=jnp.asarray(table, dtype=f),
        row_model=jnp.asarray(injection.model, dtype=jnp.int32),
        row_element=jnp.asarray(injection.element, dtype=jnp.int32),
        gen_fixed_kw=jnp.asarray(fa.gen_fixed_kw, dtype=f),
        gen_fixed_kvar=jnp.asarray(fa.gen_fixed_kvar, dtype=f),
        tap_ratio0=jnp.asarray(tap_ratio0, dtype=f),
        cap_on0=jnp.asarray(cap_on0, dtype=f),
    )
