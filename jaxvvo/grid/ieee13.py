"""The IEEE 13-node test feeder as a table of its published figures, and its OpenDSS commands.

Where the figures come from: W. H. Kersting, "Radial distribution test feeders", IEEE Trans.
Power Systems 6(3):975-985, 1991, in the version updated for the IEEE PES Distribution System
Analysis Subcommittee (approved at the 2000 PES Summer Meeting, presented 2001), and its
"IEEE 13 Node Test Feeder" data sheets: line configurations 601-607
(phase impedance matrices in ohm/mile, shunt susceptance in micro-siemens/mile), line segment
lengths in ft, the substation and in-line transformers (kVA, kV, R %, X %), the regulator settings,
the spot loads (model, connection, kW/kvar per phase), the distributed load on 632-671 and the
shunt capacitors. The tables below hold those numbers in those units.

Where, and why, the model follows the OpenDSS reference script instead (``IEEE13Nodeckt.dss`` of
the OpenDSS distribution, EPRI): :func:`dss_commands` must reproduce that script's OpenDSS
voltages to 1e-8 pu, bus for bus, so that the built-in case and the official file are the same
circuit. Therefore:

* Source: 115 kV, 1.0001 pu, angle 30 deg (so angles agree with the published ones), and a very
  stiff source (MVAsc3 20000, MVAsc1 21000). The published data give only 1.0 pu at node 650.
* Substation transformer: the published 5000 kVA, 115 kV delta / 4.16 kV grounded-wye, R 1 %
  (split equally between the windings), X 8 %, but with R and X divided by 1000, so that 650 sits
  at the source voltage as in the published results.
* Regulator: the published settings (122 V, 2 V band, PT 20, CT 700 A, R 3, X 9, on every phase)
  on three single-phase 1666 kVA, 2.4/2.4 kV transformers with X 0.01 % and load loss 0.01 %
  (bank ``reg1``) between 650 and a new bus ``rg60``; segment 650-632 starts at ``rg60``.
* Overhead configurations 601-605 are given R and X only; their shunt susceptance is left at
  OpenDSS's default line-code capacitance. Cable 607 uses C = B / omega rounded to whole nF/mile
  (236). Cable 606 uses the matrices recomputed by R. Dugan (2016) from the published
  concentric-neutral cable data, because the published 606 shunt capacitance (257 nF/mile) is too
  low by a factor of about 1.5.
* Two-phase segments connect their conductors in the published phasing order (603: C B,
  604: A C); three-phase ones in a b c.
* The distributed load is lumped at node 670, one third along 632-671, at a whole number of feet
  (667 ft, then 1333 ft to 671).
* Nominal line-to-neutral voltages of single-phase wye loads and capacitors are the rounded
  2.4 kV and 0.277 kV; delta elements use 4.16 kV line-to-line.
* The 671-692 switch is a closed three-phase line of 1e-4 ohm.
* Voltage bases 115, 4.16 and 0.48 kV; the commands end with a ``Solve`` under OpenDSS's own
  RegControl logic, as the reference script does.
"""

from __future__ import annotations

import math
from typing import NamedTuple

__all__ = [
    "CAPACITORS",
    "DISTRIBUTED_LOAD",
    "DUGAN_2016_606",
    "LINE_CONFIGS",
    "REGULATOR",
    "SEGMENTS",
    "SOURCE",
    "SPOT_LOADS",
    "SUBSTATION",
    "SWITCH",
    "XFM1",
    "Capacitor",
    "DistributedLoad",
    "LineConfig",
    "Regulator",
    "Segment",
    "Source",
    "SpotLoad",
    "Transformer",
    "dss_commands",
    "total_load",
]

FREQUENCY_HZ = 60.0


class Source(NamedTuple):
    """The substation's supply (reference modelling, see the module docstring)."""

    bus: str
    kv: float
    pu: float
    angle_deg: float
    mvasc3: float
    mvasc1: float


class Transformer(NamedTuple):
    """A two-winding three-phase transformer: kVA, kV per winding, R and X in % (published)."""

    name: str
    bus_high: str
    bus_low: str
    kva: float
    kv_high: float
    conn_high: str  # "D" or "Y" (grounded wye)
    kv_low: float
    conn_low: str
    r_pct: float  # total, both windings
    x_pct: float


