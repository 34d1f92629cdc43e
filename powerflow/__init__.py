"""powerflow: a jit-compiled three-phase unbalanced backward/forward-sweep power flow that
reproduces OpenDSS, batched over scenarios (batch-last kernels) and differentiable."""

from powerflow.extract import FeederArrays, UnsupportedElementError, extract
from powerflow.network import Network, Plan, from_arrays, from_opendss
from powerflow.solver import (
    Controls,
    Injections,
    PowerFlowResult,
    SolverOptions,
    default_controls,
    from_scenario,
    iteration_map,
    solve,
    solve_batch,
)

__all__ = [
    "Controls",
    "FeederArrays",
    "Injections",
    "Network",
    "Plan",
    "PowerFlowResult",
    "SolverOptions",
    "UnsupportedElementError",
    "default_controls",
    "extract",
    "from_arrays",
    "from_opendss",
    "from_scenario",
    "iteration_map",
    "solve",
    "solve_batch",
]
