"""How the EnbPI defaults were chosen: coverage and width of candidate residual windows on
every SimBench 2016 customer profile, the mv_urban aggregate and PV1..PV8.

Split as the scenario builder's: the first week (the longest lag) for features, 2000
half-hours of history, then 70 % fitting / 30 % online test; alpha 0.05, ridge, B = 20,
day-long blocks, online update every step. Load series are normalised to mean 1 (widths in
units of the mean); PV is per unit of capacity and counted in daylight (output > 0). For each
series and candidate: coverage on the test part, mean width, and the worst and best hour of day.

    python benchmarks/conformal_sweep.py [--markdown] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def candidates():
    from conformal.defaults import load_model, pv_model

    def with_window(model, window, n_slots):
        cfg = dataclasses.replace(model.enbpi, window=window, n_slots=n_slots)
        return dataclasses.replace(model, enbpi=cfg)

    load, pv = load_model(), pv_model()
    return {
        "load": {
            "all residuals (MAPIE)": with_window(load, None, 1),
            "one window, 672": with_window(load, 672, 1),
            "12 slots x 60 (default)": load,
        },
        "pv": {
            "all residuals (MAPIE)": with_window(pv, None, 1),
            "one window, 672": with_window(pv, 672, 1),
            "48 slots x 60 (default)": pv,
        },
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--markdown", action="store_true", help="print a markdown table")
    p.add_argument("--json", action="store_true", help="end with one JSON object")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    import jax

    from conformal import by_slot, coverage, mean_width
    from jaxvvo.data import read_simbench, series_intervals
    from jaxvvo.data.simbench import AGRICULTURAL, COMMERCIAL, HOUSEHOLD, PV

    groups = {"load": [*HOUSEHOLD, *COMMERCIAL, *AGRICULTURAL, "mv_urban"], "pv": list(PV)}
    prof = read_simbench(names=[*groups["load"], *groups["pv"]])
    cands = candidates()
    start = max(m.features.max_lag for g in cands.values() for m in g.values())
    n = prof.values.shape[0] - start
    n_fit = start + 2000 + round(0.7 * (n - 2000))
    test = np.arange(prof.values.shape[0]) >= n_fit
    hours = (prof.step_of_week % 48) // 2
    rows = []
    with jax.enable_x64(True):
        for kind, names in groups.items():
            for label, model in cands[kind].items():
                res = series_intervals(
                    prof,
                    names,
                    model,
                    n_fit,
                    seed=args.seed,
                    normalize_mean=kind == "load",
                    cache_dir=False,
                )
                for name in names:
                    y, _, lo, hi = res[name]
                    mask = test & (y > 0) if kind == "pv" else test
                    rep = by_slot(y, lo, hi, hours, 24, mask)
                    rows.append(
                        {
                            "series": name,
                            "kind": kind,
                            "candidate": label,
                            "coverage": coverage(y, lo, hi, mask),
                            "mean_width": mean_width(lo, hi, mask),
                            "worst_hour": float(np.nanmin(rep.coverage)),
                            "best_hour": float(np.nanmax(rep.coverage)),
                        }
                    )
                    r = rows[-1]
                    print(
                        f"{name:9s} {label:26s} coverage {r['coverage']:.3f}  width "
                        f"{r['mean_width']:.3f}  hours {r['worst_hour']:.2f}-"
                        f"{r['best_hour']:.2f}",
                        flush=True,
                    )
    summary = {}
    for kind in groups:
        for label in cands[kind]:
            sel = [r for r in rows if r["kind"] == kind and r["candidate"] == label]
            summary[f"{kind}: {label}"] = {
                "min_coverage": min(r["coverage"] for r in sel),
                "mean_coverage": float(np.mean([r["coverage"] for r in sel])),
                "mean_width": float(np.mean([r["mean_width"] for r in sel])),
                "mean_worst_hour": float(np.mean([r["worst_hour"] for r in sel])),
            }
    print()
    for key, s in summary.items():
        print(
            f"{key:36s} coverage min {s['min_coverage']:.3f} mean {s['mean_coverage']:.3f}"
            f"  mean width {s['mean_width']:.3f}  mean worst hour {s['mean_worst_hour']:.3f}"
        )
    if args.markdown:
        labels = {k: list(v) for k, v in cands.items()}
        for kind, names in groups.items():
            head = " | ".join(labels[kind])
            print(f"\n| {kind} series | {head} |")
            print("| --- |" + " --- |" * len(labels[kind]))
            for name in names:
                cells = []
                for label in labels[kind]:
                    r = next(r for r in rows if r["series"] == name and r["candidate"] == label)
                    cells.append(
                        f"{r['coverage']:.3f} / {r['mean_width']:.3f} / {r['worst_hour']:.2f}"
                    )
                print(f"| {name} | " + " | ".join(cells) + " |")
    if args.json:
        print(json.dumps({"rows": rows, "summary": summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
