"""The operating point each load construction gives a feeder: losses, voltages, transformer
loadings, VVR with no control, under the feeder's own controllers, and the grid-search floor.

For every construction named (:data:`jaxvvo.data.LOAD_PRESETS`) the case series is built as
training and evaluation build it (:func:`jaxvvo.data.build_case_series`), and OpenDSS solves
the test split's half-hours twice:

* **no control**: every regulator at ratio 1.0, capacitors as compiled, inverters at unity
  power factor (OpenDSS controls off); after each solve every transformer's terminal-1 kVA is
  read against its rating (regulator units apart), so the loading columns are the maximum over
  the half-hours;
* **controllers**: the feeder's RegControl/CapControl logic, each half-hour from the previous
  one's settings (:func:`jaxvvo.env.history.historical_dataset`), each day from ratio 1.0.

``--day-stride K`` keeps every K-th day of the split (default 1; the 8500-node feeder's
controllers take about a tenth of a second per half-hour). Where the action grid is at most
``--max-grid`` actions (the 13-node case: 1188), the grid-search floor
(:func:`jaxvvo.env.floor_counts`, as ``benchmarks/vvr_floor.py``) runs on the same half-hours.

    JAXVVO_FEEDERS=... python benchmarks/load_constructions.py ieee13 ieee123 \
        [--loads single-mean aggregate ...] [--day-stride K] [--json] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

# the checkout under test, ahead of benchmarks/ (whose conformal.py would shadow the package)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from jaxvvo.data import LOAD_PRESETS, build_case_series, case_loads
from jaxvvo.env import floor_counts, grid_size, split_rows
from jaxvvo.env.history import baseline_metrics, historical_dataset
from jaxvvo.grid.opendss import OpenDSSCase, Scenario
from jaxvvo.metrics import violation_counts, vvr_from_counts

DEFAULT_LOADS = ("single-mean", "single-peak", "aggregate", "aggregate-simbench")


def _days(data, split: str, stride: int) -> list[tuple[int, int]]:
    """Whole days (row ranges) of the split, every ``stride``-th."""
    a, b = split_rows(data, split)
    t = np.asarray(data.time)[a:b]
    day = t.astype("datetime64[D]")
    starts = np.flatnonzero(np.r_[True, day[1:] != day[:-1]])
    ends = np.r_[starts[1:], b - a]
    return [(a + int(s), a + int(e)) for s, e in zip(starts, ends, strict=True)][::stride]


def _transformer_loading(engine, skip: set[str]) -> dict[str, float]:
    """Terminal-1 kVA over rated kVA of every transformer not in ``skip``."""
    dss, out = engine.dss, {}
    i = dss.Transformers.First()
    while i > 0:
        name = dss.Transformers.Name().lower()
        if name not in skip:
            kva = dss.Transformers.kVA()
            n = dss.CktElement.NumConductors()
            p = np.asarray(dss.CktElement.Powers(), float)[: 2 * n]
            s = abs(complex(p[0::2].sum(), p[1::2].sum()))
            out[name] = s / kva if kva > 0 else 0.0
        i = dss.Transformers.Next()
    return out


def no_control(engine, data, days) -> dict:
    case = engine.case
    load_kw, load_kvar, pv_kw = (np.asarray(x, float) for x in (data.load_kw, data.load_kvar,
                                                                  data.pv_kw))  # fmt: skip
    neutral = np.full(len(case.regulators), case.taps.position(1.0), np.int32)
    caps = engine.default_scenario().caps
    zeros = np.zeros(len(engine.pvs))
    skip = {t.lower() for t in case.regulator_transformers}
    rows = [t for a, b in days for t in range(a, b)]
    loss, vmin, vmax, counts, ok = [], [], [], [], []
    worst: dict[str, float] = {}
    mon = np.asarray(engine.monitored, bool)
    for t in tqdm(rows, desc=f"{case.name} no control", mininterval=2.0):
        r = engine.solve(Scenario(load_kw[t], load_kvar[t], pv_kw[t], zeros, neutral, caps))
        v = np.asarray(r.vpu)[mon]
        ok.append(r.converged)
        loss.append(r.p_loss_kw / 1000.0)
        vmin.append(v.min())
        vmax.append(v.max())
        counts.append(int(violation_counts(v, np.ones_like(v, bool), v_min=case.v_min,
                                           v_max=case.v_max)))  # fmt: skip
        for k, x in _transformer_loading(engine, skip).items():
            worst[k] = max(worst.get(k, 0.0), x)
    top = max(worst, key=worst.get) if worst else ""
    return {
        "half_hours": len(rows),
        "not_converged": int(len(ok) - np.sum(ok)),
        "loss_mw_mean": float(np.mean(loss)),
        "v_min": float(np.min(vmin)),
        "v_max": float(np.max(vmax)),
        "vvr_pct": vvr_from_counts(np.asarray(counts), int(mon.sum())),
        "max_loading_pct": 100.0 * worst.get(top, 0.0),
        "max_loading_transformer": top,
        "transformers_over_100": int(sum(x > 1.0 for x in worst.values())),
        "transformers": len(worst),
    }


def controllers(engine, data, days) -> dict:
    import pandas as pd

    bar = tqdm(days, desc=f"{engine.case.name} controllers", mininterval=2.0)
    frames = [historical_dataset(engine, data, rows=d, voltages=False, progress=False) for d in bar]
    frame = pd.concat(frames, ignore_index=True)
    frame.attrs = frames[0].attrs
    m = baseline_metrics(frame)
    return {
        "not_converged": int((~frame["converged"]).sum()),
        "loss_mw_mean": m["loss_mw_mean"],
        "v_min": m["v_min"],
        "v_max": m["v_max"],
        "vvr_pct": m["vvr"],
    }


def grid_floor(engine, data, days, max_grid: int) -> float | None:
    if grid_size(engine.case) > max_grid:
        return None
    rows = [t for a, b in days for t in range(a, b)]
    best = floor_counts(engine, data, rows, search="grid", max_grid=max_grid).counts
    return vvr_from_counts(best, int(np.asarray(engine.monitored).sum()))


def study(case: str, loads_names, *, split: str, day_stride: int, max_grid: int) -> list[dict]:
    engine = OpenDSSCase(case)
    out = []
    for name in loads_names:
        t0 = time.perf_counter()
        data = build_case_series(engine, loads=name, progress=True)
        days = _days(data, split, day_stride)
        total = np.asarray(data.load_kw).sum(axis=1)
        rows = np.concatenate([np.arange(a, b) for a, b in days])
        rec = {
            "case": engine.case.name,
            "loads": name,
            "construction": case_loads(engine.case.name, name).as_dict(),
            "snapshot_mw": float(np.sum(engine.load_kw0) / 1000.0),
            "load_mw_mean": float(total[rows].mean() / 1000.0),
            "load_mw_max": float(total[rows].max() / 1000.0),
            "no_control": no_control(engine, data, days),
            "controllers": controllers(engine, data, days),
            "floor_vvr_pct": grid_floor(engine, data, days, max_grid),
            "seconds": None,
        }
        rec["seconds"] = round(time.perf_counter() - t0, 1)
        out.append(rec)
        print(json.dumps(rec), file=sys.stderr)
    return out


def markdown(records) -> str:
    head = (
        "| case | loads | load mean / max (MW) | loss (MW) none / ctrl | V min-max none (pu) | "
        "V min-max ctrl (pu) | VVR none / ctrl / floor (%) | max transformer loading | "
        "transformers > 100 % |\n|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in records:
        n, c = r["no_control"], r["controllers"]
        floor = "-" if r["floor_vvr_pct"] is None else f"{r['floor_vvr_pct']:.3f}"
        lines.append(
            f"| {r['case']} | {r['loads']} | {r['load_mw_mean']:.2f} / {r['load_mw_max']:.2f} | "
            f"{n['loss_mw_mean']:.4f} / {c['loss_mw_mean']:.4f} | "
            f"{n['v_min']:.3f}-{n['v_max']:.3f} | {c['v_min']:.3f}-{c['v_max']:.3f} | "
            f"{n['vvr_pct']:.2f} / {c['vvr_pct']:.2f} / {floor} | "
            f"{n['max_loading_pct']:.0f} % ({n['max_loading_transformer']}) | "
            f"{n['transformers_over_100']} of {n['transformers']} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("cases", nargs="+")
    p.add_argument("--loads", nargs="+", default=list(DEFAULT_LOADS), choices=list(LOAD_PRESETS))
    p.add_argument("--split", default="test")
    p.add_argument("--day-stride", type=int, default=1)
    p.add_argument("--max-grid", type=int, default=5000)
    p.add_argument("--markdown", help="also write the table to this file")
    p.add_argument("--json", action="store_true", help="end with one JSON line of the records")
    args = p.parse_args(argv)
    records = []
    for case in args.cases:
        records += study(
            case, args.loads, split=args.split, day_stride=args.day_stride, max_grid=args.max_grid
        )
    table = markdown(records)
    print(table)
    if args.markdown:
        Path(args.markdown).write_text(table + "\n")
    if args.json:
        print(json.dumps(records))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
