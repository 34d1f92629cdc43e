"""Relax-round-fix: a fast primal heuristic for the MICP, with its own lower bound.

1. **Relax**: the continuous relaxation of the MICP (Clarabel). Its objective is a valid lower
   bound on the MICP optimum (the one-hot tap hull and the capacitor McCormick envelopes are
   exact at integral points, so the relaxation contains every MICP solution).
2. **Round**: each regulator group to the tap nearest its relaxed effective ratio
   ``sqrt(s / v_from)`` (mean over the group's phases), each capacitor to ``u >= 1/2``.
   If that point breaks the hard limits, **dive**: fix one group at a time (the one whose
   relaxed ratio is nearest a tap first) and re-solve the relaxation for the rest.
3. **Fix**: the fixed-integer SOCP at those settings (Clarabel): the best inverter set points
   and the model's flows for them.
4. **Local search**: first-improvement moves of one group by one tap or one capacitor flip,
   each a fixed-integer SOCP; moves of ``+-2 .. +-radius`` taps only when no single move
   improves; until no move improves or the deadline passes.

Under hard limits a rounded point may be infeasible: such points are ranked by the same
settings' violation model (loss plus ``c_v`` per violating bus), below every feasible point, so
that the search walks to feasibility first.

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

_INFEASIBLE = 1e9  # merit offset of settings that break the hard limits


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
    eff = _effective_ratios(net, prog, relax.x)
    taps = _nearest_taps(net, eff)
    caps = (prog.var("u", relax.x) >= 0.5).astype(np.int64)

    cache: dict[tuple, tuple[Program, Solution]] = {}

    def fixed(t, c, hard_limits: bool):
        limits = dict(hard=hard_limits, v_min=v_min, v_max=v_max, v_shift=v_shift)
        return evaluate_fixed(net, lin, step, config, t, c, **limits)

    def value(t, c):
        key = (tuple(t), tuple(c))
        if key not in cache:
            cache[key] = fixed(t, c, hard)
        sol = cache[key][1]
        if sol.feasible:
            return sol.objective
        if not hard:
            return float("inf")
        # Infeasible under hard limits: rank by the elastic (violation) model so that the
        # search walks towards feasibility; every such point ranks below any feasible one.
        if key not in elastic:
            elastic[key] = fixed(t, c, False)[1]
        e = elastic[key]
        return _INFEASIBLE + (e.objective if e.feasible else _INFEASIBLE)

    elastic: dict[tuple, Solution] = {}
    best = value(taps, caps)
    if best >= _INFEASIBLE and (deadline is None or time.perf_counter() < deadline):
        # Rounding all groups at once broke the limits: dive instead, fixing one group at a
        # time (the surest first) and re-solving the relaxation for the others.
        dived = _dive(prog, net, eff, relax.x, deadline)
        if dived is not None and value(*dived) < best:
            taps, caps = dived
            best = value(taps, caps)

    # Moves in order of promise: the last improving move again, a tap towards its relaxed
    # ratio (farthest first), capacitor flips (relaxed u nearest 1/2 first), the other single
    # steps; longer tap moves only when no single move improves. First improvement wins.
    u = prog.var("u", relax.x)

    def moves(t0, c0, size, last):
        if size == 1:
            frac = (eff - net.tap_ratios[t0]) / (net.tap_ratios[1] - net.tap_ratios[0])
            toward = [(g, 1 if frac[g] > 0 else -1) for g in np.argsort(-np.abs(frac))]
            flips = [("cap", c) for c in np.argsort(np.abs(u - 0.5))]
            away = [(g, -d) for g, d in toward]
            order = toward[:1] + flips[:1] + toward[1:] + flips[1:] + away
        else:
            order = [(g, d * size) for g in range(R) for d in (1, -1)]
        if last is not None and last[0] != "cap":
            order = [last, *order]  # keep walking the way that just paid off
        for g, d in order:
            if g == "cap":
                cc = c0.copy()
                cc[d] = 1 - cc[d]
                yield (g, d), t0, cc
            elif 0 <= t0[g] + d < K:
                t = t0.copy()
                t[g] += d
                yield (g, d), t, c0

    rounded = best if best < _INFEASIBLE else float("inf")
    timed_out = False
    size, last = 1, None
    while size <= radius and not timed_out:
        improved = False
        for move, t, c in moves(taps, caps, size, last):
            if (tuple(t), tuple(c)) in cache:
                continue
            if deadline is not None and time.perf_counter() > deadline:
                timed_out = True
                break
            val = value(t, c)
            if val < best - 1e-9 * max(1.0, abs(best)):
                best, taps, caps, improved, last = val, t, c, True, move
                break
        size = 1 if improved else size + 1
        if not improved:
            last = None
    key = (tuple(taps), tuple(caps))
    fixed_prog, fixed_sol = cache[key] if key in cache else (None, None)
    feasible = fixed_sol is not None and fixed_sol.feasible
    if not feasible:
        best = float("inf")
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


def _effective_ratios(net, prog, x) -> np.ndarray:
    """[R] relaxed effective turns ratio of each group, sqrt(mean over its phases of s / v)."""
    R = len(net.group_names)
    tapped = np.flatnonzero(net.bp_group >= 0)
    ratio2 = prog.var("s", x) / np.maximum(x[prog.blocks["v"]][net.bp_from[tapped]], 1e-9)
    eff = np.zeros(R)
    np.add.at(eff, net.bp_group[tapped], ratio2)
    return np.sqrt(eff / np.maximum(np.bincount(net.bp_group[tapped], minlength=R), 1))


def _nearest_taps(net, eff) -> np.ndarray:
    return np.abs(eff[:, None] - net.tap_ratios[None, :]).argmin(axis=1).astype(np.int64)


def _dive(prog: Program, net, eff, x, deadline):
    """Fix the groups one by one (the one nearest a tap first) at their nearest tap, or the
    neighbour across the relaxed ratio when the nearest makes the relaxation infeasible;
    re-solve the relaxation in between."""
    R, K = len(net.group_names), len(net.tap_ratios)
    lam = prog.blocks["lam"]
    lb, ub = prog.lb.copy(), prog.ub.copy()
    free = list(range(R))
    while free:
        near = _nearest_taps(net, eff)
        g = min(free, key=lambda k: abs(eff[k] - net.tap_ratios[near[k]]))
        other = near[g] + (1 if eff[g] > net.tap_ratios[near[g]] else -1)
        sol = None
        for k in (near[g], other):  # the nearest tap, else the one across the relaxed ratio
            if not 0 <= k < K or (deadline is not None and time.perf_counter() > deadline):
                continue
            one = np.zeros(K)
            one[k] = 1.0
            lo, hi = lb.copy(), ub.copy()
            lo[lam.start + g * K : lam.start + (g + 1) * K] = one
            hi[lam.start + g * K : lam.start + (g + 1) * K] = one
            sol = solve_conic(dataclasses.replace(prog, lb=lo, ub=hi))
            if sol.feasible:
                lb, ub = lo, hi
                break
        if sol is None or not sol.feasible:
            return None
        free.remove(g)
        x = sol.x
        eff = _effective_ratios(net, prog, x)
    taps = prog.var("lam", x).reshape(R, K).argmax(axis=1).astype(np.int64)
    return taps, (prog.var("u", x) >= 0.5).astype(np.int64)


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
