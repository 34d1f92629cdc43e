"""Independent reference for the power-flow tests: the extracted admittances assembled into one
sparse nodal matrix, OpenDSS's load models written out directly, and a sparse-LU fixed point.
No tree, no two-ports, nothing shared with the solver but the extraction."""

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from powerflow.extract import extract


def arrays(engine):
    c = engine.case
    return extract(
        engine.dss,
        loads=engine.loads,
        pvs=engine.pvs,
        regulators=tuple((g.transformers, g.winding) for g in c.regulators),
        capacitor_units=tuple(u.capacitors for u in c.capacitors),
        label=c.name,
    )


def nodal_matrix(fa, ratio, caps):
    """Sparse Y over padded nodes (3 per bus + ground), source admittance included."""
    nb = len(fa.bus_names)
    n = 3 * nb + 1
    rows, cols, vals = [], [], []

    def add(idx, m):
        for i, a in enumerate(idx):
            for j, b in enumerate(idx):
                if m[i, j] != 0:
                    rows.append(a)
                    cols.append(b)
                    vals.append(m[i, j])

    for a, b, y, terms, _names in fa.branches:
        yy = y + sum(t.y1 / ratio[t.group] + t.y2 / ratio[t.group] ** 2 for t in terms)
        add([3 * a, 3 * a + 1, 3 * a + 2, 3 * b, 3 * b + 1, 3 * b + 2], yy)
    for k in range(nb):
        add([3 * k, 3 * k + 1, 3 * k + 2], fa.shunt[k] + np.tensordot(caps, fa.cap_delta[:, k], 1))
    sb = fa.source_bus
    add([3 * sb, 3 * sb + 1, 3 * sb + 2], fa.source_y)
    for k in np.flatnonzero(~fa.bus_slots.reshape(-1)):
        rows.append(k)
        cols.append(k)
        vals.append(1.0)
    rows.append(n - 1)
    cols.append(n - 1)
    vals.append(1.0)
    return sp.csc_matrix((vals, (rows, cols)), shape=(n, n))


def model_currents(t, p, q, v):
    """OpenDSS's load models written out directly (Load.pas / Generator.pas)."""
    vmag, vb = np.abs(v), t.vbase
    yeq = (p - 1j * q) / vb**2
    vl, v95, v105 = t.vlowpu * vb, t.vminpu * vb, t.vmaxpu * vb
    il = yeq * vl
    with np.errstate(divide="ignore", invalid="ignore"):
        m1 = (yeq * vb / t.vminpu - il) / (v95 - vl)
        low1 = (il + m1 * (vmag - vl)) / vmag * v
        m5 = (yeq * vb - il) / (v95 - vl)
        low5 = (il + m5 * (vmag - vl)) / vmag * v
        pq = np.conj((p + 1j * q) / v)
        ci = np.conj((p + 1j * q) / (v / vmag * vb))
    load1 = np.where(
        vmag <= vl,
        yeq * v,
        np.where(vmag <= v95, low1, np.where(vmag > v105, yeq / t.vmaxpu**2 * v, pq)),
    )
    load5 = np.where(
        vmag <= vl,
        yeq * v,
        np.where(vmag <= v95, low5, np.where(vmag > v105, yeq / t.vmaxpu * v, ci)),
    )
    gen = np.where(
        vmag <= v95, yeq / t.vminpu**2 * v, np.where(vmag > v105, yeq / t.vmaxpu**2 * v, pq)
    )
    out = np.where(t.model == 1, load1, np.where(t.model == 5, load5, yeq * v))
    return np.where(t.model == 11, gen, out)


def reference_solve(fa, s, ratio, iters=300):
    lu = spl.splu(nodal_matrix(fa, ratio, np.asarray(s.caps, float)))
    n = 3 * len(fa.bus_names) + 1
    isrc = np.zeros(n, complex)
    sb = fa.source_bus
    isrc[3 * sb : 3 * sb + 3] = fa.source_y @ fa.source_e
    L, G = fa.loads, fa.gens
    pl = np.asarray(s.load_kw)[L.element] * 1e3 * L.share
    ql = np.asarray(s.load_kvar)[L.element] * 1e3 * L.share
    gkw = np.r_[s.pv_kw, fa.gen_fixed_kw][G.element] * 1e3 * G.share
    gkvar = np.r_[s.pv_kvar, fa.gen_fixed_kvar][G.element] * 1e3 * G.share
    gen_t = G.__class__(**{**G.__dict__, "model": np.full(G.model.size, 11)})
    v = lu.solve(isrc)
    for _ in range(iters):
        v[-1] = 0
        il = model_currents(L, pl, ql, v[L.node_a] - v[L.node_b])
        ig = model_currents(gen_t, gkw, gkvar, v[G.node_a] - v[G.node_b])
        inj = isrc.copy()
        np.subtract.at(inj, L.node_a, il)
        np.add.at(inj, L.node_b, il)
        np.add.at(inj, G.node_a, ig)
        np.subtract.at(inj, G.node_b, ig)
        v = lu.solve(inj)
    v[-1] = 0
    out = v[fa.node_index]
    for pos, src, coef in fa.recovery:
        out[pos] = coef @ v[src]
    return out
