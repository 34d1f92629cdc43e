"""OpenDSS reference backend: one VVO case in its own DSS engine context.

:class:`OpenDSSCase` compiles a :class:`~jaxvvo.grid.cases.VVOCase` (feeder, the case's
modifications, its PV units as constant-PQ generators) in a private ``opendssdirect`` context, so
several cases live in one process without touching each other, and solves one :class:`Scenario` at a
time:

* :meth:`OpenDSSCase.solve`: every load's kW/kvar, every PV unit's P and inverter Q, regulator taps
  and capacitor states as given, OpenDSS controls off, ``Tolerance=1e-10`` by default.
* :meth:`OpenDSSCase.solve_controlled`: the same loads and PV, but OpenDSS's own RegControl and
  CapControl logic decides taps and capacitors (control mode STATIC): the utility's historical
  controller. It returns the taps and capacitor states it settled on.

Devices a scenario does not control (regulators outside the case's groups, fixed capacitors) are
put back to their compiled settings before every plain solve, so no state leaks from one scenario
to the next. Non-convergence is reported in the result, never raised from inside the engine.

Units: voltages in volts (complex, line-to-neutral, OpenDSS phasor convention), powers in kW and
kvar, per-unit on each bus's line-to-neutral base. Node order: ``Circuit.AllNodeNames()``, i.e.
``bus.node`` names in OpenDSS's bus order, fixed for a compiled case (:attr:`OpenDSSCase.nodes`).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import weakref
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import opendssdirect
from dss import DSSException

from jaxvvo.grid.cases import VVOCase, get_case
from jaxvvo.grid.feeders import Feeder, resolve_feeder
from jaxvvo.grid.scenario import Scenario

__all__ = [
    "ControlledResult",
    "FeederCompileError",
    "OpenDSSCase",
    "OpenDSSResult",
    "Scenario",
    "list_devices",
    "new_engine",
]


class FeederCompileError(RuntimeError):
    """OpenDSS could not build a circuit from a feeder or a case's commands."""


class OpenDSSResult(NamedTuple):
    """OpenDSS's solution of one scenario.

    Attributes:
      voltages: [N] complex node voltages (V, line-to-neutral), :attr:`OpenDSSCase.nodes` order.
      vpu: [N] voltage magnitudes in per unit of each bus's line-to-neutral base.
      p_loss_kw, q_loss_kvar: total circuit losses.
      source_kw, source_kvar: power delivered by the source into the circuit.
      converged: OpenDSS's convergence flag.
      iterations: power-flow iterations of the (last) solve.
      message: OpenDSS's error text when the solve raised, else ``""``.
    """

    voltages: np.ndarray
    vpu: np.ndarray
    p_loss_kw: float
    q_loss_kvar: float
    source_kw: float
    source_kvar: float
    converged: bool
    iterations: int
    message: str


class ControlledResult(NamedTuple):
    """A solve under OpenDSS's own controllers (control mode STATIC).

    Attributes:
      result: the power-flow solution at the settled controls.
      taps: [R] settled tap position per regulator group (its first transformer's tap).
      transformer_taps: [T] settled position of every transformer of the groups, in
        :attr:`VVOCase.regulator_transformers` order (ganged units may differ under per-phase
        controllers).
      caps: [C] settled state per capacitor unit (1 if every bank of the unit is on).
      control_iterations: OpenDSS control iterations used.
    """

    result: OpenDSSResult
    taps: np.ndarray
    transformer_taps: np.ndarray
    caps: np.ndarray
    control_iterations: int


def new_engine() -> opendssdirect.OpenDSSDirect:
    """A fresh DSS engine context that never changes the process's working directory and
    writes whatever files a feeder asks for (trace files, exports) into a temporary folder of
    its own, removed with the context: feeder folders may be read-only, and two engines
    compiling one feeder must not open the same file."""
    dss = opendssdirect.NewContext()
    dss.Basic.AllowChangeDir(False)
    folder = tempfile.mkdtemp(prefix="jaxvvo-dss-")
    weakref.finalize(dss, shutil.rmtree, folder, ignore_errors=True)
    dss.Basic.DataPath(folder)
    return dss


