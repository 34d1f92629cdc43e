"""``jaxvvo info CASE``: what a case holds (feeder, counts, devices) as OpenDSS compiles it."""

from __future__ import annotations

import argparse
import json

from jaxvvo.cli import add_command
from jaxvvo.grid.opendss import OpenDSSCase

__all__ = ["case_summary", "register"]


def case_summary(spec: str) -> dict:
    """Counts and device names of a case or feeder, from its compiled OpenDSS circuit."""
    engine = OpenDSSCase(spec)
    case = engine.case
    result = engine.solve(engine.default_scenario())
    return {
        "case": case.name,
        "feeder": engine.feeder.label,
        "buses": int(engine.dss.Circuit.NumBuses()),
        "nodes": len(engine.nodes),
        "loads": len(engine.loads),
        "load_buses": len(set(engine.load_buses)),
        "regulators": [g.name for g in case.regulators],
        "capacitors": [u.name for u in case.capacitors],
        "pv_units": [pv.bus for pv in case.pvs],
        "table_one": None if case.counts is None else case.counts.__dict__,
        "snapshot_load_kw": float(engine.load_kw0.sum()),
        "snapshot_loss_kw": result.p_loss_kw,
        "snapshot_vpu_range": [float(result.vpu.min()), float(result.vpu.max())],
        "converged": result.converged,
    }


def _run(args: argparse.Namespace) -> int:
    summary = case_summary(args.case)
    if args.json:
        print(json.dumps(summary))
        return 0
    for key, value in summary.items():
        print(f"{key:>18}: {value}")
    return 0


def register(sub) -> None:
    p = add_command(sub, "info")
    p.add_argument("case", help="case or feeder name (ieee13, ieee123, ieee8500) or a .dss path")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run)
