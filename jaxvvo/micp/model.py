"""The per-step DistFlow programme: a mixed-integer SOCP in solver-neutral sparse form.

:func:`build_program` turns a :class:`~jaxvvo.micp.network.BranchNetwork` and one half-hour's
injections into a :class:`Program`: a linear objective, sparse equalities and inequalities,
variable bounds, integrality flags and rotated cones ``P^2 + Q^2 <= kappa l s``. The solvers in
:mod:`jaxvvo.micp.solvers` read it; nothing here knows a solver.

Variables (per unit of ``s_base_kva`` per phase and of each bus's line-to-neutral base):

* ``v`` [N] squared voltage magnitudes; ``P``, ``Q``, ``l`` [F] sending-end flows and squared
  currents of every branch phase (after the ideal ratio of transformers); ``q_pv`` [G] inverter
  reactive power, ``|q| <= sqrt(s^2 - p^2)`` at the step's active power (a bound: p is given).
* Taps (``fixed=None``): one-hot convex hull per regulator group, ``lam`` [R, K] binaries with
  ``sum lam = 1``, and per tapped phase ``z`` [T, K] with ``sum z = v_from``,
  ``v_L lam <= z <= v_U lam``, ``s = sum t_k^2 z``: exact for integral ``lam``.
* Capacitors (``fixed=None``): ``u`` [C] binaries, ``w = u v`` by exact McCormick, ``q = Q_c w``.
* Violations (``hard=False``): ``y`` [B] binaries, one per monitored bus over its phases,
  ``v <= V_U^2 + M y``, ``v >= V_L^2 - M y``. With ``hard=True`` the monitored voltages get the
  hard band ``[(v_min + margin)^2, (v_max - margin)^2]``.

With ``fixed=(taps, caps)`` integers are substituted out: taps become the fixed ratio
``t^2`` in the voltage equation and capacitors constant admittances: the fixed-integer SOCP.

Equations (node ``j``, branch phase ``f`` into it, ``g`` out of it):
``sum_f (P_f - r_f l_f) - sum_g P_g = p_load(v) - p_pv + g_j v_j`` (same for Q with ``x``,
``-b_j v_j``, capacitors and ``q_pv``), ``v_j = kappa_f s_f - 2 sum (cp_p P + cp_q Q) + z2_f l_f``.
Objective: ``c_p`` ($/MWh) times the loss (``sum r l + sum g v``, MW) plus ``c_v`` per violating
bus; every squared current also costs at least ``c_p r_floor |z|`` plus ``l_reg``, so that the
relaxation stays tight on branches with little or no resistance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from jaxvvo.micp.linearize import Linearization
from jaxvvo.micp.network import BranchNetwork

__all__ = ["MICPConfig", "Program", "StepInput", "build_program"]


@dataclass(frozen=True)
class MICPConfig:
    """Costs, limits and numerical guards of the MICP.

    Attributes:
      c_p: cost of losses ($/MWh), the paper's 20.
      c_v: cost of one violating bus ($), the paper's 1.0.
      margin: pu kept inside ``[v_min, v_max]`` in the hard-limit model.
      v_physical: voltage range (pu) of unmonitored nodes and of the violation model.
      l_reg: cost ($) per unit of squared current (pu), so that the cones of near-ideal branches
        (regulators, switches) are tight to solver tolerance; ~0.05 % of a typical line's
        loss weight.
      r_floor: the objective costs every branch phase's squared current at no less than
        ``c_p r_floor |z|`` (losses are still reported with the true ``r``), so that branches
        with little resistance (reactors, the source, regulators) cannot carry slack cones.
      i_max: bound on branch current magnitudes (pu), a guard for ideal branches.
    """

    c_p: float = 20.0
    c_v: float = 1.0
    margin: float = 0.003
    v_physical: tuple[float, float] = (0.8, 1.2)
    l_reg: float = 1e-4
    r_floor: float = 0.05
    i_max: float = 100.0


class StepInput(NamedTuple):
    """One step's injections: ``load_kw``, ``load_kvar`` [L] (load order of the network) and
    ``pv_kw`` [G] (kW)."""

    load_kw: np.ndarray
    load_kvar: np.ndarray
    pv_kw: np.ndarray


@dataclass(frozen=True, eq=False)
class Program:
    """``min c x + c0`` s.t. ``A_eq x = b_eq``, ``A_ub x <= b_ub``, ``lb <= x <= ub``,
    ``x[integer]`` integral, ``x[P]^2 + x[Q]^2 <= kappa x[l] x[s]`` for every row of ``cones``.

    ``blocks`` maps a variable name (``v``, ``P``, ``Q``, ``l``, ``q_pv``, ``lam``, ``z``, ``s``,
    ``u``, ``w``, ``y``) to its slice; ``loss`` [n] gives the loss in MW as ``loss @ x``;
    ``violation_buses`` [B] the bus index of each ``y``; ``cone_r`` [K] the resistance of each
    cone's branch phase (to weigh the cone gap).
    """

    c: np.ndarray
    c0: float
    A_eq: sp.csr_matrix
    b_eq: np.ndarray
    A_ub: sp.csr_matrix
    b_ub: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    integer: np.ndarray
    cones: np.ndarray
    kappa: np.ndarray
    cone_bp: np.ndarray
    blocks: dict
    loss: np.ndarray
    hard: bool
    fixed: tuple | None
    violation_buses: np.ndarray

    @property
    def n(self) -> int:
        return len(self.c)

    def var(self, name: str, x: np.ndarray) -> np.ndarray:
        return x[self.blocks[name]]


class _Rows:
    """COO accumulator for one constraint family."""

    def __init__(self):
        self.r, self.c, self.v, self.rhs = [], [], [], []
        self.m = 0

    def add(self, rows, cols, vals):
        rows, cols = np.asarray(rows), np.asarray(cols)
        vals = np.broadcast_to(np.asarray(vals, dtype=float), rows.shape)
        self.r.append(rows.ravel())
        self.c.append(cols.ravel())
        self.v.append(vals.ravel())

    def new(self, count: int, rhs) -> np.ndarray:
        ids = np.arange(self.m, self.m + count)
        self.m += count
        self.rhs.append(np.broadcast_to(np.asarray(rhs, dtype=float), (count,)))
        return ids

    def matrix(self, n: int):
        if self.m == 0:
            return sp.csr_matrix((0, n)), np.zeros(0)
        a = sp.coo_matrix(
            (np.concatenate(self.v), (np.concatenate(self.r), np.concatenate(self.c))),
            shape=(self.m, n),
        ).tocsr()
        a.sum_duplicates()
        return a, np.concatenate(self.rhs)


def build_program(
    net: BranchNetwork,
    lin: Linearization,
    step: StepInput,
    config: MICPConfig | None = None,
    *,
    v_min: float = 0.95,
    v_max: float = 1.05,
    hard: bool = True,
    fixed: tuple[np.ndarray, np.ndarray] | None = None,
    v_shift: np.ndarray | None = None,
) -> Program:
    """The DistFlow programme of one step (see the module docstring).

    Args:
      net: the branch model.
      lin: its DistFlow coefficients (:func:`jaxvvo.micp.linearize.linearize`).
      step: the step's load and PV injections.
      config: costs and guards.
      v_min, v_max: voltage limits (pu).
      hard: hard limits with ``config.margin`` (True) or violation binaries (False).
      fixed: ``(taps[R] int positions, caps[C] 0/1)`` for the fixed-integer SOCP, else None.
      v_shift: [N, 2] corrections added to the model's squared voltage before it meets the lower
        (column 0) and upper (column 1) limit, e.g. exact minus model at the last solution.
    """
    config = MICPConfig() if config is None else config
    N, F = net.n_nodes, net.n_branch_phases
    R, C = len(net.group_names), len(net.cap_names)
    G, K = len(net.pv_names), len(net.tap_ratios)
    tapped = np.flatnonzero(net.bp_group >= 0)
    sw = np.flatnonzero(net.cap_unit >= 0)
    mon_buses = np.unique(net.node_bus[net.monitored])
    sizes = {"v": N, "P": F, "Q": F, "l": F, "q_pv": G}
    if fixed is None:
        sizes.update(lam=R * K, z=len(tapped) * K, s=len(tapped), u=C, w=len(sw))
    if not hard:
        sizes["y"] = len(mon_buses)
    blocks, off = {}, 0
    for name, size in sizes.items():
        blocks[name] = slice(off, off + size)
        off += size
    n = off
    ix = {k: np.arange(s.start, s.stop) for k, s in blocks.items()}
    lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
    integer = np.zeros(n, dtype=bool)

    vp_lo, vp_hi = config.v_physical[0] ** 2, config.v_physical[1] ** 2
    v_lo, v_hi = (v_min + config.margin) ** 2, (v_max - config.margin) ** 2
    shift = np.zeros((N, 2)) if v_shift is None else np.asarray(v_shift, dtype=float)
    vlb, vub = np.full(N, vp_lo), np.full(N, vp_hi)
    if hard:
        vlb[net.monitored] = v_lo - shift[net.monitored, 0]
        vub[net.monitored] = np.maximum(v_hi - shift[net.monitored, 1], vlb[net.monitored])
    vlb[net.root], vub[net.root] = net.root_v**2, net.root_v**2
    lb[ix["v"]], ub[ix["v"]] = vlb, vub
    lb[ix["l"]], ub[ix["l"]] = 0.0, np.where(lin.bp_z2 > 0, config.i_max**2, 0.0)
    p_pv = np.asarray(step.pv_kw, dtype=float)
    q_max = np.sqrt(np.maximum(net.pv_kva**2 - p_pv**2, 0.0)) / net.s_base_kva
    lb[ix["q_pv"]], ub[ix["q_pv"]] = -q_max, q_max

    eq, ub_rows = _Rows(), _Rows()
    non_root = np.flatnonzero(~net.root)
    row_of = np.full(N, -1)
    # ---- power balance: rows for P then Q at every non-root node
    p_rows = eq.new(len(non_root), 0.0)
    row_of[non_root] = p_rows
    q_rows = eq.new(len(non_root), 0.0)
    q_row_of = np.full(N, -1)
    q_row_of[non_root] = q_rows
    to_p, fr_p = row_of[net.bp_to], row_of[net.bp_from]
    to_q, fr_q = q_row_of[net.bp_to], q_row_of[net.bp_from]
    fr_ok = fr_p >= 0
    eq.add(to_p, ix["P"], 1.0)
    eq.add(to_p, ix["l"], -lin.bp_r)
    eq.add(fr_p[fr_ok], ix["P"][fr_ok], -1.0)
    eq.add(to_q, ix["Q"], 1.0)
    eq.add(to_q, ix["l"], -lin.bp_x)
    eq.add(fr_q[fr_ok], ix["Q"][fr_ok], -1.0)
    # shunts: -g v (consumed P), +b v (consumed Q is -b v)
    eq.add(row_of[non_root], ix["v"][non_root], -lin.node_g[non_root])
    eq.add(q_row_of[non_root], ix["v"][non_root], lin.node_b[non_root])
    # loads: p = p0 const + p0 slope (v_a + v_b)
    lkw = np.asarray(step.load_kw, dtype=float)[net.ld_elem]
    lkvar = np.asarray(step.load_kvar, dtype=float)[net.ld_elem]
    p0 = lin.ld_pp * lkw + lin.ld_pq * lkvar
    q0 = lin.ld_qp * lkw + lin.ld_qq * lkvar
    const, slope = lin.ld_const, lin.ld_slope
    rhs_p = np.zeros(eq.m)
    np.add.at(rhs_p, row_of[net.ld_node], p0 * const)
    np.add.at(rhs_p, q_row_of[net.ld_node], q0 * const)
    for col in (0, 1):
        vn = net.ld_vnodes[:, col]
        eq.add(row_of[net.ld_node], ix["v"][vn], -p0 * slope)
        eq.add(q_row_of[net.ld_node], ix["v"][vn], -q0 * slope)
    # PV: +p (constant), +q variable
    np.add.at(rhs_p, row_of[net.pv_node], -net.pv_share * p_pv[net.pv_elem])
    eq.add(q_row_of[net.pv_node], ix["q_pv"][net.pv_elem], net.pv_share * net.s_base_kva)
    # capacitors: fixed ones (and all, when integers are fixed) as +Q_c v
    cap_state = net.cap_on.copy()
    if fixed is not None:
        caps = np.asarray(fixed[1], dtype=float)
        cap_state[sw] = caps[net.cap_unit[sw]]
        const_caps = np.arange(len(net.cap_node))
    else:
        const_caps = np.flatnonzero(net.cap_unit < 0)
    eq.add(
        q_row_of[net.cap_node[const_caps]],
        ix["v"][net.cap_node[const_caps]],
        net.cap_q[const_caps] * cap_state[const_caps],
    )

    # ---- voltage equations
    v_rows = eq.new(F, 0.0)
    eq.add(v_rows, ix["v"][net.bp_to], 1.0)
    eq.add(v_rows[lin.cp_row], ix["P"][lin.cp_col], 2 * lin.cp_p)
    eq.add(v_rows[lin.cp_row], ix["Q"][lin.cp_col], 2 * lin.cp_q)
    eq.add(v_rows, ix["l"], -lin.bp_z2)
    kappa_bp = net.bp_ratio2.copy()
    if fixed is not None:
        taps = np.asarray(fixed[0], dtype=np.int64)
        kappa_bp[tapped] *= net.tap_ratios[taps[net.bp_group[tapped]]] ** 2
        plain = np.arange(F)
    else:
        plain = np.flatnonzero(net.bp_group < 0)
    eq.add(v_rows[plain], ix["v"][net.bp_from[plain]], -kappa_bp[plain])
    s_col = ix["v"][net.bp_from].copy()

    if fixed is None:
        # ---- taps: one-hot convex hull
        t2 = net.tap_ratios**2
        lam = ix["lam"].reshape(R, K)
        zt = ix["z"].reshape(len(tapped), K)
        integer[ix["lam"]] = True
        lb[ix["lam"]], ub[ix["lam"]] = 0.0, 1.0
        eq.add(v_rows[tapped], ix["s"], -net.bp_ratio2[tapped])
        one = eq.new(R, 1.0)
        eq.add(np.repeat(one, K), lam.ravel(), 1.0)
        vl, vu = vlb[net.bp_from[tapped]], vub[net.bp_from[tapped]]
        hull = eq.new(len(tapped), 0.0)
        eq.add(np.repeat(hull, K), zt.ravel(), 1.0)
        eq.add(hull, ix["v"][net.bp_from[tapped]], -1.0)
        srow = eq.new(len(tapped), 0.0)
        eq.add(srow, ix["s"], 1.0)
        eq.add(np.repeat(srow, K), zt.ravel(), -np.tile(t2, len(tapped)))
        lam_of = lam[net.bp_group[tapped]]
        up = ub_rows.new(len(tapped) * K, 0.0)
        ub_rows.add(up, zt.ravel(), 1.0)
        ub_rows.add(up, lam_of.ravel(), -np.repeat(vu, K))
        lo = ub_rows.new(len(tapped) * K, 0.0)
        ub_rows.add(lo, zt.ravel(), -1.0)
        ub_rows.add(lo, lam_of.ravel(), np.repeat(vl, K))
        lb[ix["z"]], ub[ix["z"]] = 0.0, np.repeat(vu, K)
        lb[ix["s"]], ub[ix["s"]] = t2[0] * vl, t2[-1] * vu
        s_col[tapped] = ix["s"]
        kappa_bp[tapped] = net.bp_ratio2[tapped]
        # ---- capacitors: exact McCormick of w = u v
        integer[ix["u"]] = True
        lb[ix["u"]], ub[ix["u"]] = 0.0, 1.0
        cn = net.cap_node[sw]
        u_of = ix["u"][net.cap_unit[sw]]
        vl, vu = vlb[cn], vub[cn]
        lb[ix["w"]], ub[ix["w"]] = 0.0, vu
        eq.add(q_row_of[cn], ix["w"], net.cap_q[sw])
        m = len(sw)
        r = ub_rows.new(m, 0.0)  # w <= vu u
        ub_rows.add(r, ix["w"], 1.0)
        ub_rows.add(r, u_of, -vu)
        r = ub_rows.new(m, 0.0)  # w >= vl u
        ub_rows.add(r, ix["w"], -1.0)
        ub_rows.add(r, u_of, vl)
        r = ub_rows.new(m, -vl)  # w <= v - vl (1 - u)
        ub_rows.add(r, ix["w"], 1.0)
        ub_rows.add(r, ix["v"][cn], -1.0)
        ub_rows.add(r, u_of, -vl)
        r = ub_rows.new(m, vu)  # w >= v - vu (1 - u)
        ub_rows.add(r, ix["w"], -1.0)
        ub_rows.add(r, ix["v"][cn], 1.0)
        ub_rows.add(r, u_of, vu)

    if not hard:
        integer[ix["y"]] = True
        lb[ix["y"]], ub[ix["y"]] = 0.0, 1.0
        y_of_bus = np.full(len(net.bus_names), -1)
        y_of_bus[mon_buses] = np.arange(len(mon_buses))
        mon = np.flatnonzero(net.monitored)
        yv = ix["y"][y_of_bus[net.node_bus[mon]]]
        r = ub_rows.new(len(mon), v_hi - shift[mon, 1])
        ub_rows.add(r, ix["v"][mon], 1.0)
        ub_rows.add(r, yv, -(vp_hi - v_hi))
        r = ub_rows.new(len(mon), -(v_lo - shift[mon, 0]))
        ub_rows.add(r, ix["v"][mon], -1.0)
        ub_rows.add(r, yv, -(v_lo - vp_lo))

    A_eq, b_eq = eq.matrix(n)
    b_eq = b_eq + np.pad(rhs_p, (0, len(b_eq) - len(rhs_p)))
    A_ub, b_ub = ub_rows.matrix(n)

    # ---- cones on branch phases with impedance; ideal ones need no current
    lossy = np.flatnonzero(lin.bp_z2 > 0)
    cones = np.stack([ix["P"][lossy], ix["Q"][lossy], ix["l"][lossy], s_col[lossy]], axis=1)
    loss = np.zeros(n)
    counts = net.elem_loss[net.bp_elem]
    loss[ix["l"]] = np.where(counts, lin.bp_r, 0.0)
    loss[ix["v"]] += lin.node_g
    loss *= net.s_base_kva / 1000.0
    c = config.c_p * loss
    # A branch phase with little resistance (reactor, source, regulator) could carry a slack
    # cone for free, its x^2 l term raising the voltage downstream: cost its current as if it
    # had at least r_floor |z|.
    floor = config.r_floor * np.sqrt(lin.bp_z2) * net.s_base_kva / 1000.0
    c[ix["l"]] = np.maximum(c[ix["l"]], config.c_p * floor) + config.l_reg
    if not hard:
        c[ix["y"]] = config.c_v
    return Program(
        c=c,
        c0=0.0,
        A_eq=A_eq,
        b_eq=b_eq,
        A_ub=A_ub,
        b_ub=b_ub,
        lb=lb,
        ub=ub,
        integer=integer,
        cones=cones,
        kappa=kappa_bp[lossy],
        cone_bp=lossy,
        blocks=blocks,
        loss=loss,
        hard=hard,
        fixed=None if fixed is None else (np.asarray(fixed[0]), np.asarray(fixed[1])),
        violation_buses=mon_buses if not hard else np.zeros(0, dtype=np.int64),
    )
