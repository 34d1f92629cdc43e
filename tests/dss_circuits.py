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


#: The IEEE 13-node feeder's regulator bank as an open-delta pair: two line-to-line units
#: (phases 1-2 and 3-2) with the feeder's per-unit data and RegControls, and a jumper on the
#: common phase 2.
OPEN_DELTA_13 = (
    "New Transformer.Reg1 phases=1 XHL=0.01 kVAs=[1666 1666] buses=[650.1.2 rg60.1.2]"
    " kVs=[4.16 4.16] %LoadLoss=0.01",
    "New RegControl.Reg1 transformer=Reg1 winding=2 vreg=122 band=2 ptratio=34.64",
    "New Transformer.Reg2 phases=1 XHL=0.01 kVAs=[1666 1666] buses=[650.3.2 rg60.3.2]"
    " kVs=[4.16 4.16] %LoadLoss=0.01",
    "New RegControl.Reg2 transformer=Reg2 winding=2 vreg=122 band=2 ptratio=34.64",
    "New Line.jumper phases=1 bus1=650.2 bus2=rg60.2 switch=yes r1=0.0001 r0=0.0001 x1=0 x0=0"
    " c1=0 c0=0",
)


def ieee13_open_delta(folder) -> str:
    """``folder/ieee13_open_delta.dss``: the built-in IEEE 13-node commands with the regulator
    bank replaced by :data:`OPEN_DELTA_13`; returns its path."""
    from jaxvvo.grid.ieee13 import dss_commands

    cmds = [c for c in dss_commands() if not c.startswith(("New Transformer.Reg", "New RegC"))]
    at = next(k for k, c in enumerate(cmds) if c.startswith("New Transformer"))
    cmds[at + 1 : at + 1] = OPEN_DELTA_13
    path = folder / "ieee13_open_delta.dss"
    path.write_text("Clear\n" + "\n".join(cmds) + "\n")
    return str(path)