class Regulator(NamedTuple):
    """The published regulator settings plus the reference's single-phase transformer data."""

    bus: str  # location (published)
    out_bus: str  # the reference's new bus between regulator and segment
    phases: str
    vreg: float  # voltage level, V on the 120 V base
    band_v: float
    pt_ratio: float
    ct_primary_a: float
    r_setting: float
    x_setting: float
    kva: float  # reference modelling from here on
    kv: float
    x_pct: float
    load_loss_pct: float


class LineConfig(NamedTuple):
    """A line configuration: lower triangles, row by row, over ``phases`` in a b c order."""

    name: str
    phases: str  # conductors in the order the segments connect them
    z: tuple[complex, ...]  # ohm/mile
    b: tuple[float, ...]  # micro-siemens/mile


class Segment(NamedTuple):
    bus_a: str
    bus_b: str
    length_ft: float
    config: str


class SpotLoad(NamedTuple):
    """Per-phase kW/kvar; for delta loads phase 1, 2, 3 mean a-b, b-c, c-a."""

    bus: str
    conn: str  # "Y" or "D"
    model: str  # "PQ", "I" or "Z"
    kw: tuple[float, float, float]
    kvar: tuple[float, float, float]


class DistributedLoad(NamedTuple):
    bus_a: str
    bus_b: str
    conn: str
    model: str
    kw: tuple[float, float, float]
    kvar: tuple[float, float, float]
    node: str  # where it is lumped
    fraction: float  # how far along bus_a -> bus_b


class Capacitor(NamedTuple):
    bus: str
    kvar: tuple[float, float, float]  # per phase a, b, c


SOURCE = Source(
    bus="sourcebus", kv=115.0, pu=1.0001, angle_deg=30.0, mvasc3=20000.0, mvasc1=21000.0
)

SUBSTATION = Transformer(
    name="Sub",
    bus_high="sourcebus",
    bus_low="650",
    kva=5000.0,
    kv_high=115.0,
    conn_high="D",
    kv_low=4.16,
    conn_low="Y",
    r_pct=1.0,
    x_pct=8.0,
)
XFM1 = Transformer(
    name="XFM1",
    bus_high="633",
    bus_low="634",
    kva=500.0,
    kv_high=4.16,
    conn_high="Y",
    kv_low=0.48,
    conn_low="Y",
    r_pct=1.1,
    x_pct=2.0,
)

REGULATOR = Regulator(
    bus="650",
    out_bus="rg60",
    phases="abc",
    vreg=122.0,
    band_v=2.0,
    pt_ratio=20.0,
    ct_primary_a=700.0,
    r_setting=3.0,
    x_setting=9.0,
    kva=1666.0,
    kv=2.4,
    x_pct=0.01,
    load_loss_pct=0.01,
)

LINE_CONFIGS = (
    LineConfig(
        "601",
        "abc",
        (
            0.3465 + 1.0179j,
            0.1560 + 0.5017j,
            0.3375 + 1.0478j,
            0.1580 + 0.4236j,
            0.1535 + 0.3849j,
            0.3414 + 1.0348j,
        ),
        (6.2998, -1.9958, 5.9597, -1.2595, -0.7417, 5.6386),
    ),
    LineConfig(
        "602",
        "abc",
        (
            0.7526 + 1.1814j,
            0.1580 + 0.4236j,
            0.7475 + 1.1983j,
            0.1560 + 0.5017j,
            0.1535 + 0.3849j,
            0.7436 + 1.2112j,
        ),
        (5.6990, -1.0817, 5.1795, -1.6905, -0.6588, 5.4246),
    ),
    LineConfig(
        "603",
        "cb",
        (1.3294 + 1.3471j, 0.2066 + 0.4591j, 1.3238 + 1.3569j),
        (4.7097, -0.8999, 4.6658),
    ),
    LineConfig(
        "604",
        "ac",
        (1.3238 + 1.3569j, 0.2066 + 0.4591j, 1.3294 + 1.3471j),
        (4.6658, -0.8999, 4.7097),
    ),
    LineConfig("605", "c", (1.3292 + 1.3475j,), (4.5193,)),
    LineConfig(
        "606",
        "abc",
        (
            0.7982 + 0.4463j,
            0.3192 + 0.0328j,
            0.7891 + 0.4041j,
            0.2849 - 0.0143j,
            0.3192 + 0.0328j,
            0.7982 + 0.4463j,
        ),
        (96.8897, 0.0, 96.8897, 0.0, 0.0, 96.8897),
    ),
    LineConfig("607", "a", (1.3425 + 0.5124j,), (88.9912,)),
)

