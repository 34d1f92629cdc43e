"""Relax-round-fix against SCIP on the same MICP steps, with OpenDSS as the clock's yardstick.

Usage::

    python benchmarks/micp.py ieee13 --steps 6
    python benchmarks/micp.py ieee123 --steps 4 --stride 12 --scip-time-limit 120

For test-split half-hours of the case's profile series (:func:`jaxvvo.micp.half_hour_series`,
planning on the forecasts) it solves the hard-limit MICP twice,
relax-round-fix alone and SCIP warm-started by it, and prints per step: wall seconds of each,
their objectives, SCIP's dual bound, relax-round-fix's distance from that bound, and the time of
one OpenDSS power flow of the same case measured in the same run (so that times on this shared
machine can be read as ratios). The machine is shared: absolute times are noisy.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout under test


def main() -> None:
    from jaxvvo.grid.opendss import OpenDSSCase
    from jaxvvo.micp import SolverOptions, StepInput, from_opendss, linearize, solve_step
    from jaxvvo.micp.series import half_hour_series

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--stride", type=int, default=12)
    ap.add_argument("--rrf-time-limit", type=float, default=60.0)
    ap.add_argument("--scip-time-limit", type=float, default=120.0)
    args = ap.parse_args()

    engine = OpenDSSCase(args.case)
    net = from_opendss(engine)
    lin = linearize(net)
    series = half_hour_series(engine)
    steps = list(range(*series.split.test))[:: args.stride][: args.steps]
    s0 = engine.default_scenario()
    t0 = time.perf_counter()
    for _ in range(20):
        engine.solve(s0)
    dss_s = (time.perf_counter() - t0) / 20
    print(f"{args.case}: {net.n_nodes} model nodes; one OpenDSS solve {dss_s * 1e3:.2f} ms")
    head = (
        "step",
        "rrf_s",
        "scip_s",
        "scip/rrf",
        "rrf_obj",
        "scip_obj",
        "scip_bound",
        "rrf_vs_bound_%",
        "scip_status",
    )
    print("  ".join(f"{h:>14}" for h in head))
    ratios = []
    for t in steps:
        step = StepInput(series.load_kw_hat[t], series.load_kvar_hat[t], series.pv_kw_hat[t])
        rrf = solve_step(
            net,
            lin,
            step,
            options=SolverOptions(method="rrf", time_limit=args.rrf_time_limit, corrections=0),
        )
        scip = solve_step(
            net,
            lin,
            step,
            options=SolverOptions(method="scip", time_limit=args.scip_time_limit, corrections=0),
        )
        bound = scip.scip["bound"] if scip.scip else float("nan")
        vs = 100 * (rrf.objective - bound) / abs(bound)
        ratios.append(scip.seconds / rrf.seconds)
        row = (
            t,
            rrf.seconds,
            scip.seconds,
            scip.seconds / rrf.seconds,
            rrf.objective,
            scip.objective,
            bound,
            vs,
            scip.scip["status"] if scip.scip else "-",
        )
        print("  ".join(f"{v:>14.6g}" if isinstance(v, float) else f"{v!s:>14}" for v in row))
    print(
        f"median SCIP/RRF time ratio {np.median(ratios):.1f}; RRF step / OpenDSS solve "
        f"{rrf.seconds / dss_s:.0f}x (last step)"
    )


if __name__ == "__main__":
    main()
