"""One MICP time step: hard limits first, violation binaries only if that is infeasible.

:func:`solve_step` runs, for one half-hour's forecast injections:

1. the MICP with hard voltage limits ``[v_min + margin, v_max - margin]``: relax-round-fix
   (Clarabel), then, for ``method`` ``"scip"`` or ``"auto"`` on small networks, SCIP warm-started
   with the relax-round-fix point (``addSol``) under the step's time limit;
2. if no hard-limit solution exists (the relaxation or SCIP proves it infeasible, or neither finds
   a point), the same with one violation binary per monitored bus, costed ``c_v`` each; the
   result says so (``mode="violations"`` and a message);
3. if the hard-limit solution is not exact (a cone gap above ``cone_tol``: near the lower
   limit the relaxation can lift voltages with "fake" current, ``v_j = v_i - 2(rP + xQ) +
   |z|^2 l``), the violation model is solved too and kept when its objective is lower (it
   relaxes the hard model, so its optimum never costs more); the message says which.

Optionally (``corrections > 0``) the decision is checked against an exact power flow of the same
forecast (``exact(decision) -> per-node squared voltages``); if an exact voltage leaves the
limits, the model's voltages are shifted by the exact-minus-model difference and the step is
solved again (a fixed-point correction of the DistFlow approximation). Every answer is checked
the same way and the one with the fewest exact violations (then the lowest objective) is kept,
so a correction never makes a step worse in the exact power flow.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from jaxvvo.micp.linearize import Linearization
from jaxvvo.micp.model import MICPConfig, Program, StepInput
from jaxvvo.micp.network import BranchNetwork
from jaxvvo.micp.rrf import RRFResult, micp_point, relax_round_fix
from jaxvvo.micp.solvers import cone_gap, solve_scip

__all__ = ["Decision", "SolverOptions", "StepResult", "solve_step"]


class Decision(NamedTuple):
    """Settings for one step: ``taps`` [R] int positions, ``caps`` [C] 0/1, ``q_kvar`` [G]."""

    taps: np.ndarray
    caps: np.ndarray
    q_kvar: np.ndarray


@dataclass(frozen=True)
class SolverOptions:
    """How a step is solved.

    Attributes:
      method: ``"rrf"`` (relax-round-fix alone), ``"scip"`` (SCIP warm-started by
        relax-round-fix), or ``"auto"`` (SCIP on networks up to ``scip_max_nodes`` nodes).
      time_limit: wall-clock seconds per step for the local search and SCIP together.
      mip_gap: SCIP's relative gap target.
      radius: largest tap move of the local search.
      scip_max_nodes: ``"auto"`` uses SCIP up to this many model nodes: the 13-bus case (44)
        but not the 123-bus one (281), where SCIP takes 1-2 minutes a step and relax-round-fix
        lands within 1 % of its bound in seconds (SCIP found no feasible point at 1000 buses in
        300 s in the project's measurements).
      corrections: exact-power-flow voltage corrections (re-solves) per step.
      cone_tol: largest relative cone gap (:func:`~jaxvvo.micp.solvers.cone_gap`) a hard-limit
        answer may have before the violation model is tried as well (``inf``: never).
    """

    method: str = "auto"
    time_limit: float = 60.0
    mip_gap: float = 1e-4
    radius: int = 2
    scip_max_nodes: int = 100
    corrections: int = 1
    cone_tol: float = 1e-3


class StepResult(NamedTuple):
    """The MICP's answer for one step.

    Attributes:
      decision: the settings.
      mode: ``"hard"`` or ``"violations"`` (hard limits were infeasible).
      message: what happened, for the output (fallbacks and corrections named).
      method: which solver produced the decision (``"rrf"`` or ``"scip"``).
      status: that solver's status.
      objective: objective of the decision in the model ($ for the step's hour).
      bound: best lower bound (SCIP's dual bound, else the relaxation's).
      gap: ``(objective - bound) / objective``.
      model_loss_kw: the model's loss at the decision (kW).
      model_v: [N] the model's voltage magnitudes (pu), network node order.
      cone_gap: largest relative cone gap at the decision; fake_loss_kw: loss the slack cones add.
      seconds: wall time of the whole step (models, solvers, corrections).
      rrf: relax-round-fix summary; scip: SCIP summary or None.
      corrections: exact-power-flow corrections applied.
    """

    decision: Decision
    mode: str
    message: str
    method: str
    status: str
    objective: float
    bound: float
    gap: float
    model_loss_kw: float
    model_v: np.ndarray
    cone_gap: float
    fake_loss_kw: float
    seconds: float
    rrf: dict
    scip: dict | None
    corrections: int


class _Answer(NamedTuple):
    """A solver's point in a programme: the decision's source."""

    program: Program
    x: np.ndarray
    method: str
    status: str
    objective: float
    bound: float


class _Attempt(NamedTuple):
    """One mode's outcome: its answer (None when nothing feasible was found) and the solver
    summaries."""

    answer: _Answer | None
    rrf_info: dict
    scip_info: dict | None


def _solve_mode(net, lin, step, config, options, hard, v_min, v_max, deadline, v_shift):
    """Relax-round-fix, then SCIP where ``options`` ask for it, under hard or soft limits."""
    rrf = relax_round_fix(
        net,
        lin,
        step,
        config,
        hard=hard,
        v_min=v_min,
        v_max=v_max,
        radius=options.radius,
        deadline=deadline,
        v_shift=v_shift,
    )
    rrf_info = dict(
        objective=rrf.objective,
        bound=rrf.bound,
        evaluations=rrf.evaluations,
        rounded=rrf.rounded,
        relaxation_seconds=rrf.relaxation[1].seconds,
        seconds=rrf.seconds,
        timed_out=rrf.timed_out,
        relaxation_status=rrf.relaxation[1].status,
    )
    use_scip = options.method == "scip" or (
        options.method == "auto" and net.n_nodes <= options.scip_max_nodes
    )
    relaxation_infeasible = "infeasible" in rrf.relaxation[1].status
    if not use_scip or relaxation_infeasible:
        return _Attempt(_rrf_answer(rrf, rrf.bound), rrf_info, None)
    micp = rrf.relaxation[0]
    warm = None if rrf.taps is None else micp_point(net, micp, rrf.program, rrf.solution.x)
    left = max(deadline - time.perf_counter(), 1.0)
    sc = solve_scip(micp, time_limit=left, warm=warm, mip_gap=options.mip_gap)
    scip_info = dict(
        status=sc.status,
        objective=sc.objective,
        bound=sc.bound,
        gap=sc.gap,
        seconds=sc.seconds,
        nodes=sc.iterations,
        warm_start=sc.warm_start,
    )
    bound = max(sc.bound, rrf.bound) if np.isfinite(sc.bound) else rrf.bound
    if sc.feasible and sc.objective <= rrf.objective + 1e-9 * max(1, abs(rrf.objective)):
        return _Attempt(
            _Answer(micp, sc.x, "scip", sc.status, sc.objective, bound), rrf_info, scip_info
        )
    return _Attempt(_rrf_answer(rrf, bound), rrf_info, scip_info)


class _Kept(NamedTuple):
    """The best answer so far under the exact check: its rank (exact violations, objective),
    attempt, decision and mode."""

    rank: tuple[int, float]
    attempt: _Attempt
    decision: Decision
    mode: str


def _rrf_answer(rrf: RRFResult, bound: float) -> _Answer | None:
    """Relax-round-fix's fixed-integer point, None when it found none."""
    if rrf.taps is None:
        return None
    sol = rrf.solution
    return _Answer(rrf.program, sol.x, "rrf", sol.status, rrf.objective, bound)


def _decision(net, prog, x) -> Decision:
    R, K = len(net.group_names), len(net.tap_ratios)
    if prog.fixed is not None:
        taps, caps = prog.fixed
    else:
        taps = prog.var("lam", x).reshape(R, K).argmax(axis=1)
        caps = np.rint(prog.var("u", x))
    sl = prog.blocks["q_pv"]
    # solver tolerance can leave |q| a hair above sqrt(s^2 - p^2): clip onto Eq. (5)
    q = np.clip(x[sl], prog.lb[sl], prog.ub[sl]) * net.s_base_kva
    return Decision(np.asarray(taps, dtype=np.int64), np.asarray(caps, dtype=np.int64), q)


def solve_step(
    net: BranchNetwork,
    lin: Linearization,
    step: StepInput,
    config: MICPConfig | None = None,
    options: SolverOptions | None = None,
    *,
    v_min: float = 0.95,
    v_max: float = 1.05,
    exact: Callable[[Decision], np.ndarray] | None = None,
) -> StepResult:
    """Solve one step (see the module docstring).

    Args:
      exact: maps a decision to ``[N, 2]`` exact squared voltages (lowest and highest over the
        OpenDSS nodes each model node stands for) at the step's forecast; needed for
        ``options.corrections``.

    Raises:
      RuntimeError: neither the hard-limit nor the violation model gave a feasible point.
    """
    config = MICPConfig() if config is None else config
    options = SolverOptions() if options is None else options
    if options.method not in ("auto", "rrf", "scip"):
        raise ValueError(f"method must be 'auto', 'rrf' or 'scip', not {options.method!r}")
    t0 = time.perf_counter()
    deadline = t0 + options.time_limit
    v_shift = None
    messages: list[str] = []
    done = 0
    best: _Kept | None = None

    def attempt_mode(hard: bool, until: float) -> _Attempt:
        return _solve_mode(net, lin, step, config, options, hard, v_min, v_max, until, v_shift)

    def with_violations():
        # the violation-binary model, given at least 5 s even past the deadline
        return attempt_mode(False, max(deadline, time.perf_counter() + 5))

    while True:
        mode = "hard"
        attempt = attempt_mode(True, deadline)
        if attempt.answer is None:
            mode = "violations"
            messages.append(
                "hard voltage limits infeasible: solved with one violation binary "
                f"per monitored bus ({len(np.unique(net.node_bus[net.monitored]))}"
                " buses)"
            )
            attempt = with_violations()
            if attempt.answer is None:
                raise RuntimeError(
                    f"case {net.name!r}: no feasible point even with violation "
                    "binaries (check the voltage range v_physical)"
                )
        elif options.cone_tol < np.inf:
            g, fake = cone_gap(attempt.answer.program, attempt.answer.x)
            if g > options.cone_tol:
                alt = with_violations()
                note = (
                    f"hard-limit relaxation not exact (cone gap {g:.2g}, fake loss {fake:.3g} kW)"
                )
                hard_objective = attempt.answer.objective
                if alt.answer is not None and alt.answer.objective < hard_objective:
                    messages.append(
                        f"{note}: kept the violation model's answer, objective "
                        f"{alt.answer.objective:.6g} < {hard_objective:.6g}"
                    )
                    mode = "violations"
                    attempt = alt
                else:
                    messages.append(f"{note}; the violation model did not cost less")
        answer = attempt.answer
        decision = _decision(net, answer.program, answer.x)
        if exact is None or options.corrections == 0:
            break
        v_exact = exact(decision)
        v_model = answer.program.var("v", answer.x)
        mon = net.monitored
        bad = mon & ((v_exact[:, 0] < (v_min**2)) | (v_exact[:, 1] > (v_max**2)))
        # A re-solve can move the settings so far that the shift no longer holds: keep the
        # answer with the fewest exact violations (then the lowest objective).
        rank = (int(bad.sum()), float(answer.objective))
        if best is None or rank < best.rank:
            best = _Kept(rank, attempt, decision, mode)
        elif done:
            messages.append(f"correction {done} did not help: kept the previous settings")
        if not bad.any() or done >= options.corrections:
            break
        shift = np.stack([v_exact[:, 0] - v_model, v_exact[:, 1] - v_model], axis=1)
        shift[~mon] = 0.0
        v_shift = shift  # the model's own v stays uncorrected: the shift is always fresh
        done += 1
        messages.append(
            f"correction {done}: {int(bad.sum())} model nodes outside the limits in "
            "the exact power flow; re-solved with exact-minus-model voltage shifts"
        )
    if best is not None:
        attempt, decision, mode = best.attempt, best.decision, best.mode
    prog, x = attempt.answer.program, attempt.answer.x
    obj, bound = attempt.answer.objective, attempt.answer.bound
    v = prog.var("v", x)
    gap_rel, fake = cone_gap(prog, x)
    return StepResult(
        decision=decision,
        mode=mode,
        message="; ".join(messages),
        method=attempt.answer.method,
        status=attempt.answer.status,
        objective=float(obj),
        bound=float(bound),
        gap=float(max(obj - bound, 0.0) / max(abs(obj), 1e-12)),
        model_loss_kw=float(prog.loss @ x) * 1000.0,
        model_v=np.sqrt(np.maximum(v, 0.0)),
        cone_gap=gap_rel,
        fake_loss_kw=fake,
        seconds=time.perf_counter() - t0,
        rrf=attempt.rrf_info,
        scip=attempt.scip_info,
        corrections=done,
    )
