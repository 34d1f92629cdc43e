"""Solvers for a :class:`~jaxvvo.micp.model.Program`: Clarabel (continuous) and SCIP (MICP).

* :func:`solve_conic`: the continuous SOCP with Clarabel (interior point), integers relaxed to
  their bounds: the relaxation of the MICP, or the fixed-integer SOCP when the programme was
  built with ``fixed=...``. Rotated cones ``P^2 + Q^2 <= (kappa l) s`` enter as the standard cone
  ``||(kappa l - s, 2P, 2Q)|| <= kappa l + s``.
* :func:`solve_scip`: the MICP with SCIP through PySCIPOpt. Cones are written in the quadratic
  form ``P*P + Q*Q <= kappa*l*s``, which SCIP recognises as second-order cones (the same cone
  written with a square root stalls). A known feasible point (relax-round-fix) is handed over
  with ``addSol`` as the incumbent. Time limit, status, primal and dual bound and gap are
  recorded.

Both return a :class:`Solution` whose ``x`` is laid out as the programme's variables.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from jaxvvo.micp.model import Program

__all__ = ["Solution", "cone_gap", "solve_conic", "solve_scip"]


class Solution(NamedTuple):
    """A solver's answer.

    Attributes:
      x: [n] primal point (NaN when none was found).
      status: solver status in lower case (``optimal``, ``infeasible``, ``timelimit``, ...).
      feasible: a primal point satisfying the constraints to tolerance exists in ``x``.
      objective: objective at ``x`` ($ per hour of the step), ``inf`` when infeasible.
      bound: best proven lower bound on the objective (``-inf`` when unknown).
      gap: relative gap ``(objective - bound) / |objective|`` (``inf`` when unknown).
      seconds: wall time of the solve (building the solver's model included).
      iterations: interior-point iterations or branch-and-bound nodes.
      warm_start: for SCIP, whether the handed-over incumbent was accepted (else None).
    """

    x: np.ndarray
    status: str
    feasible: bool
    objective: float
    bound: float
    gap: float
    seconds: float
    iterations: int
    warm_start: bool | None = None


def _gap(obj: float, bound: float) -> float:
    if not np.isfinite(obj) or not np.isfinite(bound):
        return float("inf")
    return max(obj - bound, 0.0) / max(abs(obj), 1e-12)


def cone_gap(prog: Program, x: np.ndarray) -> tuple[float, float]:
    """Tightness of the relaxed cones at ``x``.

    Returns:
      (the largest relative excess of the current, ``1 - |I_flow| / sqrt(l)`` with
      ``|I_flow|^2 = (P^2 + Q^2) / (kappa s)``, over branch phases carrying at least 1e-3 of the
      largest current (idle branches excluded); the "fake" loss
      ``sum r (l - |I_flow|^2)`` in kW that slack cones add).
    """
    if len(prog.cones) == 0:
        return 0.0, 0.0
    p, q, l, s = (x[prog.cones[:, k]] for k in range(4))
    i2 = (p * p + q * q) / np.maximum(prog.kappa * s, 1e-12)
    big = l >= 1e-6 * max(float(l.max()), 1e-30)
    rel = float(np.max(1 - np.sqrt(i2[big] / l[big]))) if big.any() else 0.0
    r = prog.loss[prog.cones[:, 2]]  # MW per unit of l
    fake = float(np.sum(r * (l - i2))) * 1000.0
    return max(rel, 0.0), fake


def solve_conic(prog: Program, *, settings: dict | None = None) -> Solution:
    """Solve the continuous programme (integers relaxed) with Clarabel."""
    # clarabel is the optional `micp` extra: imported where it is used, so that the rest of
    # jaxvvo.micp (models, networks, judges) imports without it
    import clarabel

    t0 = time.perf_counter()
    n = prog.n
    lb, ub = prog.lb, prog.ub
    fix = np.flatnonzero(np.isfinite(lb) & (lb == ub))
    lo = np.flatnonzero(np.isfinite(lb) & (lb != ub))
    hi = np.flatnonzero(np.isfinite(ub) & (lb != ub))
    eye = sp.identity(n, format="csr")
    k = len(prog.cones)
    cone_rows = None
    if k:
        pi, qi, li, si = prog.cones.T
        rows = np.repeat(np.arange(4 * k).reshape(k, 4), [2, 2, 1, 1], axis=1)
        cols = np.stack([li, si, li, si, pi, qi], axis=1)
        vals = np.stack(
            [-prog.kappa, -np.ones(k), -prog.kappa, np.ones(k), -2 * np.ones(k), -2 * np.ones(k)],
            axis=1,
        )
        cone_rows = sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(4 * k, n))
    blocks = [prog.A_eq, eye[fix], prog.A_ub, eye[hi], -eye[lo]]
    rhs = [prog.b_eq, lb[fix], prog.b_ub, ub[hi], -lb[lo]]
    if cone_rows is not None:
        blocks.append(cone_rows)
        rhs.append(np.zeros(4 * k))
    A = sp.vstack(blocks, format="csc")
    b = np.concatenate(rhs)
    cones = [
        clarabel.ZeroConeT(prog.A_eq.shape[0] + len(fix)),
        clarabel.NonnegativeConeT(prog.A_ub.shape[0] + len(hi) + len(lo)),
    ] + [clarabel.SecondOrderConeT(4)] * k
    s = clarabel.DefaultSettings()
    s.verbose = False
    for key, val in (settings or {}).items():
        setattr(s, key, val)
    P = sp.csc_matrix((n, n))
    solver = clarabel.DefaultSolver(P, prog.c, A, b, cones, s)
    sol = solver.solve()
    status = str(sol.status).split(".")[-1].lower()
    ok = status in ("solved", "almostsolved")
    x = np.asarray(sol.x, dtype=float) if ok else np.full(n, np.nan)
    obj = float(prog.c @ x + prog.c0) if ok else float("inf")
    infeasible = "infeasible" in status
    return Solution(
        x=x,
        status="optimal" if status == "solved" else status,
        feasible=ok,
        objective=obj,
        bound=obj if ok else (float("inf") if infeasible else -float("inf")),
        gap=0.0 if ok else float("inf"),
        seconds=time.perf_counter() - t0,
        iterations=int(sol.iterations),
    )


@contextlib.contextmanager
def _c_stdout_silenced():
    """SoPlex prints tolerance warnings straight to file descriptor 1 (not through SCIP's
    message handler, so ``hideOutput`` misses them); they would corrupt ``--json`` output."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no real stdout (embedded interpreters): nothing to protect
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def solve_scip(
    prog: Program,
    *,
    time_limit: float = 60.0,
    warm: np.ndarray | None = None,
    mip_gap: float = 1e-4,
    threads: int = 1,
) -> Solution:
    """Solve the MICP with SCIP (PySCIPOpt), optionally starting from the incumbent ``warm``."""
    # pyscipopt is the optional `micp` extra: imported where it is used (as clarabel above)
    from pyscipopt import Model, quicksum

    t0 = time.perf_counter()
    m = Model()
    m.hideOutput()
    m.setParam("limits/time", max(float(time_limit), 0.1))
    m.setParam("limits/gap", mip_gap)
    m.setParam("parallel/maxnthreads", threads)
    n = prog.n
    inf = m.infinity()
    lb = np.where(np.isfinite(prog.lb), prog.lb, -inf)
    ub = np.where(np.isfinite(prog.ub), prog.ub, inf)
    xs = [
        m.addVar(
            lb=float(lb[i]),
            ub=float(ub[i]),
            vtype="B" if prog.integer[i] else "C",
            obj=float(prog.c[i]),
        )
        for i in range(n)
    ]
    for A, b, sense in ((prog.A_eq, prog.b_eq, "eq"), (prog.A_ub, prog.b_ub, "ub")):
        A = A.tocsr()
        for r in range(A.shape[0]):
            lo, hi = A.indptr[r], A.indptr[r + 1]
            expr = quicksum(v * xs[j] for j, v in zip(A.indices[lo:hi], A.data[lo:hi], strict=True))
            m.addCons(expr == b[r] if sense == "eq" else expr <= b[r])
    for (pi, qi, li, si), kap in zip(prog.cones, prog.kappa, strict=True):
        m.addCons(xs[pi] * xs[pi] + xs[qi] * xs[qi] <= float(kap) * xs[li] * xs[si])
    accepted = None
    if warm is not None and np.all(np.isfinite(warm)):
        sol = m.createSol()
        for i in range(n):
            m.setSolVal(sol, xs[i], float(warm[i]))
        accepted = bool(m.addSol(sol))
    with _c_stdout_silenced():
        m.optimize()
    status = m.getStatus().lower()
    seconds = time.perf_counter() - t0
    if m.getNSols() > 0:
        best = m.getBestSol()
        x = np.array([m.getSolVal(best, v) for v in xs])
        obj = float(m.getObjVal()) + prog.c0
        feasible = True
    else:
        x, obj, feasible = np.full(n, np.nan), float("inf"), False
    bound = float(m.getDualbound()) + prog.c0 if status != "infeasible" else float("inf")
    return Solution(
        x=x,
        status=status,
        feasible=feasible,
        objective=obj,
        bound=bound,
        gap=_gap(obj, bound),
        seconds=seconds,
        iterations=int(m.getNNodes()),
        warm_start=accepted,
    )