#: Configuration 606 recomputed by R. Dugan (2016) from the published CN cable data (250 kcmil
#: AA, 13 strands of #14 Cu, 1/3 neutral): R, X (ohm/mile) and C (nF/mile), lower triangles.
DUGAN_2016_606 = (
    (0.791721, 0.318476, 0.781649, 0.28345, 0.318476, 0.791721),
    (0.438352, 0.0276838, 0.396697, -0.0184204, 0.0276838, 0.438352),
    (383.948, 0.0, 383.948, 0.0, 0.0, 383.948),
)

SEGMENTS = (
    Segment("650", "632", 2000.0, "601"),
    Segment("632", "671", 2000.0, "601"),
    Segment("671", "680", 1000.0, "601"),
    Segment("632", "633", 500.0, "602"),
    Segment("632", "645", 500.0, "603"),
    Segment("645", "646", 300.0, "603"),
    Segment("692", "675", 500.0, "606"),
    Segment("671", "684", 300.0, "604"),
    Segment("684", "611", 300.0, "605"),
    Segment("684", "652", 800.0, "607"),
)
SWITCH = ("671", "692")  # closed

SPOT_LOADS = (
    SpotLoad("671", "D", "PQ", (385.0, 385.0, 385.0), (220.0, 220.0, 220.0)),
    SpotLoad("634", "Y", "PQ", (160.0, 120.0, 120.0), (110.0, 90.0, 90.0)),
    SpotLoad("645", "Y", "PQ", (0.0, 170.0, 0.0), (0.0, 125.0, 0.0)),
    SpotLoad("646", "D", "Z", (0.0, 230.0, 0.0), (0.0, 132.0, 0.0)),
    SpotLoad("692", "D", "I", (0.0, 0.0, 170.0), (0.0, 0.0, 151.0)),
    SpotLoad("675", "Y", "PQ", (485.0, 68.0, 290.0), (190.0, 60.0, 212.0)),
    SpotLoad("611", "Y", "I", (0.0, 0.0, 170.0), (0.0, 0.0, 80.0)),
    SpotLoad("652", "Y", "Z", (128.0, 0.0, 0.0), (86.0, 0.0, 0.0)),
)
DISTRIBUTED_LOAD = DistributedLoad(
    "632", "671", "Y", "PQ", (17.0, 66.0, 117.0), (10.0, 38.0, 68.0), node="670", fraction=1.0 / 3.0
)

CAPACITORS = (
    Capacitor("675", (200.0, 200.0, 200.0)),
    Capacitor("611", (0.0, 0.0, 100.0)),
)

# --------------------------------------------------------------------------- generator

_MODEL = {"PQ": 1, "Z": 2, "I": 5}  # OpenDSS load models
_CONN = {"Y": "wye", "D": "delta"}
_KV_LN = {4.16: 2.4, 0.48: 0.277}  # rounded nominal line-to-neutral kV, as the reference uses
_NODE = {"a": 1, "b": 2, "c": 3}
_DELTA_NODES = ((1, 2), (2, 3), (3, 1))


def total_load() -> tuple[float, float]:
    """Total published load (spot plus distributed), kW and kvar: 3466 kW, 2102 kvar."""
    loads = (*SPOT_LOADS, DISTRIBUTED_LOAD)
    return sum(sum(x.kw) for x in loads), sum(sum(x.kvar) for x in loads)


def _f(x: float) -> str:
    """A number as OpenDSS reads it back exactly (shortest round-trip repr)."""
    x = float(x)
    return str(int(x)) if x.is_integer() and abs(x) < 1e15 else repr(x)


