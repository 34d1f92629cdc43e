"""The constraint families of the per-step DistFlow programme, one function each.

:func:`jaxvvo.micp.model.build_program` lays out the variables (:class:`Columns`), bounds them
(:class:`Bounds`, :class:`VoltageBand`) and calls these in order, each appending its rows to a
:class:`SparseRows` accumulator: :func:`power_balance`, :func:`voltage_drop`, and, when the
integers are decisions, :func:`tap_hull` and :func:`capacitor_mccormick`; with soft limits
:func:`violation_rows`. The equations are those of :mod:`jaxvvo.micp.model`.

The families share their arguments: ``eq`` and ``ineq`` (the equality and ``<=`` rows),
``bounds`` (filled in place), ``net`` (:class:`~jaxvvo.micp.network.BranchNetwork`), ``lin``
(:class:`~jaxvvo.micp.linearize.Linearization`), ``step`` (the step's injections), ``cols``,
``sets``, ``band`` and ``fixed`` (``(taps, caps)`` when the integers are fixed, else None).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from jaxvvo.micp.linearize import Linearization
from jaxvvo.micp.network import BranchNetwork

__all__ = [
    "Balance",
    "Bounds",
    "Columns",
    "SparseRows",
    "Structure",
    "VoltageBand",
    "VoltageDrop",
    "binary",
    "capacitor_mccormick",
    "power_balance",
    "structure",
    "tap_hull",
    "violation_rows",
    "voltage_drop",
]


class SparseRows:
    """COO accumulator of one constraint family (equalities or inequalities)."""

    def __init__(self):
        self.row_ids, self.col_ids, self.values, self.rhs = [], [], [], []
        self.n_rows = 0

    def add(self, rows, cols, vals):
        """Coefficients ``vals`` at ``(rows, cols)`` (broadcast to the rows' shape)."""
        rows, cols = np.asarray(rows), np.asarray(cols)
        vals = np.broadcast_to(np.asarray(vals, dtype=float), rows.shape)
        self.row_ids.append(rows.ravel())
        self.col_ids.append(cols.ravel())
        self.values.append(vals.ravel())

    def new(self, count: int, rhs) -> np.ndarray:
        """``count`` new rows with right-hand side ``rhs``; their indices."""
        ids = np.arange(self.n_rows, self.n_rows + count)
        self.n_rows += count
        self.rhs.append(np.broadcast_to(np.asarray(rhs, dtype=float), (count,)))
        return ids

    def matrix(self, n: int):
        """``(A [m, n] CSR, rhs [m])``, duplicate entries summed."""
        if self.n_rows == 0:
            return sp.csr_matrix((0, n)), np.zeros(0)
        a = sp.coo_matrix(
            (
                np.concatenate(self.values),
                (np.concatenate(self.row_ids), np.concatenate(self.col_ids)),
            ),
            shape=(self.n_rows, n),
        ).tocsr()
        a.sum_duplicates()
        return a, np.concatenate(self.rhs)


class Columns(NamedTuple):
    """Column indices of each variable block, named as in
    :attr:`~jaxvvo.micp.model.Program.blocks` (empty when the programme has no such block)."""

    v: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    l: np.ndarray
    q_pv: np.ndarray
    lam: np.ndarray
    z: np.ndarray
    s: np.ndarray
    u: np.ndarray
    w: np.ndarray
    y: np.ndarray


class Structure(NamedTuple):
    """Index sets of the network the programme's blocks are sized by."""

    tapped: np.ndarray  # [T] branch phases with a variable tap
    switched: np.ndarray  # capacitor entries of the case's switched units
    monitored_buses: np.ndarray  # [B] buses with a monitored node
    non_root: np.ndarray  # nodes with a power balance


class Bounds(NamedTuple):
    """Variable bounds and integrality flags [n], filled in place by the steps."""

    lb: np.ndarray
    ub: np.ndarray
    integer: np.ndarray


class VoltageBand(NamedTuple):
    """Squared-voltage limits: the physical range, the hard band and the corrections, and the
    resulting bounds ``lower``, ``upper`` [N] of ``v``."""

    physical_lo: float
    physical_hi: float
    band_lo: float
    band_hi: float
    shift: np.ndarray  # [N, 2]
    lower: np.ndarray
    upper: np.ndarray


class Balance(NamedTuple):
    """Power-balance rows: ``p_row``, ``q_row`` [N] (-1 at roots) and ``rhs``, the constant
    parts (loads, PV) of those rows."""

    p_row: np.ndarray
    q_row: np.ndarray
    rhs: np.ndarray


class VoltageDrop(NamedTuple):
    """Voltage-drop rows [F] of the branch phases, the ratio ``kappa`` [F] of each one's cone
    and the column of its sending-end squared voltage (``v_from``, or ``s`` after a tap)."""

    rows: np.ndarray
    kappa: np.ndarray
    s_col: np.ndarray


def structure(net: BranchNetwork) -> Structure:
    """The index sets of ``net``."""
    return Structure(
        tapped=np.flatnonzero(net.bp_group >= 0),
        switched=np.flatnonzero(net.cap_unit >= 0),
        monitored_buses=np.unique(net.node_bus[net.monitored]),
        non_root=np.flatnonzero(~net.root),
    )


def binary(bounds: Bounds, columns: np.ndarray) -> None:
    bounds.integer[columns] = True
    bounds.lb[columns], bounds.ub[columns] = 0.0, 1.0


def power_balance(
    eq: SparseRows,
    net: BranchNetwork,
    lin: Linearization,
    step,
    cols: Columns,
    sets: Structure,
    fixed,
) -> Balance:
    """P then Q balance rows at every non-root node: branch flows, shunts, loads, PV and the
    capacitors that are constants (fixed ones; all of them when integers are fixed)."""
    p_row = np.full(net.n_nodes, -1)
    p_row[sets.non_root] = eq.new(len(sets.non_root), 0.0)
    q_row = np.full(net.n_nodes, -1)
    q_row[sets.non_root] = eq.new(len(sets.non_root), 0.0)
    _flow_terms(eq, net, lin, cols, p_row, q_row)
    # shunts: -g v (consumed P), +b v (consumed Q is -b v)
    nr = sets.non_root
    eq.add(p_row[nr], cols.v[nr], -lin.node_g[nr])
    eq.add(q_row[nr], cols.v[nr], lin.node_b[nr])
    rhs = np.zeros(eq.n_rows)
    _load_terms(eq, rhs, net, lin, step, cols, p_row, q_row)
    # PV: +p (constant), +q variable
    p_pv = np.asarray(step.pv_kw, dtype=float)
    np.add.at(rhs, p_row[net.pv_node], -net.pv_share * p_pv[net.pv_elem])
    eq.add(q_row[net.pv_node], cols.q_pv[net.pv_elem], net.pv_share * net.s_base_kva)
    _constant_capacitors(eq, net, cols, sets, q_row, fixed)
    return Balance(p_row=p_row, q_row=q_row, rhs=rhs)


def _flow_terms(eq, net, lin, cols: Columns, p_row, q_row) -> None:
    """``sum_f (P_f - r_f l_f) - sum_g P_g`` (and Q with ``x``): flows in less their loss,
    flows out (roots have no row)."""
    to_p, from_p = p_row[net.bp_to], p_row[net.bp_from]
    to_q, from_q = q_row[net.bp_to], q_row[net.bp_from]
    from_kept = from_p >= 0
    eq.add(to_p, cols.P, 1.0)
    eq.add(to_p, cols.l, -lin.bp_r)
    eq.add(from_p[from_kept], cols.P[from_kept], -1.0)
    eq.add(to_q, cols.Q, 1.0)
    eq.add(to_q, cols.l, -lin.bp_x)
    eq.add(from_q[from_kept], cols.Q[from_kept], -1.0)


def _load_terms(eq, rhs, net, lin, step, cols: Columns, p_row, q_row) -> None:
    """Loads ``p = p0 const + p0 slope (v_a + v_b)``: the constant into ``rhs``, the slope on
    the entry's two node voltages."""
    load_kw = np.asarray(step.load_kw, dtype=float)[net.ld_elem]
    load_kvar = np.asarray(step.load_kvar, dtype=float)[net.ld_elem]
    p0 = lin.ld_pp * load_kw + lin.ld_pq * load_kvar
    q0 = lin.ld_qp * load_kw + lin.ld_qq * load_kvar
    np.add.at(rhs, p_row[net.ld_node], p0 * lin.ld_const)
    np.add.at(rhs, q_row[net.ld_node], q0 * lin.ld_const)
    for end in (0, 1):
        node = net.ld_vnodes[:, end]
        eq.add(p_row[net.ld_node], cols.v[node], -p0 * lin.ld_slope)
        eq.add(q_row[net.ld_node], cols.v[node], -q0 * lin.ld_slope)


def _constant_capacitors(eq, net, cols: Columns, sets: Structure, q_row, fixed) -> None:
    """``+Q_c v`` of capacitors that are not decisions: fixed units at their compiled state,
    and every unit at its given state when integers are fixed."""
    state = net.cap_on.copy()
    if fixed is not None:
        caps = np.asarray(fixed[1], dtype=float)
        state[sets.switched] = caps[net.cap_unit[sets.switched]]
        constant = np.arange(len(net.cap_node))
    else:
        constant = np.flatnonzero(net.cap_unit < 0)
    node = net.cap_node[constant]
    eq.add(q_row[node], cols.v[node], net.cap_q[constant] * state[constant])


def voltage_drop(
    eq: SparseRows,
    net: BranchNetwork,
    lin: Linearization,
    cols: Columns,
    sets: Structure,
    fixed,
) -> VoltageDrop:
    """``v_j = kappa_f s_f - 2 sum (cp_p P + cp_q Q) + z2_f l_f`` for every branch phase; with
    fixed taps ``kappa`` includes ``t^2`` and ``s_f = v_from``; otherwise tapped phases take
    ``s`` from the tap hull (:func:`tap_hull`)."""
    rows = eq.new(net.n_branch_phases, 0.0)
    eq.add(rows, cols.v[net.bp_to], 1.0)
    eq.add(rows[lin.cp_row], cols.P[lin.cp_col], 2 * lin.cp_p)
    eq.add(rows[lin.cp_row], cols.Q[lin.cp_col], 2 * lin.cp_q)
    eq.add(rows, cols.l, -lin.bp_z2)
    kappa = net.bp_ratio2.copy()
    if fixed is not None:
        taps = np.asarray(fixed[0], dtype=np.int64)
        kappa[sets.tapped] *= net.tap_ratios[taps[net.bp_group[sets.tapped]]] ** 2
        plain = np.arange(net.n_branch_phases)
    else:
        plain = np.flatnonzero(net.bp_group < 0)
    eq.add(rows[plain], cols.v[net.bp_from[plain]], -kappa[plain])
    return VoltageDrop(rows=rows, kappa=kappa, s_col=cols.v[net.bp_from].copy())


def tap_hull(
    eq: SparseRows,
    ineq: SparseRows,
    bounds: Bounds,
    net: BranchNetwork,
    cols: Columns,
    sets: Structure,
    band: VoltageBand,
    drop: VoltageDrop,
) -> None:
    """The one-hot convex hull of the taps: ``sum lam = 1`` per group, ``sum z = v_from``,
    ``s = sum t_k^2 z`` and ``v_L lam <= z <= v_U lam`` per tapped phase; the tapped phases'
    voltage rows and cones take ``s``."""
    R, K = len(net.group_names), len(net.tap_ratios)
    tapped = sets.tapped
    t2 = net.tap_ratios**2
    lam = cols.lam.reshape(R, K)
    hull = cols.z.reshape(len(tapped), K)
    binary(bounds, cols.lam)
    eq.add(drop.rows[tapped], cols.s, -net.bp_ratio2[tapped])
    one_hot = eq.new(R, 1.0)
    eq.add(np.repeat(one_hot, K), lam.ravel(), 1.0)
    v_lo, v_hi = band.lower[net.bp_from[tapped]], band.upper[net.bp_from[tapped]]
    hull_sum = eq.new(len(tapped), 0.0)
    eq.add(np.repeat(hull_sum, K), hull.ravel(), 1.0)
    eq.add(hull_sum, cols.v[net.bp_from[tapped]], -1.0)
    ratio_sum = eq.new(len(tapped), 0.0)
    eq.add(ratio_sum, cols.s, 1.0)
    eq.add(np.repeat(ratio_sum, K), hull.ravel(), -np.tile(t2, len(tapped)))
    lam_of_phase = lam[net.bp_group[tapped]]
    upper = ineq.new(len(tapped) * K, 0.0)
    ineq.add(upper, hull.ravel(), 1.0)
    ineq.add(upper, lam_of_phase.ravel(), -np.repeat(v_hi, K))
    lower = ineq.new(len(tapped) * K, 0.0)
    ineq.add(lower, hull.ravel(), -1.0)
    ineq.add(lower, lam_of_phase.ravel(), np.repeat(v_lo, K))
    bounds.lb[cols.z], bounds.ub[cols.z] = 0.0, np.repeat(v_hi, K)
    bounds.lb[cols.s], bounds.ub[cols.s] = t2[0] * v_lo, t2[-1] * v_hi
    drop.s_col[tapped] = cols.s
    drop.kappa[tapped] = net.bp_ratio2[tapped]


def capacitor_mccormick(
    eq: SparseRows,
    ineq: SparseRows,
    bounds: Bounds,
    net: BranchNetwork,
    cols: Columns,
    sets: Structure,
    band: VoltageBand,
    balance: Balance,
) -> None:
    """Switched capacitors: binaries ``u``, ``q = Q_c w`` with the exact McCormick envelope of
    ``w = u v``."""
    binary(bounds, cols.u)
    node = net.cap_node[sets.switched]
    u_of = cols.u[net.cap_unit[sets.switched]]
    v_lo, v_hi = band.lower[node], band.upper[node]
    bounds.lb[cols.w], bounds.ub[cols.w] = 0.0, v_hi
    eq.add(balance.q_row[node], cols.w, net.cap_q[sets.switched])
    m = len(sets.switched)
    r = ineq.new(m, 0.0)  # w <= vu u
    ineq.add(r, cols.w, 1.0)
    ineq.add(r, u_of, -v_hi)
    r = ineq.new(m, 0.0)  # w >= vl u
    ineq.add(r, cols.w, -1.0)
    ineq.add(r, u_of, v_lo)
    r = ineq.new(m, -v_lo)  # w <= v - vl (1 - u)
    ineq.add(r, cols.w, 1.0)
    ineq.add(r, cols.v[node], -1.0)
    ineq.add(r, u_of, -v_lo)
    r = ineq.new(m, v_hi)  # w >= v - vu (1 - u)
    ineq.add(r, cols.w, -1.0)
    ineq.add(r, cols.v[node], 1.0)
    ineq.add(r, u_of, v_hi)


def violation_rows(
    ineq: SparseRows,
    bounds: Bounds,
    net: BranchNetwork,
    cols: Columns,
    sets: Structure,
    band: VoltageBand,
) -> None:
    """Soft limits: ``v <= V_U^2 + M y``, ``v >= V_L^2 - M y`` with one binary per monitored
    bus, ``M`` the distance to the physical range."""
    binary(bounds, cols.y)
    y_of_bus = np.full(len(net.bus_names), -1)
    y_of_bus[sets.monitored_buses] = np.arange(len(sets.monitored_buses))
    mon = np.flatnonzero(net.monitored)
    y = cols.y[y_of_bus[net.node_bus[mon]]]
    r = ineq.new(len(mon), band.band_hi - band.shift[mon, 1])
    ineq.add(r, cols.v[mon], 1.0)
    ineq.add(r, y, -(band.physical_hi - band.band_hi))
    r = ineq.new(len(mon), -(band.band_lo - band.shift[mon, 0]))
    ineq.add(r, cols.v[mon], -1.0)
    ineq.add(r, y, -(band.band_lo - band.physical_lo))
