"""Relax-round-fix: a fast primal heuristic for the MICP, with its own lower bound.

1. **Relax**: the continuous relaxation of the MICP (Clarabel). Its objective is a valid lower
   bound on the MICP optimum (the one-hot tap hull and the capacitor McCormick envelopes are
   exact at integral points, so the relaxation contains every MICP solution).
2. **Round**: each regulator group to the tap nearest its relaxed effective ratio
   ``sqrt(s / v_from)`` (mean over the group's phases), each capacitor to ``u >= 1/2``.
3. **Fix**: the fixed-integer SOCP at those settings (Clarabel): the best inverter set points
   and the model's flows for them.
4. **Local search**: first-improvement moves of one group by one tap or one capacitor flip,
   each a fixed-integer SOCP; moves of ``+-2 .. +-radius`` taps only when no single move
   improves; until no move improves or the deadline passes.

With violation binaries (``hard=False``) the fixed step solves the SOCP with the binaries
relaxed, then marks every bus whose relaxed binary is positive as violating and solves again
with those binaries fixed: an upper bound with integral binaries.

The answer's :func:`micp_point` is the point in the MICP's variables (one-hot taps, hull
variables, McCormick products) that SCIP takes as its first incumbent.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import numpy as np

from jaxvvo.micp.linearize import Linearization
from jaxvvo.micp.model import MICPConfig, Program, StepInput, build_program
from jaxvvo.micp.network import BranchNetwork
from jaxvvo.micp.solvers import Solution, solve_conic

__all__ = ["RRFResult", "evaluate_fixed", "micp_point", "relax_round_fix"]


class RRFResult(NamedTuple):
    """Outcome of relax-round-fix.

    Attributes:
      taps, caps: [R], [C] best integer settings found (None when nothing feasible was found).
      program, solution: the fixed-integer SOCP at those settings and its solution.
      objective: its objective ($), ``inf`` when none is feasible.
      bound: the relaxation's objective (a lower bound; ``inf`` if the relaxation is infeasible).
      relaxation: the relaxation's programme and solution.
      evaluations: fixed-integer SOCPs solved.
      rounded: objective of the rounded point before the local search.
      seconds: wall time.
      timed_out: the local search stopped at the deadline.
    """

    taps: np.ndarray | None
    caps: np.ndarray | None
    program: Program | None
    solution: Solution | None
    objective: float
    bound: float
    relaxation: tuple[Program, Solution]
    evaluations: int
    rounded: float
    seconds: float
    timed_out: bool


def _with_bounds(prog: Program, name: str, lb, ub) -> Program:
    lo, hi = prog.lb.copy(), prog.ub.copy()
    lo[prog.blocks[name]], hi[prog.blocks[name]] = lb, ub
    return dataclasses.replace(prog, lb=lo, ub=hi)


def evaluate_fixed(net, lin, step, config, taps, caps, *, hard, v_min, v_max, v_shift=None):
    """The fixed-integer SOCP at ``taps``, ``caps``: (programme, solution)."""
    prog = build_program(
        net,
        lin,
        step,
        config,
        v_min=v_min,
        v_max=v_max,
        hard=hard,
        fixed=(taps, caps),
        v_shift=v_shift,
    )
    sol = solve_conic(prog)
    if hard or not sol.feasible:
        return prog, sol
    y = prog.var("y", sol.x)
    on = (y > 1e-6).astype(float)
    prog = _with_bounds(prog, "y", on, on)
    return prog, solve_conic(prog)


def relax_round_fix(
    net: BranchNetwork,
    lin: Linearization,
    step: StepInput,
    config: MICPConfig | None = None,
    *,
    hard: bool = True,
    v_min: float = 0.95,
    v_max: float = 1.05,
    radius: int = 2,
    deadline: float | None = None,
    v_shift: np.ndarray | None = None,
) -> RRFResult:
    """Relax, round, fix and search locally (see the module docstring).

    Args:
      deadline: ``time.perf_counter()`` value after which no new move is tried.
      v_shift: [N, 2] corrections of the model's squared voltage (see
        :func:`~jaxvvo.micp.model.build_program`).
    """
    t0 = time.perf_counter()
    config = MICPConfig() if config is None else config
    prog = build_program(
        net, lin, step, config, v_min=v_min, v_max=v_max, hard=hard, v_shift=v_shift
    )
    relax = solve_conic(prog)
    R, K = len(net.group_names), len(net.tap_ratios)
    if not relax.feasible:
        return RRFResult(
            taps=None,
            caps=None,
            program=None,
            solution=None,
            objective=float("inf"),
            bound=relax.bound,
            relaxation=(prog, relax),
            evaluations=0,
            rounded=float("inf"),
            seconds=time.perf_counter() - t0,
            timed_out=False,
        )
    lam = prog.var("lam", relax.x).reshape(R, K)
    tapped = np.flatnonzero(net.bp_group >= 0)
    ratio2 = prog.var("s", relax.x) / np.maximum(
        relax.x[prog.blocks["v"]][net.bp_from[tapped]], 1e-9
    )
    eff = np.zeros(R)
    np.add.at(eff, net.bp_group[tapped], ratio2)
    eff = np.sqrt(eff / np.maximum(np.bincount(net.bp_group[tapped], minlength=R), 1))
    taps = np.abs(eff[:, None] - net.tap_ratios[None, :]).argmin(axis=1).astype(np.int64)
    caps = (prog.var("u", relax.x) >= 0.5).astype(np.int64)

    cache: dict[tuple, tuple[Program, Solution]] = {}

    def value(t, c):
        key = (tuple(t), tuple(c))
        if key not in cache:
            cache[key] = evaluate_fixed(
                net, lin, step, config, t, c, hard=hard, v_min=v_min, v_max=v_max, v_shift=v_shift
            )
        return cache[key][1].objective if cache[key][1].feasible else float("inf")

    best = value(taps, caps)
    if not np.isfinite(best):  # the rounded point is infeasible: try the most likely taps
        alt = lam.argmax(axis=1)
        if value(alt, caps) < best:
            taps, best = alt, value(alt, caps)

    # Moves in order of promise: a tap towards the other side of its relaxed ratio (most
    # fractional first), capacitor flips (relaxed u nearest 1/2 first), then the other single
    # steps; longer tap moves only when no single move improves. First improvement wins.
    u = prog.var("u", relax.x)
    frac = (eff - net.tap_ratios[taps]) / (net.tap_ratios[1] - net.tap_ratios[0])

    def moves(t0, c0, size):
        if size == 1:
            toward = [(g, 1 if frac[g] > 0 else -1) for g in np.argsort(-np.abs(frac))]
            flips = [("cap", c) for c in np.argsort(np.abs(u - 0.5))]
            away = [(g, -d) for g, d in toward]
            order = toward[:1] + flips[:1] + toward[1:] + flips[1:] + away
        else:
            order = [(g, d * size) for g in range(R) for d in (1, -1)]
        for g, d in order:
            if g == "cap":
                cc = c0.copy()
                cc[d] = 1 - cc[d]
                yield t0, cc
            elif 0 <= t0[g] + d < K:
                t = t0.copy()
                t[g] += d
                yield t, c0

    rounded = best
    timed_out = False
    size = 1
    while size <= radius and not timed_out:
        improved = False
        for t, c in moves(taps, caps, size):
            if (tuple(t), tuple(c)) in cache:
                continue
            if deadline is not None and time.perf_counter() > deadline:
                timed_out = True
                break
            val = value(t, c)
            if val < best - 1e-9 * max(1.0, abs(best)):
                best, taps, caps, improved = val, t, c, True
                break
        size = 1 if improved else size + 1
    key = (tuple(taps), tuple(caps))
    fixed_prog, fixed_sol = cache[key] if key in cache else (None, None)
    feasible = fixed_sol is not None and fixed_sol.feasible
    return RRFResult(
        taps=taps if feasible else None,
        caps=caps if feasible else None,
        program=fixed_prog,
        solution=fixed_sol,
        objective=best,
        bound=relax.objective,
        relaxation=(prog, relax),
        evaluations=len(cache),
        rounded=rounded,
        seconds=time.perf_counter() - t0,
        timed_out=timed_out,
    )


def micp_point(net: BranchNetwork, micp: Program, fixed: Program, x: np.ndarray) -> np.ndarray:
    """The fixed-integer solution ``x`` of ``fixed`` written in the MICP programme's variables."""
    out = np.zeros(micp.n)
    for name in ("v", "P", "Q", "l", "q_pv"):
        out[micp.blocks[name]] = x[fixed.blocks[name]]
    if "y" in micp.blocks:
        out[micp.blocks["y"]] = np.rint(x[fixed.blocks["y"]]) if "y" in fixed.blocks else 0.0
    taps, caps = fixed.fixed
    R, K = len(net.group_names), len(net.tap_ratios)
    lam = np.zeros((R, K))
    lam[np.arange(R), taps] = 1.0
    out[micp.blocks["lam"]] = lam.ravel()
    tapped = np.flatnonzero(net.bp_group >= 0)
    v = x[fixed.blocks["v"]]
    vf = v[net.bp_from[tapped]]
    z = lam[net.bp_group[tapped]] * vf[:, None]
    out[micp.blocks["z"]] = z.ravel()
    out[micp.blocks["s"]] = (z * net.tap_ratios**2).sum(axis=1)
    out[micp.blocks["u"]] = caps
    sw = np.flatnonzero(net.cap_unit >= 0)
    out[micp.blocks["w"]] = np.asarray(caps, dtype=float)[net.cap_unit[sw]] * v[net.cap_node[sw]]
    return out