def _tri(values) -> str:
    """A lower-triangle matrix in OpenDSS's ``[a | b c | ...]`` syntax."""
    rows, i, n = [], 0, 1
    while i < len(values):
        rows.append(" ".join(_f(v) for v in values[i : i + n]))
        i, n = i + n, n + 1
    return "[" + " | ".join(rows) + "]"


def _reorder(tri, phases: str) -> tuple:
    """A lower triangle over sorted phases, reordered to the conductor order ``phases``."""
    order = sorted(phases)
    n = len(order)
    full = [[0.0] * n for _ in range(n)]
    k = 0
    for i in range(n):
        for j in range(i + 1):
            full[i][j] = full[j][i] = tri[k]
            k += 1
    idx = [order.index(p) for p in phases]
    return tuple(full[idx[i]][idx[j]] for i in range(n) for j in range(i + 1))


def _linecode(cfg: LineConfig) -> str:
    n = len(cfg.phases)
    head = f"New LineCode.mtx{cfg.name} nphases={n} BaseFreq={_f(FREQUENCY_HZ)}"
    if cfg.name == "606":
        r, x, c = DUGAN_2016_606
        return f"{head} rmatrix={_tri(r)} xmatrix={_tri(x)} cmatrix={_tri(c)} units=mi"
    z = _reorder(cfg.z, cfg.phases)
    text = f"{head} rmatrix={_tri([v.real for v in z])} xmatrix={_tri([v.imag for v in z])}"
    if cfg.name == "607":  # cable: C = B / omega, nF/mile rounded as the reference does
        b = _reorder(cfg.b, cfg.phases)
        c = [round(v / (2.0 * math.pi * FREQUENCY_HZ) * 1e3) for v in b]
        text += f" cmatrix={_tri(c)}"
    return text + " units=mi"


def _transformer(t: Transformer, divide: float = 1.0) -> str:
    conn = {"D": "delta", "Y": "wye"}
    r = _f(t.r_pct / 2.0 / divide)
    return (
        f"New Transformer.{t.name} phases=3 windings=2 XHL={_f(t.x_pct / divide)}"
        f" wdg=1 bus={t.bus_high} conn={conn[t.conn_high]} kV={_f(t.kv_high)}"
        f" kVA={_f(t.kva)} %r={r}"
        f" wdg=2 bus={t.bus_low} conn={conn[t.conn_low]} kV={_f(t.kv_low)}"
        f" kVA={_f(t.kva)} %r={r}"
    )


def _regulators(g: Regulator) -> list[str]:
    out = []
    for k, p in enumerate(g.phases, start=1):
        n = _NODE[p]
        out.append(
            f"New Transformer.Reg{k} phases=1 bank=reg1 XHL={_f(g.x_pct)}"
            f" kVAs=[{_f(g.kva)} {_f(g.kva)}] buses=[{g.bus}.{n} {g.out_bus}.{n}]"
            f" kVs=[{_f(g.kv)} {_f(g.kv)}] %LoadLoss={_f(g.load_loss_pct)}"
        )
        out.append(
            f"New RegControl.Reg{k} transformer=Reg{k} winding=2 vreg={_f(g.vreg)}"
            f" band={_f(g.band_v)} ptratio={_f(g.pt_ratio)}"
            f" CTprim={_f(g.ct_primary_a)} R={_f(g.r_setting)} X={_f(g.x_setting)}"
        )
    return out


def _bus_kv(bus: str) -> float:
    return XFM1.kv_low if bus == XFM1.bus_low else SUBSTATION.kv_low


def _loads(name: str, bus: str, conn: str, model: str, kw, kvar) -> list[str]:
    """One 3-phase element if balanced on all phases, else one element per loaded phase."""
    kv_ll = _bus_kv(bus)
    common = f"conn={_CONN[conn]} model={_MODEL[model]}"
    if len(set(kw)) == 1 and len(set(kvar)) == 1 and kw[0] > 0:
        return [
            f"New Load.{name} bus1={bus}.1.2.3 phases=3 {common} kV={_f(kv_ll)}"
            f" kW={_f(sum(kw))} kvar={_f(sum(kvar))}"
        ]
    loaded = [i for i in range(3) if kw[i] or kvar[i]]
    out = []
    for i in loaded:
        suffix = "abc"[i] if len(loaded) > 1 else ""
        if conn == "D":
            nodes, kv = ".".join(map(str, _DELTA_NODES[i])), kv_ll
        else:
            nodes, kv = str(i + 1), _KV_LN[kv_ll]
        out.append(
            f"New Load.{name}{suffix} bus1={bus}.{nodes} phases=1 {common} kV={_f(kv)}"
            f" kW={_f(kw[i])} kvar={_f(kvar[i])}"
        )
    return out


