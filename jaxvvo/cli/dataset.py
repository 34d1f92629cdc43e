"""``jaxvvo dataset CASE``: the historical dataset (:mod:`jaxvvo.env.history`) as parquet, on
SimBench's profiles or the user's (``--profiles``, ``--pv-profiles``, ``--time-column``), with
the load construction of ``--loads`` and ``--kw-per-customer`` (:mod:`jaxvvo.cli.data_options`)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from jaxvvo.cli import add_command
from jaxvvo.cli.data_options import (
    add_data_arguments,
    add_load_arguments,
    data_options,
    load_options,
    read_data,
)
from jaxvvo.data import build_case_series
from jaxvvo.env import split_rows
from jaxvvo.env.history import (
    MAX_VOLTAGE_COLUMNS,
    baseline_metrics,
    historical_dataset,
    write_dataset,
)
from jaxvvo.grid import OpenDSSCase

__all__ = ["register"]


def _run(args) -> int:
    engine = OpenDSSCase(args.case)
    profiles = read_data(data_options(args))
    data = build_case_series(
        engine,
        profiles,
        loads=load_options(args),
        train_forecasts=args.train_forecasts,
        progress=not args.quiet,
    )
    rows = split_rows(data, args.split)
    out = Path(args.out or f"{engine.case.name}-history.parquet")
    start = time.perf_counter()
    frame = historical_dataset(
        engine, data, rows=rows, voltages=args.voltages, progress=not args.quiet
    )
    write_dataset(frame, out)
    seconds = time.perf_counter() - start
    m = baseline_metrics(frame)
    print(
        f"{engine.case.name}: {len(frame)} half-hours (rows {rows[0]}..{rows[1] - 1}) in "
        f"{seconds:.1f} s -> {out}; {int((~frame['converged']).sum())} not converged; "
        f"loss {m['loss_mw_mean']:.4f} +- {m['loss_mw_std']:.4f} MW, VVR {m['vvr']:.2f} %, "
        f"voltages {m['v_min']:.4f}..{m['v_max']:.4f} pu"
    )
    return 0


def register(sub) -> None:
    p = add_command(sub, "dataset")
    p.add_argument("case", help="case or feeder name (ieee13, ieee123, ieee8500) or a .dss path")
    p.add_argument("--out", help="parquet file to write (default CASE-history.parquet)")
    p.add_argument(
        "--split",
        default="all",
        help="all (default), history, train or test: the rows of the case series to run",
    )
    p.add_argument(
        "--voltages",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="store every node voltage (default: feeders of at most "
        f"jaxvvo.env.history.MAX_VOLTAGE_COLUMNS = {MAX_VOLTAGE_COLUMNS} nodes)",
    )
    add_load_arguments(p)
    add_data_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
