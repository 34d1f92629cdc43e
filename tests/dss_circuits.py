"""Writing the tests' own small OpenDSS circuits: a head (circuit, lines, loads), the parts
under test and a 12.47 kV voltage-base tail, into a test's folder; and one network over the
same circuit at several source voltages."""

import jax

import powerflow as pf
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.grid.surrogate import powerflow_network

TAIL = """Set VoltageBases=[12.47]
CalcVoltageBases
"""


def write_circuit(folder, name: str, head: str, *parts: str) -> str:
    """``folder/name.dss`` holding ``head`` (formatted with ``name``), ``parts`` and
    :data:`TAIL`; returns its path."""
    path = folder / f"{name}.dss"
    path.write_text(head.format(name=name) + "".join(parts) + TAIL)
    return str(path)


def source_sweep(folder, name: str, template: str):
    """``(engine, net, solve)``: ``engine(pu)`` compiles ``template`` formatted with the source's
    per-unit voltage ``pu``; ``net`` is the network of ``engine(1.0)`` (the voltage is a numeric
    leaf, so one network and one compile serve every ``pu``); ``solve`` a jitted tight solve."""

    def engine(pu):
        path = folder / f"{name}_{pu}.dss"
        path.write_text(template.format(pu=pu))
        return OpenDSSCase(str(path))

    net = powerflow_network(engine(1.0))
    solve = jax.jit(lambda n, i, c: pf.solve(n, i, c, tol=1e-12, max_iter=300))
    return engine, net, solve