def _capacitors() -> list[str]:
    out = []
    for k, cap in enumerate(CAPACITORS, start=1):
        kv_ll = _bus_kv(cap.bus)
        loaded = [i for i in range(3) if cap.kvar[i]]
        if len(set(cap.kvar)) == 1:
            out.append(
                f"New Capacitor.Cap{k} bus1={cap.bus} phases=3"
                f" kvar={_f(sum(cap.kvar))} kV={_f(kv_ll)}"
            )
        elif len(loaded) == 1:
            i = loaded[0]
            out.append(
                f"New Capacitor.Cap{k} bus1={cap.bus}.{i + 1} phases=1"
                f" kvar={_f(cap.kvar[i])} kV={_f(_KV_LN[kv_ll])}"
            )
        else:
            raise ValueError(f"capacitor at {cap.bus}: unequal banks on several phases")
    return out


def _lines() -> list[str]:
    configs = {c.name: c for c in LINE_CONFIGS}
    d = DISTRIBUTED_LOAD
    pieces: list[tuple[str, str, float, str]] = []
    for s in SEGMENTS:
        if (s.bus_a, s.bus_b) == (d.bus_a, d.bus_b):
            first = float(round(s.length_ft * d.fraction))  # whole feet, as the reference
            pieces += [
                (s.bus_a, d.node, first, s.config),
                (d.node, s.bus_b, s.length_ft - first, s.config),
            ]
        else:
            pieces.append((s.bus_a, s.bus_b, s.length_ft, s.config))
    out = []
    for a, b, length, code in pieces:
        phases = configs[code].phases
        nodes = ".".join(str(_NODE[p]) for p in phases)
        start = REGULATOR.out_bus if a == REGULATOR.bus else a
        out.append(
            f"New Line.{a}{b} phases={len(phases)} bus1={start}.{nodes} bus2={b}.{nodes}"
            f" LineCode=mtx{code} length={_f(length)} units=ft"
        )
    a, b = SWITCH
    out.append(
        f"New Line.{a}{b} phases=3 bus1={a} bus2={b} switch=yes"
        " r1=0.0001 r0=0.0001 x1=0 x0=0 c1=0 c0=0"
    )
    return out


def dss_commands() -> tuple[str, ...]:
    """OpenDSS commands that build and solve the feeder in a cleared engine (no ``Clear``)."""
    s = SOURCE
    cmds = [
        f"Set DefaultBaseFrequency={_f(FREQUENCY_HZ)}",
        f"New Circuit.ieee13 basekv={_f(s.kv)} pu={_f(s.pu)} phases=3 bus1={s.bus}"
        f" angle={_f(s.angle_deg)} MVAsc3={_f(s.mvasc3)} MVAsc1={_f(s.mvasc1)}",
        _transformer(SUBSTATION, divide=1000.0),  # near-ideal substation, as the reference
        *_regulators(REGULATOR),
        _transformer(XFM1),
        *(_linecode(c) for c in LINE_CONFIGS),
    ]
    for load in SPOT_LOADS:
        cmds += _loads(load.bus, load.bus, load.conn, load.model, load.kw, load.kvar)
    d = DISTRIBUTED_LOAD
    cmds += _loads(d.node, d.node, d.conn, d.model, d.kw, d.kvar)
    cmds += _capacitors()
    cmds += _lines()
    bases = ", ".join(_f(v) for v in (s.kv, SUBSTATION.kv_low, XFM1.kv_low))
    cmds += [f"Set VoltageBases=[{bases}]", "CalcVoltageBases", "Solve"]
    return tuple(cmds)
