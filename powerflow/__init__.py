"""powerflow: a jit-compiled three-phase unbalanced power flow that reproduces OpenDSS.

    arrays = powerflow.extract(dss, loads=..., pvs=..., regulators=..., capacitor_units=...)
    net = powerflow.from_arrays(arrays, nodes=..., ...)   # static plan + numeric leaves
    result = powerflow.solve(net, injections, controls)   # one scenario
    batch = jax.vmap(lambda i, c: powerflow.solve(net, i, c))(injs, ctrls)  # fast batch path

The linear network (lines, switches, transformers, regulators, capacitors, the source) is
read from OpenDSS's primitive admittances and solved exactly by a backward/forward sweep over
the radial tree (or dense region matrices on small feeders); loads and generators follow
OpenDSS's models; Anderson mixing accelerates the fixed point; gradients come from implicit
differentiation. The package knows no VVO case: ``jaxvvo.grid.powerflow_network`` reads a
compiled case into a network and ``jaxvvo.grid.powerflow_inputs`` a scenario into the solver's
inputs.
Modules: :mod:`.elements`, :mod:`.extract`, :mod:`.injections`, :mod:`.inverters` (reading OpenDSS);
:mod:`.topology`, :mod:`.plan`, :mod:`.dense`, :mod:`.network` (the network); :mod:`.load_models`
(the load models as a table), :mod:`.loads`,
:mod:`.sources`, :mod:`.sweep`, :mod:`.anderson`, :mod:`.fixed_point`, :mod:`.dense_kernel`,
:mod:`.kernels` (the iteration); :mod:`.implicit`, :mod:`.solver` (the solve);
:mod:`.types` (inputs, outputs, settings).
"""

from powerflow.elements import UnsupportedElementError
from powerflow.extract import FeederArrays, extract
from powerflow.kernels import iteration_map
from powerflow.network import Network, from_arrays
from powerflow.plan import Plan
from powerflow.solver import (
    DEFAULT_TOL,
    PLAIN_FIRST,
    default_controls,
    solve,
    solve_batch,
)
from powerflow.types import Controls, Injections, PowerFlowResult, SolverOptions, default_float

__all__ = [
    "DEFAULT_TOL",
    "PLAIN_FIRST",
    "Controls",
    "FeederArrays",
    "Injections",
    "Network",
    "Plan",
    "PowerFlowResult",
    "SolverOptions",
    "UnsupportedElementError",
    "default_controls",
    "default_float",
    "extract",
    "from_arrays",
    "iteration_map",
    "solve",
    "solve_batch",
]
