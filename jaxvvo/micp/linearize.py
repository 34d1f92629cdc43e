"""LinDist3Flow coefficients of a branch model: balanced angles or calibrated at a solution.

The three-phase branch-flow equations are exact in terms of the complex ratios of phase
voltages and currents; LinDist3Flow (Arnold, Sankur et al. 2016) replaces them by constants.
For an element with phase-frame impedance ``Z`` (pu) and sending-end flows ``S_psi = P + jQ``:

* voltage drop: ``V_s^phi conj(Z I)^phi = sum_psi conj(Z_phi_psi) gamma_phi_psi S_psi`` with
  ``gamma_phi_psi = V_s^phi / V_s^psi``, so ``v_to^phi = v_s^phi - 2 sum_psi (cp_p P_psi + cp_q
  Q_psi) + z2 l^phi``, ``cp_p = Re(gamma conj Z)``, ``cp_q = -Im(gamma conj Z)``;
* quadratic term and phase loss: ``(Z I)^phi = z_eff^phi I^phi`` with
  ``z_eff^phi = sum_psi Z_phi_psi rho_psi_phi``, ``rho_psi_phi = I^psi / I^phi``:
  ``z2 = |z_eff|^2``, phase loss ``Re(z_eff) l + j Im(z_eff) l``;
* shunts ``Y``: consumed ``conj(y_eff) v`` with ``y_eff^phi = sum_psi Y_phi_psi V^psi / V^phi``;
* delta loads: the share of node ``a`` of a load across ``(a, b)`` is ``S V_a / (V_a - V_b)``;
  its voltage ``|V_a - V_b|^2 / 3`` is taken as ``c (v_a + v_b) / 2``; constant-current loads are
  linearised at the reference (tangent of ``sqrt(u)``).

:func:`balanced_reference` takes ``gamma``, ``rho`` as the balanced ratios ``alpha^(phi - psi)``
(``alpha = exp(-j 2 pi / 3)``): the textbook LinDist3Flow, exact for balanced operation, where
``z_eff`` is the positive-sequence impedance. :func:`reference_from_opendss` takes them from an
OpenDSS solution (e.g. the previous step's settings): the model is then exact at that point
and its error grows with the distance from it. ``coupling="self"`` uses the self impedance
``Z_phi_phi`` for ``z_eff`` (ignores mutual coupling in loss and quadratic term).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxvvo.micp.network import BranchNetwork

__all__ = [
    "Linearization",
    "Reference",
    "balanced_reference",
    "linearize",
    "reference_from_opendss",
]

_ALPHA = np.exp(-2j * np.pi / 3)


class Reference(NamedTuple):
    """Operating point the coefficients are taken at.

    Attributes:
      voltages: [N] complex per-unit node voltages (only ratios and magnitudes are used).
      currents: [F] complex phase currents of every branch phase (only ratios within an element).
      label: ``"balanced"`` or where the point came from.
    """

    voltages: np.ndarray
    currents: np.ndarray
    label: str


class Linearization(NamedTuple):
    """Coefficients of the DistFlow equations (see the module docstring).

    Attributes:
      bp_r, bp_x, bp_z2: [F] phase loss ``(r + jx) l`` and quadratic coefficient ``z2 l``.
      cp_row, cp_col, cp_p, cp_q: [nnz] voltage-drop coupling between branch phases.
      node_g, node_b: [N] total shunt admittance (pu; consumes ``g v``, ``-b v``).
      ld_pp, ld_pq, ld_qp, ld_qq: [K] node power per kW / kvar of the load element (pu/kW).
      ld_const, ld_slope: [K] node power ``= p0 (const + slope (v_a + v_b))``.
      clipped: branch phases whose effective resistance came out negative and was set to 0.
      label: the reference's label.
    """

    bp_r: np.ndarray
    bp_x: np.ndarray
    bp_z2: np.ndarray
    cp_row: np.ndarray
    cp_col: np.ndarray
    cp_p: np.ndarray
    cp_q: np.ndarray
    node_g: np.ndarray
    node_b: np.ndarray
    ld_pp: np.ndarray
    ld_pq: np.ndarray
    ld_qp: np.ndarray
    ld_qq: np.ndarray
    ld_const: np.ndarray
    ld_slope: np.ndarray
    clipped: int
    label: str


def balanced_reference(net: BranchNetwork) -> Reference:
    """Unit voltages and currents at 0, -120, +120 degrees on phases a, b, c."""
    ph = _ALPHA**net.node_phase
    return Reference(voltages=ph.astype(complex), currents=ph[net.bp_to], label="balanced")


def reference_from_opendss(net: BranchNetwork, engine, scenario) -> tuple[Reference, object]:
    """Solve ``scenario`` in OpenDSS and read node voltages and element currents there.

    Returns:
      (the reference, the :class:`~jaxvvo.grid.opendss.OpenDSSResult` of the solve).
    """
    result = engine.solve(scenario)
    if not result.converged:
        raise ValueError(f"case {net.name!r}: OpenDSS did not converge at the reference point")
    v = np.empty(net.n_nodes, dtype=complex)
    has = np.array([len(k) > 0 for k in net.node_dss])
    first = np.array([k[0] if k else 0 for k in net.node_dss])
    v[has] = result.voltages[first[has]] / (net.node_kv[has] * 1e3)
    # nodes without an OpenDSS node (the EMF) take the voltage of the node they feed
    for f in np.flatnonzero(~has[net.bp_from]):
        v[net.bp_from[f]] = v[net.bp_to[f]]
    cur = np.empty(net.n_branch_phases, dtype=complex)
    dss = engine.dss
    starts = np.searchsorted(net.bp_elem, np.arange(len(net.elem_names)))
    for e, name in enumerate(net.elem_names):
        dss.Circuit.SetActiveElement(name)
        c = np.asarray(dss.CktElement.Currents(), dtype=float)
        c = c[0::2] + 1j * c[1::2]
        terminal, conductors = net.elem_cur[e]
        nc = dss.CktElement.NumConductors()
        idx = (terminal - 1) * nc + np.asarray(conductors)
        cur[starts[e] : starts[e] + len(conductors)] = c[idx]
    return Reference(voltages=v, currents=cur, label="opendss"), result


def linearize(
    net: BranchNetwork,
    reference: Reference | None = None,
    *,
    coupling: str = "effective",
    min_current: float = 1e-3,
) -> Linearization:
    """The DistFlow coefficients of ``net`` at ``reference`` (balanced when None).

    Args:
      net: the branch model.
      reference: operating point; phases of an element whose current is below ``min_current``
        times the element's largest fall back to the balanced current ratios.
      coupling: ``"effective"`` (``z_eff`` from the current ratios) or ``"self"`` (``Z_phi_phi``).
    """
    if coupling not in ("effective", "self"):
        raise ValueError(f"coupling must be 'effective' or 'self', not {coupling!r}")
    ref = balanced_reference(net) if reference is None else reference
    V, I = ref.voltages, ref.currents
    F = net.n_branch_phases
    r, x, z2 = np.zeros(F), np.zeros(F), np.zeros(F)
    rows, cols, cpp, cpq = [], [], [], []
    clipped = 0
    starts = np.searchsorted(net.bp_elem, np.arange(len(net.elem_names)))
    for e, z in enumerate(net.elem_z):
        n = z.shape[0]
        f = np.arange(starts[e], starts[e] + n)
        if not np.any(z):
            continue
        use_to = net.elem_vref_to[e] or net.root[net.bp_from[f]].any()
        vs = V[net.bp_to[f]] if use_to else V[net.bp_from[f]]
        gamma = vs[:, None] / vs[None, :]
        m = gamma * np.conj(z)
        ph = net.node_phase[net.bp_to[f]]
        balanced = _ALPHA ** (ph[None, :] - ph[:, None])  # rho_psi_phi, row phi
        i = I[f]
        amax = np.abs(i).max()
        rho = np.where(
            (np.abs(i)[:, None] > min_current * amax) & (amax > 0),
            i[None, :] / np.where(i == 0, 1, i)[:, None],
            balanced,
        )
        zeff = (z * rho).sum(axis=1) if coupling == "effective" else np.diag(z).copy()
        if coupling == "effective" and np.any(zeff.real <= 0.05 * np.abs(np.diag(z)).max()):
            # Unbalanced currents and mutual coupling can make one phase's loss negative,
            # which would let the relaxation go slack; such elements keep the balanced ratios.
            zeff = (z * balanced).sum(axis=1)
            clipped += 1
        re = np.maximum(zeff.real, 0.0)
        r[f], x[f], z2[f] = re, zeff.imag, np.abs(zeff) ** 2
        a, b = np.nonzero(m)
        rows.append(f[a])
        cols.append(f[b])
        cpp.append(m[a, b].real)
        cpq.append(-m[a, b].imag)

    g, bsh = net.node_g.copy(), net.node_b.copy()
    for nodes, y in zip(net.shunt_nodes, net.shunt_y, strict=True):
        vn = V[list(nodes)]
        yeff = (y * (vn[None, :] / vn[:, None])).sum(axis=1)
        np.add.at(g, list(nodes), yeff.real)
        np.add.at(bsh, list(nodes), yeff.imag)

    va, vb = V[net.ld_vnodes[:, 0]], V[net.ld_vnodes[:, 1]]
    delta = net.ld_role > 0
    w = np.where(delta, net.ld_share * va / np.where(delta, va - vb, 1.0), net.ld_share)
    u_ref = np.where(delta, np.abs(va - vb) ** 2 / 3, np.abs(va) ** 2)
    c = np.where(delta, u_ref / ((np.abs(va) ** 2 + np.abs(vb) ** 2) / 2), 1.0)
    zc, ic, pc = net.ld_zip.T
    sq = np.sqrt(u_ref)
    s = net.s_base_kva
    return Linearization(
        bp_r=r,
        bp_x=x,
        bp_z2=z2,
        cp_row=np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64),
        cp_col=np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64),
        cp_p=np.concatenate(cpp) if cpp else np.zeros(0),
        cp_q=np.concatenate(cpq) if cpq else np.zeros(0),
        node_g=g,
        node_b=bsh,
        ld_pp=w.real / s,
        ld_pq=-w.imag / s,
        ld_qp=w.imag / s,
        ld_qq=w.real / s,
        ld_const=pc + ic * sq / 2,
        ld_slope=(zc + ic / (2 * sq)) * c / 2,
        clipped=clipped,
        label=ref.label,
    )
