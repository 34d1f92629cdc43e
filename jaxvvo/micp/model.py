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

from jaxvvo.micp.constraints import (
    Bounds,
    Columns,
    SparseRows,
    Structure,
    VoltageBand,
    capacitor_mccormick,
    power_balance,
    structure,
    tap_hull,
    violation_rows,
    voltage_drop,
)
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
    ``violation_buses`` [B] the bus index of each ``y``; ``cone_bp`` [K] the branch phase of
    each cone (rows of ``cones``: columns of ``P``, ``Q``, ``l``, ``s``; ``kappa`` [K]).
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


def _layout(net: BranchNetwork, sets: Structure, *, integers: bool, hard: bool):
    """``(blocks, columns, n)``: the variables in order, integers only when not fixed and
    violation binaries only with soft limits."""
    R, K = len(net.group_names), len(net.tap_ratios)
    F, T = net.n_branch_phases, len(sets.tapped)
    sizes = {"v": net.n_nodes, "P": F, "Q": F, "l": F, "q_pv": len(net.pv_names)}
    if integers:
        sizes.update(lam=R * K, z=T * K, s=T, u=len(net.cap_names), w=len(sets.switched))
    if not hard:
        sizes["y"] = len(sets.monitored_buses)
    blocks, offset = {}, 0
    for name, size in sizes.items():
        blocks[name] = slice(offset, offset + size)
        offset += size
    empty = np.zeros(0, dtype=np.int64)
    columns = Columns(
        **{
            name: np.arange(blocks[name].start, blocks[name].stop) if name in blocks else empty
            for name in Columns._fields
        }
    )
    return blocks, columns, offset


def _voltage_band(net, config: MICPConfig, v_min, v_max, hard, v_shift) -> VoltageBand:
    """Bounds of ``v``: the physical range, the hard band (shifted) at monitored nodes when
    ``hard``, the source voltage at the roots."""
    physical_lo, physical_hi = config.v_physical[0] ** 2, config.v_physical[1] ** 2
    band_lo, band_hi = (v_min + config.margin) ** 2, (v_max - config.margin) ** 2
    shift = np.zeros((net.n_nodes, 2)) if v_shift is None else np.asarray(v_shift, dtype=float)
    lower, upper = np.full(net.n_nodes, physical_lo), np.full(net.n_nodes, physical_hi)
    if hard:
        mon = net.monitored
        lower[mon] = band_lo - shift[mon, 0]
        upper[mon] = np.maximum(band_hi - shift[mon, 1], lower[mon])
    lower[net.root], upper[net.root] = net.root_v**2, net.root_v**2
    return VoltageBand(physical_lo, physical_hi, band_lo, band_hi, shift, lower, upper)


def _continuous_bounds(net, lin, step, config, cols: Columns, band, n) -> Bounds:
    """Bounds of ``v`` (the band), ``l`` (the current guard; zero on ideal branches) and
    ``q_pv`` (inverter capability at the step's active power)."""
    bounds = Bounds(np.full(n, -np.inf), np.full(n, np.inf), np.zeros(n, dtype=bool))
    lb, ub = bounds.lb, bounds.ub
    lb[cols.v], ub[cols.v] = band.lower, band.upper
    lb[cols.l], ub[cols.l] = 0.0, np.where(lin.bp_z2 > 0, config.i_max**2, 0.0)
    p_pv = np.asarray(step.pv_kw, dtype=float)
    q_max = np.sqrt(np.maximum(net.pv_kva**2 - p_pv**2, 0.0)) / net.s_base_kva
    lb[cols.q_pv], ub[cols.q_pv] = -q_max, q_max
    return bounds


def _objective(net, lin, config: MICPConfig, cols: Columns, n: int, hard: bool):
    """``(c [n], loss [n])``: the loss in MW is ``loss @ x``; ``c`` costs it at ``c_p``, every
    squared current at no less than ``c_p r_floor |z|`` plus ``l_reg``, and each violation
    binary at ``c_v``."""
    loss = np.zeros(n)
    counts = net.elem_loss[net.bp_elem]
    loss[cols.l] = np.where(counts, lin.bp_r, 0.0)
    loss[cols.v] += lin.node_g
    loss *= net.s_base_kva / 1000.0
    c = config.c_p * loss
    # A branch phase with little resistance (reactor, source, regulator) could carry a slack
    # cone for free, its x^2 l term raising the voltage downstream: cost its current as if it
    # had at least r_floor |z|.
    floor = config.r_floor * np.sqrt(lin.bp_z2) * net.s_base_kva / 1000.0
    c[cols.l] = np.maximum(c[cols.l], config.c_p * floor) + config.l_reg
    if not hard:
        c[cols.y] = config.c_v
    return c, loss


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
    sets = structure(net)
    blocks, cols, n = _layout(net, sets, integers=fixed is None, hard=hard)
    band = _voltage_band(net, config, v_min, v_max, hard, v_shift)
    bounds = _continuous_bounds(net, lin, step, config, cols, band, n)
    eq, ineq = SparseRows(), SparseRows()
    balance = power_balance(eq, net, lin, step, cols, sets, fixed)
    drop = voltage_drop(eq, net, lin, cols, sets, fixed)
    if fixed is None:
        tap_hull(eq, ineq, bounds, net, cols, sets, band, drop)
        capacitor_mccormick(eq, ineq, bounds, net, cols, sets, band, balance)
    if not hard:
        violation_rows(ineq, bounds, net, cols, sets, band)
    A_eq, b_eq = eq.matrix(n)
    b_eq = b_eq + np.pad(balance.rhs, (0, len(b_eq) - len(balance.rhs)))
    A_ub, b_ub = ineq.matrix(n)
    # cones on branch phases with impedance; ideal ones need no current
    lossy = np.flatnonzero(lin.bp_z2 > 0)
    cones = np.stack([cols.P[lossy], cols.Q[lossy], cols.l[lossy], drop.s_col[lossy]], axis=1)
    c, loss = _objective(net, lin, config, cols, n, hard)
    return Program(
        c=c,
        c0=0.0,
        A_eq=A_eq,
        b_eq=b_eq,
        A_ub=A_ub,
        b_ub=b_ub,
        lb=bounds.lb,
        ub=bounds.ub,
        integer=bounds.integer,
        cones=cones,
        kappa=drop.kappa[lossy],
        cone_bp=lossy,
        blocks=blocks,
        loss=loss,
        hard=hard,
        fixed=None if fixed is None else (np.asarray(fixed[0]), np.asarray(fixed[1])),
        violation_buses=sets.monitored_buses if not hard else np.zeros(0, dtype=np.int64),
    )
