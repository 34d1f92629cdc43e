"""powerflow: a jit-compiled three-phase unbalanced power flow that reproduces OpenDSS.

    engine = jaxvvo.opendss.OpenDSSCase("ieee123")        # OpenDSS is the parser
    net = powerflow.from_opendss(engine)                  # static plan + numeric leaves
    inj, ctrl = powerflow.from_scenario(scenario, engine.case)
    result = powerflow.solve(net, inj, ctrl)              # one scenario
    batch = jax.vmap(lambda i, c: powerflow.solve(net, i, c))(injs, ctrls)  # fast batch path

The linear network (lines, switches, transformers, regulators, capacitors, the source) is
read from OpenDSS's primitive admittances and solved exactly by a backward/forward sweep over
the radial tree (or dense region matrices on small feeders); loads and generators follow
OpenDSS's models; Anderson mixing accelerates the fixed point; gradients come from implicit
differentiation. Modules: :mod:`.extract`, :mod:`.injections` (reading OpenDSS),
:mod:`.topology`, :mod:`.plan`, :mod:`.network` (the network), :mod:`.loads`, :mod:`.sweep`,
:mod:`.dense`, :mod:`.anderson`, :mod:`.kernels`, :mod:`.implicit`, :mod:`.solver`.
"""

from powerflow.extract import FeederArrays, UnsupportedElementError, extract
from powerflow.kernels import iteration_map
from powerflow.network import Network, from_arrays, from_opendss
from powerflow.plan import Plan
from powerflow.solver import (
    DENSE_PLAIN_FIRST,
    default_controls,
    from_scenario,
    solve,
    solve_batch,
)
from powerflow.types import Controls, Injections, PowerFlowResult, SolverOptions

__all__ = [
    "DENSE_PLAIN_FIRST",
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
