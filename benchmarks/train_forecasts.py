"""Forecast error of the training rows, leave-one-out against rolling origin, beside the test's.

The case series carries, on its training rows, either the leave-one-out forecasts of the EnbPI
models fitted on history and training (``train_forecasts="loo"``) or the online forecasts of the
same models fitted on the history alone (``"rolling"``, made as the test's are). This prints the
mean absolute error of the forecasts by hour of day (UTC) on the training rows under both and
on the test rows (online), with the interval coverage and mean width of each: loads in per unit
of each series' mean (every distinct load series weighs the same), PV in per unit of capacity
(daylight rows only, where the actual or the forecast exceeds 1e-3).

    JAXVVO_FEEDERS=... python benchmarks/train_forecasts.py ieee13 [--loads NAME] [--json]
        [--markdown FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

# the checkout under test, ahead of benchmarks/ (whose conformal.py would shadow the package)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from jaxvvo.data import LOAD_PRESETS, build_case_series


def _errors(y, hat, lo, hi, hours, mask):
    err = np.abs(hat - y)
    by_hour = [float(err[(hours == h) & mask].mean()) for h in range(24)]
    inside = (y >= lo) & (y <= hi)
    return {
        "mae": float(err[mask].mean()),
        "mae_by_hour": by_hour,
        "coverage": float(inside[mask].mean()),
        "width": float((hi - lo)[mask].mean()),
    }


def measure(case: str, loads: str | None = None) -> dict:
    loo = build_case_series(case, loads=loads, train_forecasts="loo", progress=True)
    rolling = build_case_series(case, loads=loads, train_forecasts="rolling", progress=True)
    hours = np.asarray(loo.time).astype("datetime64[h]").astype(np.int64) % 24
    out = {"case": case, "loads": loads, "series": {}}
    for kind, fields in (("load", ("profile", "profile_hat", "profile_lo", "profile_hi")),
                         ("pv", ("pv", "pv_hat", "pv_lo", "pv_hi"))):  # fmt: skip
        res = {}
        for part, cs in (("train_loo", loo), ("train_rolling", rolling), ("test", loo)):
            sl = cs.split_slice("test" if part == "test" else "train")
            y, hat, lo, hi = (np.asarray(getattr(cs, f))[sl] for f in fields)
            h = np.broadcast_to(hours[sl][:, None], y.shape)
            mask = np.ones_like(y, bool) if kind == "load" else (y > 1e-3) | (hat > 1e-3)
            res[part] = _errors(y, hat, lo, hi, h, mask)
        out["series"][kind] = res
    return out


def markdown(rec: dict) -> str:
    lines = []
    for kind, res in rec["series"].items():
        unit = "pu of series mean" if kind == "load" else "pu of capacity, daylight"
        lines.append(f"**{rec['case']}, {kind}** (MAE in {unit})\n")
        lines.append("| hour (UTC) | train, leave-one-out | train, rolling origin | test, online |")
        lines.append("|---|---|---|---|")
        for h in range(24):
            cells = [res[p]["mae_by_hour"][h] for p in ("train_loo", "train_rolling", "test")]
            if all(np.isnan(cells)):
                continue
            lines.append(f"| {h:02d} | " + " | ".join(f"{c:.4f}" for c in cells) + " |")
        lines.append(
            "| all | "
            + " | ".join(f"{res[p]['mae']:.4f}" for p in ("train_loo", "train_rolling", "test"))
            + " |"
        )
        lines.append(
            "| coverage / width | "
            + " | ".join(
                f"{res[p]['coverage']:.3f} / {res[p]['width']:.3f}"
                for p in ("train_loo", "train_rolling", "test")
            )
            + " |"
        )
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("case", nargs="?", default="ieee13")
    p.add_argument("--loads", choices=list(LOAD_PRESETS))
    p.add_argument("--markdown", help="also write the tables to this file")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rec = measure(args.case, args.loads)
    table = markdown(rec)
    print(table)
    if args.markdown:
        Path(args.markdown).write_text(table + "\n")
    if args.json:
        print(json.dumps(rec))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
