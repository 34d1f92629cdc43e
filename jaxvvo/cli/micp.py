"""``jaxvvo micp CASE``: the MICP baseline over a case's test half-hours, judged by OpenDSS.

Prints the shared metrics table (loss mean/std, VVR, voltage min/max/mean, seconds per step)
with the MICP's columns (gap, fallbacks to violation binaries, VVR at the injections it
planned on, model error against the exact power flow at those injections), says where the
half-hours came from, and names every step that needed the violation binaries. ``--out DIR``
writes ``metrics.csv``, ``steps.csv`` and a plot.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from jaxvvo.cli import add_command
from jaxvvo.cli.plots import plot_micp
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.metrics import write_table
from jaxvvo.micp.baseline import BaselineConfig, metrics_row, run_baseline
from jaxvvo.micp.judge import BACKENDS
from jaxvvo.micp.model import MICPConfig
from jaxvvo.micp.series import half_hour_series
from jaxvvo.micp.step import SolverOptions

__all__ = ["register", "require_solvers"]


def require_solvers() -> None:
    """Raise a ValueError naming the missing MICP solvers and the extra that installs them."""
    # found, not imported: jaxvvo.micp.solvers imports them where a step is solved
    missing = [m for m in ("clarabel", "pyscipopt") if importlib.util.find_spec(m) is None]
    if missing:
        raise ValueError(f"jaxvvo micp needs {', '.join(missing)}: pip install 'jaxvvo[micp]'")


def _run(args: argparse.Namespace) -> int:
    require_solvers()
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps must be >= 1, not {args.steps}")
    if args.time_limit <= 0:
        raise ValueError(f"--time-limit must be positive, not {args.time_limit}")
    engine = OpenDSSCase(args.case)
    series = half_hour_series(engine, source=args.series, days=args.days)
    chosen = range(*getattr(series.split, args.split))
    if len(chosen) == 0:
        raise ValueError(f"split {args.split!r} of the series is empty")
    if args.stride < 1:
        raise ValueError(f"--stride must be >= 1, not {args.stride}")
    steps = list(chosen)[:: args.stride]
    steps = steps[: args.steps] if args.steps else steps
    config = BaselineConfig(
        micp=MICPConfig(margin=args.margin),
        options=SolverOptions(
            method=args.method, time_limit=args.time_limit, corrections=args.corrections
        ),
        linearization=args.linearization,
        secondaries=args.secondaries,
        judge=args.judge,
        plan=args.plan,
    )
    records = run_baseline(engine, series, steps, config, progress=not args.json)
    row = metrics_row("MICP", records, engine)
    per_step = [
        dict(
            step=r.index,
            hour=r.time,
            mode=r.result.mode,
            method=r.result.method,
            status=r.result.status,
            seconds=r.result.seconds,
            objective=r.result.objective,
            bound=r.result.bound,
            gap=r.result.gap,
            taps=r.result.decision.taps.tolist(),
            caps=r.result.decision.caps.tolist(),
            q_kvar=np.round(r.result.decision.q_kvar, 3).tolist(),
            exact_loss_kw=r.judgement.loss_kw,
            violations=r.judgement.violations,
            model_loss_kw=r.planned.model_loss_kw,
            planned_exact_loss_kw=r.planned.loss_kw,
            planned_violations=r.planned.violations,
            loss_error_pct=r.planned.loss_error_pct,
            v_error_max=r.planned.v_error_max,
            cone_gap=r.result.cone_gap,
            corrections=r.result.corrections,
            rrf_evaluations=r.result.rrf["evaluations"],
            rrf_rounded=r.result.rrf["rounded"],
            rrf_seconds=r.result.rrf["seconds"],
            relaxation_seconds=r.result.rrf["relaxation_seconds"],
            scip_seconds=r.result.scip["seconds"] if r.result.scip else None,
            scip_bound=r.result.scip["bound"] if r.result.scip else None,
            scip_status=r.result.scip["status"] if r.result.scip else None,
            message=r.result.message,
        )
        for r in records
    ]
    fallbacks = [p["step"] for p in per_step if p["mode"] != "hard"]
    if args.out:
        _write(args.out, engine.case.name, row, per_step, records, engine)
    if args.json:
        print(
            json.dumps(
                {
                    "case": engine.case.name,
                    "source": series.source,
                    "split": args.split,
                    "plan": args.plan,
                    "judge": args.judge,
                    "metrics": row.as_dict(),
                    "steps": per_step,
                    "fallback_steps": fallbacks,
                },
                default=float,
            )
        )
        return 0
    print(
        f"case {engine.case.name}: {len(steps)} half-hours of split {args.split!r} "
        f"({series.source}), planned on the {args.plan} injections, judged by {args.judge}"
    )
    print(write_table([row]))
    if fallbacks:
        print(f"hard voltage limits infeasible at steps {fallbacks}: violation binaries used")
    for p in per_step:
        if p["message"]:
            print(f"  step {p['step']}: {p['message']}")
    return 0


def _write(out, name, row, per_step, records, engine) -> None:
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    write_table([row], folder / "metrics.csv")
    pd.DataFrame(per_step).to_csv(folder / "steps.csv", index=False)
    case = engine.case
    plot_micp(
        folder / f"micp_{name}.png",
        records,
        engine.monitored,
        title=f"MICP baseline, {name}",
        v_min=case.v_min,
        v_max=case.v_max,
    )
    print(f"wrote {folder}/metrics.csv, steps.csv, micp_{name}.png", file=sys.stderr)


def register(sub) -> None:
    p = add_command(sub, "micp")
    p.add_argument("case", help="case or feeder name (ieee13, ieee123, ieee8500) or a .dss path")
    p.add_argument("--steps", type=int, default=None, help="first N half-hours of the split")
    p.add_argument("--stride", type=int, default=1, help="every K-th half-hour of the split")
    p.add_argument(
        "--split",
        choices=("test", "train", "history"),
        default="test",
        help="which half-hours (default: the online-test split)",
    )
    p.add_argument(
        "--time-limit",
        type=float,
        default=60.0,
        help="seconds per step for local search and SCIP (default 60)",
    )
    p.add_argument(
        "--method",
        choices=("auto", "rrf", "scip"),
        default="auto",
        help="relax-round-fix alone, SCIP warm-started by it, or auto (SCIP on small networks)",
    )
    p.add_argument(
        "--linearization",
        choices=("balanced", "calibrated"),
        default="balanced",
        help="LinDist3Flow phase ratios: balanced, or from OpenDSS at the previous step's settings",
    )
    p.add_argument(
        "--corrections",
        type=int,
        default=1,
        help="exact-power-flow voltage corrections per step (0: the model alone)",
    )
    p.add_argument("--margin", type=float, default=0.003, help="pu kept inside the limits")
    p.add_argument(
        "--secondaries",
        choices=("equivalent", "primary"),
        default="equivalent",
        help="split-phase secondaries as single-phase equivalents or lumped",
    )
    p.add_argument(
        "--judge",
        choices=tuple(BACKENDS),
        default="opendss",
        help="exact power flow for the verdict",
    )
    p.add_argument(
        "--series",
        choices=("profiles", "synthetic"),
        default="profiles",
        help="half-hours: the project's profiles (jaxvvo.data) or a synthetic week",
    )
    p.add_argument(
        "--plan",
        choices=("forecast", "actual"),
        default="forecast",
        help="plan on the forecasts (online, default) or on the actual injections (oracle)",
    )
    p.add_argument("--days", type=int, default=10, help="length of the synthetic series")
    p.add_argument("--out", default=None, help="folder for metrics.csv, steps.csv and a plot")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run)
