"""VVO cases: the paper's modified IEEE feeders, as data.

A :class:`VVOCase` is a feeder plus what the Volt-VAR optimiser controls on it: PV units with smart
inverters, regulator groups (one tap per group), switched capacitor units, the tap range and the
voltage limits. Cases are frozen dataclasses with no engine inside; :mod:`jaxvvo.grid.opendss`
compiles them, and the power-flow surrogate is built from that compiled circuit.

The paper's cases (Section IV.A, Table I):

* ``ieee13``: PV units at 634, 680 and 684; the three single-phase regulators ``reg1..reg3`` are
  merged into one ganged unit (the paper: "merged into a single unit that adjusts the tap
  positions"): they are replaced by one three-phase wye-wye regulator ``reg1abc`` with the same
  per-phase rating and impedance (3 x 1666 kVA, 2.4 kV per phase, X 0.01 %, load loss 0.01 %),
  controlled by one RegControl with the feeder's settings (122 V, band 2, PT 20, CT 700 A,
  R 3, X 9) watching phase a, so that the historical controller and the agent move the same
  single tap. At equal taps the ganged case and the feeder give the same voltages (a test
  checks this). The two capacitors are switched as units.
  The paper quotes "100 kVar and 150 kVar" for them, which matches neither published bank
  (Cap1 is 600 kvar three-phase at 675, i.e. 200 kvar per phase; Cap2 is 100 kvar on phase c of
  611). We read the sentence as describing the switching (each bank is one on/off device, Cap1
  switched on all three phases together) and keep the feeder's published ratings, so that the
  case's electrical model stays the validated IEEE feeder. ``capacitor_kvar`` overrides remain
  possible through :attr:`VVOCase.modifications`.
* ``ieee123``: PV units at 32, 41, 50, 57, 71, 83, 88 and 110 (on whatever phases each bus has);
  regulators as in the feeder (reg1 three-phase ganged, reg2a, reg3a, reg3c) and regulator 4
  gang-operated: the three single-phase units reg4a/b/c are replaced by one three-phase wye-wye
  regulator ``reg4`` with the same per-phase rating whose RegControl uses R = 0.6, X = 1.3 (the
  paper's values, which are creg4a's). Five regulator groups, four capacitors.
* ``ieee8500``: 20 PV units on three-phase 12.47 kV primary buses chosen by
  :func:`spread_pv_buses` (documented there); its 12 single-phase regulators (four banks, each
  phase its own controller, as in the feeder) and its 10 capacitors, CAPBank3 (no CapControl,
  "assumed open" in the paper) controllable like the others.

Any other feeder gets a generic case from :func:`case_from_feeder`: every regulator transformer
(those with a RegControl, or with "reg" in the name) is its own group, every capacitor its own
unit, no PV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = [
    "CASES",
    "CapacitorUnit",
    "FeederCounts",
    "PVUnit",
    "RegulatorGroup",
    "TapRange",
    "VVOCase",
    "case_from_feeder",
    "get_case",
    "spread_pv_buses",
]


@dataclass(frozen=True)
class PVUnit:
    """A PV unit behind a smart inverter, modelled in OpenDSS as a constant-PQ ``Generator``.

    Attributes:
      name: element name (``Generator.<name>``).
      bus: bus it connects to.
      nodes: phase nodes it connects to; empty means every phase node of the bus. Power is split
        equally between the phases.
      kw_rated: installed active power (kW).
      kva_rated: inverter apparent-power rating (kVA); ``|q| <= sqrt(kva^2 - p^2)``.
    """

    name: str
    bus: str
    nodes: tuple[int, ...] = ()
    kw_rated: float = 500.0
    kva_rated: float = 550.0

    def q_limit(self, p_kw: float) -> float:
        """Largest |Q| (kvar) the inverter can give at active power ``p_kw`` (Eq. 5)."""
        return math.sqrt(max(self.kva_rated**2 - p_kw**2, 0.0))


@dataclass(frozen=True)
class RegulatorGroup:
    """Regulator transformers that move together: one tap position drives all of them.

    Attributes:
      name: the group's name in actions and reports.
      transformers: OpenDSS ``Transformer`` names sharing the tap.
      winding: the tapped winding (OpenDSS RegControl's default, 2).
    """

    name: str
    transformers: tuple[str, ...]
    winding: int = 2


@dataclass(frozen=True)
class CapacitorUnit:
    """Capacitor banks switched together by one on/off decision."""

    name: str
    capacitors: tuple[str, ...]


@dataclass(frozen=True)
class FeederCounts:
    """A case's counts as the paper's Table I gives them (loads counted by load bus)."""

    loads: int
    regulators: int
    capacitors: int
    inverters: int


@dataclass(frozen=True)
class TapRange:
    """Regulator taps: ``positions`` steps from ``ratio_min`` to ``ratio_max``.

    The default is the paper's 33 positions, 0.9 to 1.1, i.e. ratio ``1 + (tap - 16) * 0.00625``
    for ``tap`` in ``0..32`` (OpenDSS's NumTaps = 32 steps between MinTap and MaxTap).
    """

    positions: int = 33
    ratio_min: float = 0.9
    ratio_max: float = 1.1

    @property
    def step(self) -> float:
        return (self.ratio_max - self.ratio_min) / (self.positions - 1)

    def ratio(self, position):
        """Turns ratio of an integer position (works on scalars and arrays)."""
        return self.ratio_min + position * self.step

    def position(self, ratio) -> int:
        """Nearest integer position of a turns ratio, clipped to the range."""
        k = round((float(ratio) - self.ratio_min) / self.step)
        return int(min(max(k, 0), self.positions - 1))


@dataclass(frozen=True)
class VVOCase:
    """A feeder plus its Volt-VAR controls.

    Attributes:
      name: case name.
      feeder: feeder spec for :func:`jaxvvo.grid.feeders.resolve_feeder` (name or ``.dss`` path).
      pvs: PV units added to the feeder.
      regulators: controllable regulator groups, in action order.
      capacitors: controllable capacitor units, in action order.
      counts: the paper's Table I counts, checked by the tests; ``None`` for generic cases.
      taps: tap range shared by every regulator group.
      v_min, v_max: voltage limits (pu) for violations.
      modifications: DSS commands applied after the feeder compiles (before PV units are added).
      description: one paragraph on how the case departs from the feeder.
    """

    name: str
    feeder: str
    pvs: tuple[PVUnit, ...] = ()
    regulators: tuple[RegulatorGroup, ...] = ()
    capacitors: tuple[CapacitorUnit, ...] = ()
    counts: FeederCounts | None = None
    taps: TapRange = field(default_factory=TapRange)
    v_min: float = 0.95
    v_max: float = 1.05
    modifications: tuple[str, ...] = ()
    description: str = ""

    @property
    def regulator_transformers(self) -> tuple[str, ...]:
        return tuple(t for g in self.regulators for t in g.transformers)

    @property
    def switched_capacitors(self) -> tuple[str, ...]:
        return tuple(c for u in self.capacitors for c in u.capacitors)


def _pv(bus: str) -> PVUnit:
    return PVUnit(name=f"pv_{bus}".lower(), bus=bus)


#: The 13-node feeder's three single-phase regulators merged into one ganged three-phase unit.
_IEEE13_GANG_REG = (
    *(f"Transformer.reg{k}.enabled=no" for k in (1, 2, 3)),
    *(f"RegControl.reg{k}.enabled=no" for k in (1, 2, 3)),
    f"New Transformer.reg1abc phases=3 windings=2 buses=[650 rg60] conns=[wye wye] "
    f"kvs=[{2.4 * math.sqrt(3):.12g} {2.4 * math.sqrt(3):.12g}] kvas=[4998 4998] XHL=0.01 "
    "%LoadLoss=0.01",
    "New RegControl.reg1abc transformer=reg1abc winding=2 vreg=122 band=2 ptratio=20 ctprim=700 "
    "R=3 X=9",
)

IEEE13 = VVOCase(
    name="ieee13",
    feeder="ieee13",
    pvs=tuple(_pv(b) for b in ("634", "680", "684")),
    regulators=(RegulatorGroup("reg1", ("reg1abc",)),),
    capacitors=(CapacitorUnit("cap1", ("cap1",)), CapacitorUnit("cap2", ("cap2",))),
    counts=FeederCounts(loads=9, regulators=1, capacitors=2, inverters=3),
    modifications=_IEEE13_GANG_REG,
    description=(
        "IEEE 13-node feeder with PV at 634, 680, 684; the three single-phase regulators at 650 "
        "merged into one ganged three-phase unit; Cap1 (600 kvar, 675) and Cap2 (100 kvar, "
        "611.3) each one switch."
    ),
)

#: Regulator 4 of the 123-node feeder made gang-operated: one three-phase unit with creg4a's
#: settings (R = 0.6, X = 1.3, as the paper gives) instead of three single-phase units.
_IEEE123_GANG_REG4 = (
    "Transformer.reg4a.enabled=no",
    "Transformer.reg4b.enabled=no",
    "Transformer.reg4c.enabled=no",
    "RegControl.creg4a.enabled=no",
    "RegControl.creg4b.enabled=no",
    "RegControl.creg4c.enabled=no",
    "New Transformer.reg4 phases=3 windings=2 buses=[160 160r] conns=[wye wye] kvs=[4.16 4.16] "
    "kvas=[6000 6000] XHL=.01 %LoadLoss=0.00001 ppm=0.0",
    "New RegControl.creg4 transformer=reg4 winding=2 vreg=124 band=2 ptratio=20 ctprim=300 "
    "R=0.6 X=1.3",
)

IEEE123 = VVOCase(
    name="ieee123",
    feeder="ieee123",
    pvs=tuple(_pv(b) for b in ("32", "41", "50", "57", "71", "83", "88", "110")),
    regulators=(
        RegulatorGroup("reg1", ("reg1a",)),
        RegulatorGroup("reg2", ("reg2a",)),
        RegulatorGroup("reg3a", ("reg3a",)),
        RegulatorGroup("reg3c", ("reg3c",)),
        RegulatorGroup("reg4", ("reg4",)),
    ),
    capacitors=tuple(CapacitorUnit(c, (c,)) for c in ("c83", "c88a", "c90b", "c92c")),
    counts=FeederCounts(loads=85, regulators=5, capacitors=4, inverters=8),
    modifications=_IEEE123_GANG_REG4,
    description=(
        "IEEE 123-node feeder with 8 PV units; regulator 4 gang-operated (one three-phase unit, "
        "R = 0.6, X = 1.3); all four capacitors switched."
    ),
)

#: Output of :func:`spread_pv_buses` on the official 8500-node feeder (checked by a test).
IEEE8500_PV_BUSES: tuple[str, ...] = (
    "m1209790",
    "l2786266",
    "l3160865",
    "m1125914",
    "d5535139-1_int",
    "l3254237",
    "l2990826",
    "m1089198",
    "n1134477",
    "m1047345",
    "d5860423-3_int",
    "m1047528",
    "m1047593",
    "l3216345",
    "l2841633",
    "l2822871",
    "l3207907",
    "196-29518",
    "n1138597",
    "m1026986",
)

_8500_CAPS = (*tuple(f"capbank{k}{p}" for k in (0, 1, 2) for p in "abc"), "capbank3")

IEEE8500 = VVOCase(
    name="ieee8500",
    feeder="ieee8500",
    pvs=tuple(_pv(b) for b in IEEE8500_PV_BUSES),
    regulators=tuple(
        RegulatorGroup(f"{bank}_{p}".lower(), (f"{bank}{sep}{p}".lower(),))
        for bank, sep in (("feeder_reg", ""), ("vreg2", "_"), ("vreg3", "_"), ("vreg4", "_"))
        for p in "abc"
    ),
    capacitors=tuple(CapacitorUnit(c, (c,)) for c in _8500_CAPS),
    counts=FeederCounts(loads=1177, regulators=12, capacitors=10, inverters=20),
    description=(
        "IEEE 8500-node feeder (balanced loads) with 20 PV units spread over its three-phase "
        "primary; 12 single-phase regulators and 10 capacitors, CAPBank3 controllable."
    ),
)

CASES: dict[str, VVOCase] = {c.name: c for c in (IEEE13, IEEE123, IEEE8500)}


def get_case(spec: str) -> VVOCase:
    """A paper case by name (``ieee13``, ``ieee123``, ``ieee8500``), else a generic case for any
    feeder spec :func:`jaxvvo.grid.feeders.resolve_feeder` accepts (see
    :func:`case_from_feeder`)."""
    key = spec.strip().lower()
    if key in CASES:
        return CASES[key]
    if key == "builtin:ieee13":
        return VVOCase(**{**IEEE13.__dict__, "feeder": "builtin:ieee13"})
    return case_from_feeder(spec)


def case_from_feeder(spec: str) -> VVOCase:
    """A generic case for a feeder we know nothing about: no PV units, every regulator its own
    group and every capacitor its own unit. Needs OpenDSS to list the devices."""
    from jaxvvo.grid.feeders import resolve_feeder
    from jaxvvo.grid.opendss import list_devices

    feeder = resolve_feeder(spec)
    regulators, capacitors = list_devices(feeder)
    return VVOCase(
        name=feeder.name,
        feeder=spec,
        regulators=tuple(RegulatorGroup(t, (t,), winding=w) for t, w in regulators),
        capacitors=tuple(CapacitorUnit(c, (c,)) for c in capacitors),
        description=f"generic case of {feeder.label}: its own regulators and capacitors, no PV",
    )


_UNIT_TO_KM = {
    0: 1e-3,
    1: 1.609344,
    2: 0.3048,
    3: 1.0,
    4: 1e-3,
    5: 3.048e-4,
    6: 2.54e-5,
    7: 1e-5,
    8: 1e-6,
}  # OpenDSS length-unit codes (0 "none": treated as metres)

_EXCLUDED_PREFIXES = ("regxfmr", "_hvmv", "hvmv", "sourcebus")


def spread_pv_buses(dss, n: int = 20) -> tuple[str, ...]:
    """Deterministic spread of ``n`` PV buses over a feeder's three-phase primary.

    Candidates are buses with three phase nodes on the primary (line-to-neutral base within 1 %
    of the most common three-phase base), excluding regulator, substation and source buses
    (names starting ``regxfmr``, ``_hvmv``, ``hvmv``, ``sourcebus``). They are ranked by their
    distance from the source along the lines (shortest path over line lengths, transformers and
    other two-terminal elements counted as zero length; ties broken by name) and the ``n``
    buses at rank quantiles ``(i + 1/2) / n`` are taken, so the units sit from the substation
    end to the far end of the primary.

    Args:
      dss: a compiled ``opendssdirect`` context of the bare feeder.
    """
    import heapq
    from collections import Counter

    edges: dict[str, list[tuple[str, float]]] = {}

    def link(a: str, b: str, km: float) -> None:
        edges.setdefault(a, []).append((b, km))
        edges.setdefault(b, []).append((a, km))

    i = dss.Lines.First()
    while i:
        a, b = (x.split(".")[0].lower() for x in (dss.Lines.Bus1(), dss.Lines.Bus2()))
        link(a, b, dss.Lines.Length() * _UNIT_TO_KM.get(dss.Lines.Units(), 1e-3))
        i = dss.Lines.Next()
    for cls in (dss.Transformers, dss.Reactors):
        i = cls.First()
        while i:
            buses = [x.split(".")[0].lower() for x in dss.CktElement.BusNames()]
            for b in buses[1:]:
                link(buses[0], b, 0.0)
            i = cls.Next()
    source = dss.Vsources.First() and dss.CktElement.BusNames()[0].split(".")[0].lower()
    dist = {source: 0.0}
    heap = [(0.0, source)]
    while heap:
        d, bus = heapq.heappop(heap)
        if d > dist[bus]:
            continue
        for nxt, km in edges.get(bus, ()):
            if d + km < dist.get(nxt, float("inf")):
                dist[nxt] = d + km
                heapq.heappush(heap, (d + km, nxt))

    three_phase = {}
    for bus in dss.Circuit.AllBusNames():
        dss.Circuit.SetActiveBus(bus)
        if len([k for k in dss.Bus.Nodes() if k in (1, 2, 3)]) == 3:
            three_phase[bus.lower()] = round(dss.Bus.kVBase(), 3)
    primary = Counter(three_phase.values()).most_common(1)[0][0]
    ranked = sorted(
        (dist[b], b)
        for b, kv in three_phase.items()
        if abs(kv - primary) <= 0.01 * primary
        and b in dist
        and not b.startswith(_EXCLUDED_PREFIXES)
    )
    if len(ranked) < n:
        raise ValueError(f"only {len(ranked)} three-phase primary buses for {n} PV units")
    return tuple(ranked[int((k + 0.5) * len(ranked) / n)][1] for k in range(n))