def _run(dss, command: str, where: str) -> None:
    try:
        dss.Text.Command(command)
    except DSSException as err:
        raise FeederCompileError(f"{where}: OpenDSS rejected {command!r}: {err.args[-1]}") from err


def _compile(dss, feeder: Feeder) -> None:
    for command in feeder.commands():
        _run(dss, command, feeder.label)
    try:
        empty = not dss.Circuit.Name() or dss.Circuit.NumBuses() == 0
    except DSSException:
        empty = True
    if empty:
        raise FeederCompileError(f"{feeder.label}: compiling it defined no circuit (no buses)")


def _iterate(iface):
    """Names of the enabled elements of an opendssdirect class interface, in OpenDSS order."""
    names = []
    i = iface.First()
    while i:
        names.append(iface.Name().lower())
        i = iface.Next()
    return names


def list_devices(feeder: Feeder) -> tuple[list[tuple[str, int]], list[str]]:
    """Regulator transformers (name, tapped winding) and capacitors of a feeder, for generic cases.

    A regulator is a transformer named by an enabled RegControl; without any RegControl, every
    transformer with ``reg`` in its name counts.
    """
    dss = new_engine()
    _compile(dss, feeder)
    regs: list[tuple[str, int]] = []
    i = dss.RegControls.First()
    while i:
        regs.append((dss.RegControls.Transformer().lower(), int(dss.RegControls.Winding())))
        i = dss.RegControls.Next()
    if not regs:
        regs = [(t, 2) for t in _iterate(dss.Transformers) if "reg" in t]
    seen: dict[str, int] = dict(regs)
    return list(seen.items()), _iterate(dss.Capacitors)


@dataclass(frozen=True)
class _Device:
    names: tuple[str, ...]
    initial: tuple


