"""The MICP baseline: mixed-integer conic Volt-VAR optimisation on a three-phase DistFlow model.

Modules, in the order data flows: :mod:`~jaxvvo.micp.network` (branch model of a compiled
OpenDSS case: :mod:`~jaxvvo.micp.walk` of its circuit into a :mod:`~jaxvvo.micp.tree`, the
:mod:`~jaxvvo.micp.devices` on it), :mod:`~jaxvvo.micp.linearize` (LinDist3Flow coefficients),
:mod:`~jaxvvo.micp.model` (the per-step programme, its :mod:`~jaxvvo.micp.constraints`),
:mod:`~jaxvvo.micp.solvers` (Clarabel, SCIP), :mod:`~jaxvvo.micp.rrf` (relax-round-fix),
:mod:`~jaxvvo.micp.step` (one step with the violation fallback), :mod:`~jaxvvo.micp.judge`
(exact power flow verdict), :mod:`~jaxvvo.micp.series` (the half-hours),
:mod:`~jaxvvo.micp.baseline` (a run), :mod:`~jaxvvo.cli.micp` (``jaxvvo micp``).
"""

from jaxvvo.micp.baseline import BaselineConfig, StepRecord, metrics_row, run_baseline
from jaxvvo.micp.judge import BACKENDS, Exact, Judge, Judgement, judge, make_judge, scenario_of
from jaxvvo.micp.linearize import (
    Linearization,
    Reference,
    balanced_reference,
    linearize,
    reference_from_opendss,
)
from jaxvvo.micp.model import MICPConfig, Program, StepInput, build_program
from jaxvvo.micp.network import BranchNetwork, from_opendss
from jaxvvo.micp.rrf import RRFResult, evaluate_fixed, relax_round_fix
from jaxvvo.micp.series import half_hour_series
from jaxvvo.micp.solvers import Solution, cone_gap, solve_conic, solve_scip
from jaxvvo.micp.step import Decision, SolverOptions, StepResult, solve_step

__all__ = [
    "BACKENDS",
    "BaselineConfig",
    "BranchNetwork",
    "Decision",
    "Exact",
    "Judge",
    "Judgement",
    "Linearization",
    "MICPConfig",
    "Program",
    "RRFResult",
    "Reference",
    "Solution",
    "SolverOptions",
    "StepInput",
    "StepRecord",
    "StepResult",
    "balanced_reference",
    "build_program",
    "cone_gap",
    "evaluate_fixed",
    "from_opendss",
    "half_hour_series",
    "judge",
    "linearize",
    "make_judge",
    "metrics_row",
    "reference_from_opendss",
    "relax_round_fix",
    "run_baseline",
    "scenario_of",
    "solve_conic",
    "solve_scip",
    "solve_step",
]
