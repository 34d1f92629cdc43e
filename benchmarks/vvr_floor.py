"""How low can the VVR of a split go? A searched floor and the case's own controllers.

For every test half-hour (or every N-th, ``--rows N``) :func:`jaxvvo.env.floor_counts` solves the
JAX power flow (float32, vmapped) at many settings of the taps, capacitors and inverter Q and
keeps the fewest violated monitored phases. ``--search grid`` tries every setting of
:func:`jaxvvo.env.action_grid` (every tap position, every capacitor combination, inverter Q
fractions in {-1, 0, 1}, the first inverter on its own and the others together: 33^R 2^C 9
settings, 1188 on the 13-bus case); ``--search coordinate`` is a coordinate search per half-hour
(each device in turn over all its values, the others held), from the neutral tap with capacitors
on and Q 0, or from the controllers' settings (``--start history``); ``auto`` (the default)
takes the grid where it has at most ``--max-grid`` settings. Summed over the rows, the counts
give an upper bound on the smallest VVR (Eq. 22) any policy can reach on that data; the
historical controllers (OpenDSS RegControl/CapControl, :mod:`jaxvvo.env.history`, run over the
whole split) give the utility's own, on the same rows.

    JAXVVO_FEEDERS=... python benchmarks/vvr_floor.py ieee13 [--split test] [--json]
        [--loads NAME] [--search auto|grid|coordinate] [--rows N] [--start neutral|history]
        [--passes K] [--max-grid A] [--one-device]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

# the checkout under test, ahead of benchmarks/ (whose conformal.py would shadow the package)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from jaxvvo.data import DEFAULT_LOADS, LOAD_PRESETS, build_case_series
from jaxvvo.env import FLOOR_SEARCHES, floor_counts, grid_size, split_rows
from jaxvvo.env.history import baseline_metrics, historical_dataset
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.metrics import vvr_from_counts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("case", nargs="?", default="ieee13")
    p.add_argument("--split", default="test")
    p.add_argument("--json", action="store_true")
    p.add_argument("--loads", choices=list(LOAD_PRESETS), help="load construction (default "
                   "the data's default)")  # fmt: skip
    p.add_argument("--search", choices=FLOOR_SEARCHES, default="auto")
    p.add_argument("--rows", type=int, default=1, metavar="N", help="every N-th row of the split")
    p.add_argument("--start", choices=("neutral", "history"), default="neutral",
                   help="the coordinate search's start: ratio 1.0, capacitors on, Q 0, or the "
                   "controllers' settled settings (Q 0)")  # fmt: skip
    p.add_argument("--passes", type=int, default=3)
    p.add_argument("--one-device", action="store_true", help="coordinate moves of one device "
                   "at a time (taps without the inverters' joint Q)")  # fmt: skip
    p.add_argument("--max-grid", type=int, default=4096)
    args = p.parse_args(argv)
    if args.rows < 1:
        p.error(f"--rows must be >= 1, not {args.rows}")

    engine = OpenDSSCase(args.case)
    case = engine.case
    data = build_case_series(engine, loads=args.loads)
    a, b = split_rows(data, args.split)
    mon = np.asarray(engine.monitored, bool)
    t0 = time.perf_counter()
    frame = historical_dataset(engine, data, rows=(a, b), progress=False)
    t_hist = time.perf_counter() - t0
    pick = np.arange(0, b - a, args.rows)
    hist = baseline_metrics(frame.iloc[pick])
    rows = a + pick

    start = None
    if args.start == "history":
        taps = frame[[f"tap.{g.name}" for g in case.regulators]].to_numpy()[pick]
        caps = frame[[f"cap.{u.name}" for u in case.capacitors]].to_numpy()[pick]
        start = (taps, caps)
    t0 = time.perf_counter()
    found = floor_counts(
        engine, data, rows, search=args.search, max_grid=args.max_grid, passes=args.passes,
        start=start, joint_q=not args.one_device,
    )  # fmt: skip
    t_floor = time.perf_counter() - t0
    best = found.counts
    out = {
        "case": case.name,
        "split": args.split,
        "loads": args.loads or DEFAULT_LOADS,
        "half_hours": len(rows),
        "every_nth_row": args.rows,
        "search": found.search,
        "search_description": found.description,
        "grid_actions": grid_size(case),
        "actions_per_half_hour": round(found.actions, 1),
        "floor_vvr_pct": vvr_from_counts(best, int(mon.sum())),
        "floor_steps_with_violation": int((best > 0).sum()),
        "historical_vvr_pct": float(hist["vvr"]),
        "historical_loss_mw_mean": float(hist["loss_mw_mean"]),
        "historical_v_min": float(hist["v_min"]),
        "historical_v_max": float(hist["v_max"]),
        "seconds": {"historical": round(t_hist, 1), found.search: round(t_floor, 1)},
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