class OpenDSSCase:
    """A VVO case compiled in its own OpenDSS engine.

    Args:
      case: a :class:`VVOCase` or a case/feeder spec for :func:`jaxvvo.grid.cases.get_case`.
      tolerance: OpenDSS convergence tolerance (``max |dV| / Vbase``).
      max_iterations: OpenDSS power-flow iteration limit.
      max_control_iterations: control iteration limit for :meth:`solve_controlled`.

    Raises:
      FeederNotFoundError, FeederCompileError: naming the feeder file or element at fault.
    """

    def __init__(
        self,
        case: VVOCase | str,
        *,
        tolerance: float = 1e-10,
        max_iterations: int = 100,
        max_control_iterations: int = 100,
    ):
        self.case = get_case(case) if isinstance(case, str) else case
        self.feeder = resolve_feeder(self.case.feeder)
        self.tolerance = tolerance
        self.dss = dss = new_engine()
        _compile(dss, self.feeder)
        where = f"case {self.case.name!r}"
        for command in self.case.modifications:
            _run(dss, command, where)
        self._add_pvs(where)
        _run(dss, "Set ControlMode=OFF", where)
        _run(dss, f"Set Tolerance={tolerance:g} MaxIterations={max_iterations:d}", where)
        _run(dss, f"Set MaxControlIter={max_control_iterations:d}", where)
        # A first solve rebuilds the bus list after the modifications (disabled elements can
        # reorder it), so the node order read below is the one every later solve reports.
        self._solve()

        self.loads: tuple[str, ...] = tuple(_iterate(dss.Loads))
        kw, kvar, buses = [], [], []
        for name in self.loads:
            dss.Loads.Name(name)
            kw.append(dss.Loads.kW())
            kvar.append(dss.Loads.kvar())
            buses.append(dss.CktElement.BusNames()[0].split(".")[0].lower())
        self.load_kw0 = np.asarray(kw, dtype=float)
        self.load_kvar0 = np.asarray(kvar, dtype=float)
        self.load_buses: tuple[str, ...] = tuple(buses)
        self.nodes: tuple[str, ...] = tuple(n.lower() for n in dss.Circuit.AllNodeNames())
        dss.Vsources.First()
        source = dss.CktElement.BusNames()[0].split(".")[0].lower()
        #: [N] bool: the phase voltages that count for limits and VVR (every node but the source's).
        self.monitored = np.array([n.split(".")[0] != source for n in self.nodes])

        self._check_devices(where)
        self._fixed_regs = self._snapshot_taps(
            [t for t in self._regcontrol_transformers() if t not in self._group_of]
        )
        self._fixed_caps = self._snapshot_caps(
            [c for c in _iterate(dss.Capacitors) if c not in set(self.case.switched_capacitors)]
        )
        self._initial_taps = np.array(
            [self._tap_position(g.transformers[0], g.winding) for g in self.case.regulators],
            dtype=np.int32,
        )
        self._initial_caps = np.array(
            [self._cap_state(u.capacitors) for u in self.case.capacitors], dtype=np.int32
        )

    # ------------------------------------------------------------------ set-up
    def _add_pvs(self, where: str) -> None:
        dss = self.dss
        for pv in self.case.pvs:
            if dss.Circuit.SetActiveBus(pv.bus) < 0:
                raise FeederCompileError(
                    f"{where}: PV unit {pv.name!r} names bus {pv.bus!r}, "
                    f"which is not in {self.feeder.label}"
                )
            nodes = pv.nodes or tuple(n for n in dss.Bus.Nodes() if n > 0)
            kv_ln = dss.Bus.kVBase()
            if kv_ln <= 0:
                raise FeederCompileError(
                    f"{where}: bus {pv.bus!r} of PV unit {pv.name!r} has no "
                    "voltage base (set VoltageBases in the feeder)"
                )
            kv = kv_ln if len(nodes) == 1 else kv_ln * math.sqrt(3.0)
            # Constant PQ over any plausible voltage: the surrogate treats PV as a pure injection.
            _run(
                dss,
                f"New Generator.{pv.name} bus1={pv.bus}.{'.'.join(map(str, nodes))} "
                f"phases={len(nodes)} conn=wye kV={kv:.10g} kW=0 kvar=0 model=1 "
                f"Vminpu=0.5 Vmaxpu=1.5",
                where,
            )

    def _check_devices(self, where: str) -> None:
        dss = self.dss
        transformers = set(_iterate(dss.Transformers))
        self._group_of: dict[str, int] = {}
        for gi, group in enumerate(self.case.regulators):
            for t in group.transformers:
                if t not in transformers:
                    raise FeederCompileError(
                        f"{where}: regulator group {group.name!r} names "
                        f"Transformer.{t}, which is not an enabled element"
                    )
                self._group_of[t] = gi
        capacitors = set(_iterate(dss.Capacitors))
        for unit in self.case.capacitors:
            for c in unit.capacitors:
                if c not in capacitors:
                    raise FeederCompileError(
                        f"{where}: capacitor unit {unit.name!r} names "
                        f"Capacitor.{c}, which is not an enabled element"
                    )
        self.pvs = tuple(pv.name for pv in self.case.pvs)

    def _regcontrol_transformers(self) -> list[str]:
        dss, out = self.dss, []
        i = dss.RegControls.First()
        while i:
            out.append(dss.RegControls.Transformer().lower())
            i = dss.RegControls.Next()
        return out

    def _snapshot_taps(self, transformers) -> _Device:
        ratios = []
        for t in transformers:
            self.dss.Transformers.Name(t)
            ratios.append(tuple(self._winding_taps()))
        return _Device(tuple(transformers), tuple(ratios))

    def _winding_taps(self) -> list[float]:
        t = self.dss.Transformers
        taps = []
        for w in range(1, t.NumWindings() + 1):
            t.Wdg(w)
            taps.append(t.Tap())
        return taps

    def _snapshot_caps(self, capacitors) -> _Device:
        states = []
        for c in capacitors:
            self.dss.Capacitors.Name(c)
            states.append(tuple(self.dss.Capacitors.States()))
        return _Device(tuple(capacitors), tuple(states))

    def _tap_position(self, transformer: str, winding: int) -> int:
        self.dss.Transformers.Name(transformer)
        self.dss.Transformers.Wdg(winding)
        return self.case.taps.position(self.dss.Transformers.Tap())

    def _cap_state(self, capacitors) -> int:
        on = True
        for c in capacitors:
            self.dss.Capacitors.Name(c)
            on &= all(s == 1 for s in self.dss.Capacitors.States())
        return int(on)

    # ------------------------------------------------------------------ scenarios
    def default_scenario(self) -> Scenario:
        """The feeder's snapshot: published loads, PV off, taps and capacitors as compiled."""
        g = len(self.case.pvs)
        return Scenario(
            load_kw=self.load_kw0.copy(),
            load_kvar=self.load_kvar0.copy(),
            pv_kw=np.zeros(g),
            pv_kvar=np.zeros(g),
            taps=self._initial_taps.copy(),
            caps=self._initial_caps.copy(),
        )

    def _check(self, s: Scenario) -> None:
        sizes = {
            "load_kw": len(self.loads),
            "load_kvar": len(self.loads),
            "pv_kw": len(self.pvs),
            "pv_kvar": len(self.pvs),
            "taps": len(self.case.regulators),
            "caps": len(self.case.capacitors),
        }
        for field_name, size in sizes.items():
            shape = np.shape(getattr(s, field_name))
            if shape != (size,):
                raise ValueError(
                    f"case {self.case.name!r}: scenario field {field_name!r} has "
                    f"shape {shape}, expected ({size},)"
                )
        taps = np.asarray(s.taps)
        if np.any(taps < 0) or np.any(taps >= self.case.taps.positions):
            raise ValueError(
                f"case {self.case.name!r}: tap positions {taps.tolist()} outside "
                f"0..{self.case.taps.positions - 1}"
            )

    def set_injections(self, s: Scenario) -> None:
        """Put the scenario's load and PV powers (kW, kvar) into the circuit (no solve)."""
        loads, gens = self.dss.Loads, self.dss.Generators
        for name, p, q in zip(self.loads, s.load_kw, s.load_kvar, strict=True):
            loads.Name(name)
            loads.kW(float(p))  # the kW setter recomputes kvar from the power factor: kvar after
            loads.kvar(float(q))
        for name, p, q in zip(self.pvs, s.pv_kw, s.pv_kvar, strict=True):
            gens.Name(name)
            gens.kW(float(p))
            gens.kvar(float(q))

    def set_controls(self, taps, caps) -> None:
        """Set the case's regulator groups to tap positions ``taps`` [R] and its capacitor
        units to states ``caps`` [C] (no solve)."""
        tr, cp = self.dss.Transformers, self.dss.Capacitors
        for group, pos in zip(self.case.regulators, taps, strict=True):
            ratio = float(self.case.taps.ratio(int(pos)))
            for t in group.transformers:
                tr.Name(t)
                tr.Wdg(group.winding)
                tr.Tap(ratio)
        for unit, on in zip(self.case.capacitors, caps, strict=True):
            for c in unit.capacitors:
                cp.Name(c)
                cp.States([int(on)] * cp.NumSteps())

    def _set_transformer_taps(self, positions) -> None:
        names = self.case.regulator_transformers
        if np.shape(positions) != (len(names),):
            raise ValueError(
                f"case {self.case.name!r}: transformer_taps has shape "
                f"{np.shape(positions)}, expected ({len(names)},)"
            )
        tr = self.dss.Transformers
        for t, pos in zip(names, positions, strict=True):
            tr.Name(t)
            tr.Wdg(self.case.regulators[self._group_of[t]].winding)
            tr.Tap(float(self.case.taps.ratio(int(pos))))

    def restore_fixed(self) -> None:
        """Put the devices the case does not control back to their compiled settings."""
        tr, cp = self.dss.Transformers, self.dss.Capacitors
        for t, ratios in zip(self._fixed_regs.names, self._fixed_regs.initial, strict=True):
            tr.Name(t)
            for w, r in enumerate(ratios, start=1):
                tr.Wdg(w)
                if tr.Tap() != r:
                    tr.Tap(r)
        for c, states in zip(self._fixed_caps.names, self._fixed_caps.initial, strict=True):
            cp.Name(c)
            if tuple(cp.States()) != states:
                cp.States(list(states))

    def _solve(self) -> tuple[bool, str]:
        try:
            self.dss.Solution.Solve()
        except DSSException as err:
            return False, str(err.args[-1])
        return bool(self.dss.Solution.Converged()), ""

    def _result(self, converged: bool, message: str) -> OpenDSSResult:
        ckt = self.dss.Circuit
        v = np.asarray(ckt.AllBusVolts(), dtype=float)
        loss = ckt.Losses()
        total = ckt.TotalPower()
        return OpenDSSResult(
            voltages=v[0::2] + 1j * v[1::2],
            vpu=np.asarray(ckt.AllBusMagPu(), dtype=float),
            p_loss_kw=loss[0] / 1e3,
            q_loss_kvar=loss[1] / 1e3,
            source_kw=-total[0],
            source_kvar=-total[1],
            converged=converged,
            iterations=int(self.dss.Solution.Iterations()),
            message=message,
        )

    def solve(self, scenario: Scenario) -> OpenDSSResult:
        """Solve one scenario with OpenDSS's controls off."""
        self._check(scenario)
        self.restore_fixed()
        self.set_injections(scenario)
        self.set_controls(scenario.taps, scenario.caps)
        self.dss.Text.Command("Set ControlMode=OFF")
        return self._result(*self._solve())

    def solve_controlled(
        self,
        scenario: Scenario,
        *,
        start: str = "scenario",
        transformer_taps: np.ndarray | None = None,
    ) -> ControlledResult:
        """Solve with OpenDSS's RegControl/CapControl logic (control mode STATIC).

        The controllers are hysteretic (bands, delays), so where they settle depends on where
        they start.

        Args:
          scenario: loads and PV to solve for.
          start: the controllers' starting state: ``"scenario"`` (its taps and caps, e.g. the
            previous half-hour's settings in a time series), ``"neutral"`` (every regulator at
            ratio 1.0, capacitors from the scenario: what a freshly compiled feeder does), or
            ``"current"`` (whatever the engine holds now).
          transformer_taps: [T] per-transformer starting positions overriding the group taps
            (ganged groups under per-phase controllers), :attr:`VVOCase.regulator_transformers`
            order.
        """
        self._check(scenario)
        self.set_injections(scenario)
        if start not in ("scenario", "neutral", "current"):
            raise ValueError(f"start must be 'scenario', 'neutral' or 'current', not {start!r}")
        if start != "current":
            neutral = np.full(len(self.case.regulators), self.case.taps.position(1.0))
            self.set_controls(neutral if start == "neutral" else scenario.taps, scenario.caps)
        if transformer_taps is not None:
            self._set_transformer_taps(transformer_taps)
        self.dss.Text.Command("Set ControlMode=STATIC")
        try:
            converged, message = self._solve()
            result = self._result(converged, message)
            ctrl_iter = int(self.dss.Solution.ControlIterations())
        finally:
            self.dss.Text.Command("Set ControlMode=OFF")
        trans = [
            self._tap_position(t, g.winding) for g in self.case.regulators for t in g.transformers
        ]
        taps = [self._tap_position(g.transformers[0], g.winding) for g in self.case.regulators]
        caps = [self._cap_state(u.capacitors) for u in self.case.capacitors]
        return ControlledResult(
            result=result,
            taps=np.asarray(taps, dtype=np.int32),
            transformer_taps=np.asarray(trans, dtype=np.int32),
            caps=np.asarray(caps, dtype=np.int32),
            control_iterations=ctrl_iter,
        )

    def node_base_kv(self) -> np.ndarray:
        """[N] line-to-neutral base voltage (kV) of every node, :attr:`nodes` order."""
        out, dss = [], self.dss
        for node in self.nodes:
            dss.Circuit.SetActiveBus(node.split(".")[0])
            out.append(dss.Bus.kVBase())
        return np.asarray(out, dtype=float)
