"""``jaxvvo conformal``: EnbPI intervals of a series (coverage, width), or of a case (figures).

Single series, from a CSV file (plain timestamp + columns, or the London smart-meter layout,
detected from the header) or a built-in SimBench profile::

    jaxvvo conformal --csv FILE --column COL [--time-column T] [--alpha 0.05] [--train-frac 0.7]
    jaxvvo conformal --profile H0-A [--plot fig.png] [--json]

fits EnbPI on the first ``train-frac`` of the series, runs the online intervals (window updated
every ``--update-every`` steps) over the rest and prints coverage, mean width (in the data's
unit) and coverage by hour of day. The model adapts to the data's step and length
(:func:`conformal.defaults.model_for`). With ``--json`` the last line is one JSON object with
at least ``coverage``, ``mean_width`` and ``n_test``.

A case: ``jaxvvo conformal --case ieee13 [--figures DIR]`` builds the case's series
(:func:`jaxvvo.data.build_case_series`), prints coverage on the test part for load elements,
PV units (daylight) and the total load, and with ``--figures`` writes the paper's Fig. 7 (a PV
unit over two days), Fig. 8 (total load over two days) and coverage by hour.

EnbPI runs in float64 (inside ``jax.enable_x64``). Bad data exits with status 2 and a message
naming file, column and line; ``--repair`` repairs instead (logged on stderr).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path

import jax
import numpy as np

from conformal import by_slot, coverage, enbpi_series, mean_width
from conformal.defaults import model_for
from jaxvvo.cli import add_command
from jaxvvo.cli.plots import plot_coverage_by_hour, plot_interval, two_day_window
from jaxvvo.data import (
    DEFAULT_GRID,
    build_case_series,
    is_lcl,
    profile_kind,
    read_csv,
    read_lcl,
    read_simbench,
    total_load_intervals,
)

__all__ = ["register"]


def _hours(time: np.ndarray) -> np.ndarray:
    return (time - time.astype("datetime64[D]").astype(time.dtype)) // np.timedelta64(1, "h")


def _clean(x):
    """JSON-safe: NaN/inf -> None, NumPy scalars -> Python."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def _summary(y, lo, hi, mask, hours):
    rep = by_slot(y, lo, hi, hours, 24, mask)
    return {
        "coverage": coverage(y, lo, hi, mask),
        "mean_width": mean_width(lo, hi, mask),
        "n": int(np.sum(mask & np.isfinite(lo) & np.isfinite(hi))),
        "coverage_by_hour": [float(c) for c in rep.coverage],
        "width_by_hour": [float(w) for w in rep.width],
    }


def _print_hours(summary: dict, label: str) -> None:
    cov = summary["coverage_by_hour"]
    cells = [f"{h:02d}:{'  -  ' if math.isnan(c) else f'{c:.3f}'}" for h, c in enumerate(cov)]
    print(f"  {label} coverage by hour (UTC):")
    for k in range(0, 24, 8):
        print("    " + "  ".join(cells[k : k + 8]))


def _load_series(args):
    """(Profiles with one column, kind, per-unit upper limit or None)."""
    if args.profile:
        prof = read_simbench(args.grid, names=[args.profile])
        kind = profile_kind(args.profile)
        kind = "pv" if kind == "pv" else "load"
        return prof, kind, (1.0 if kind == "pv" else None)
    if is_lcl(args.csv):
        households = [args.column] if args.column else None
        prof = read_lcl(
            args.csv, households=households, tz=args.tz, repair=args.repair, max_gap=args.max_gap
        )
        if prof.values.shape[1] != 1:
            raise ValueError(
                f"{args.csv}: {prof.values.shape[1]} households; pick one with --column LCLid "
                f"(e.g. {prof.names[0]})"
            )
        return prof, "load", None
    if not args.column:
        raise ValueError("--csv needs --column (the series to forecast)")
    kind = args.kind
    if kind is None:
        low = args.column.lower()
        kind = "pv" if ("pv" in low or "solar" in low) else "load"
    check = {"load": "load", "pv": "pv", "other": "other"}[kind]
    prof = read_csv(
        args.csv,
        time_column=args.time_column,
        columns=[args.column],
        kinds=check,
        tz=args.tz,
        repair=args.repair,
        max_gap=args.max_gap,
        step=args.resample,
    )
    return prof, kind, None


def _run_series(args) -> dict:
    prof, kind, upper = _load_series(args)
    y = prof.values[:, 0]
    n = y.shape[0]
    if not 0.0 < args.train_frac < 1.0:
        raise ValueError(f"--train-frac must lie in (0, 1), got {args.train_frac}")
    n_fit = round(args.train_frac * n)
    spd = max(1, round(np.timedelta64(1, "D") / prof.step))
    model = model_for(
        kind,
        steps_per_day=spd,
        n_fit=n_fit,
        alpha=args.alpha,
        n_models=args.models,
        update_every=args.update_every,
        window=args.window,
        n_slots=args.slots,
        lags=args.lags,
    )
    if upper is not None:
        model = type(model)(
            features=model.features, enbpi=model.enbpi, regressor=model.regressor, clip=(0.0, upper)
        )
    with jax.enable_x64(True):
        res = enbpi_series(y, prof.step_of_week, n_fit, jax.random.key(args.seed), model)
    c, lo, hi = res.center[:, 0], res.lower[:, 0], res.upper[:, 0]
    test = res.phase == 2
    hours = _hours(prof.time)
    out = {
        "series": prof.names[0],
        "source": prof.source,
        "kind": kind,
        "alpha": args.alpha,
        "n": n,
        "n_fit": n_fit,
        "step_minutes": prof.step / np.timedelta64(1, "m"),
        "model": model.key,
        "repairs": list(prof.repairs),
    }
    summ = _summary(y, lo, hi, test, hours)
    out.update(
        coverage=summ["coverage"],
        mean_width=summ["mean_width"],
        n_test=int(test.sum()),
        coverage_by_hour=summ["coverage_by_hour"],
        width_by_hour=summ["width_by_hour"],
    )
    out["mae"] = float(np.mean(np.abs(y - c)[test]))
    if kind == "pv":
        day = test & (y > 1e-9 * max(np.max(np.abs(y)), 1e-300))
        d = _summary(y, lo, hi, day, hours)
        out.update(
            coverage_daylight=d["coverage"],
            mean_width_daylight=d["mean_width"],
            n_test_daylight=d["n"],
            coverage_by_hour_daylight=d["coverage_by_hour"],
        )
    if args.plot:
        sl = two_day_window(prof.time, test, days=args.plot_days, start=args.plot_start)
        plot_interval(
            args.plot,
            prof.time[sl],
            y[sl],
            c[sl],
            lo[sl],
            hi[sl],
            title=f"{prof.names[0]}: EnbPI over {args.plot_days} days",
            ylabel=prof.names[0],
            alpha=args.alpha,
        )
        out["plot"] = str(args.plot)

    print(
        f"series {prof.names[0]} ({kind}) from {prof.source}: {n} samples of "
        f"{out['step_minutes']:g} min, {prof.time[0]} to {prof.time[-1]} (UTC)"
    )
    for r in prof.repairs:
        print(f"  repaired: {r}")
    print(f"  fit on the first {n_fit} samples, online intervals over {out['n_test']}")
    print(
        f"  coverage {out['coverage']:.4f} (target {1 - args.alpha:.3f}), mean width "
        f"{out['mean_width']:.4g}, MAE {out['mae']:.4g}"
    )
    if kind == "pv":
        print(
            f"  daylight: coverage {out['coverage_daylight']:.4f} over "
            f"{out['n_test_daylight']} steps, mean width {out['mean_width_daylight']:.4g}"
        )
    _print_hours(summ, "all steps")
    if args.plot:
        print(f"  plot: {args.plot}")
    return out


def _run_case(args) -> dict:
    profiles = read_simbench(args.grid)
    cache = False if args.no_cache else args.cache_dir
    with jax.enable_x64(True):
        cs = build_case_series(args.case, profiles, seed=args.seed, cache_dir=cache, progress=True)
        y_tot, c_tot, lo_tot, hi_tot = total_load_intervals(cs, seed=args.seed)
    te = np.zeros(cs.n_steps, bool)
    te[cs.split_slice("test")] = True
    hours = _hours(cs.time)
    mask2 = np.broadcast_to(te[:, None], cs.load_kw.shape)
    hours2 = np.broadcast_to(hours[:, None], cs.load_kw.shape)
    loads = _summary(cs.load_kw, cs.load_kw_lo, cs.load_kw_hi, mask2, hours2)
    pv_day = (cs.pv_kw > 0) & te[:, None]
    pv = _summary(
        cs.pv_kw, cs.pv_kw_lo, cs.pv_kw_hi, pv_day, np.broadcast_to(hours[:, None], cs.pv_kw.shape)
    )
    total = _summary(y_tot, lo_tot, hi_tot, te, hours)
    out = {
        "case": args.case,
        "split": cs.split._asdict(),
        "loads": loads,
        "pv_daylight": pv,
        "total_load": total,
        "coverage": total["coverage"],
        "mean_width": total["mean_width"],
        "n_test": int(te.sum()),
    }
    print(
        f"case {args.case}: {len(cs.load_names)} loads on {len(cs.profile_names)} series, "
        f"{len(cs.pv_names)} PV units; split {cs.split}"
    )
    for label, s in (("load elements", loads), ("PV units (daylight)", pv), ("total load", total)):
        print(
            f"  {label:20s} coverage {s['coverage']:.4f}, mean width {s['mean_width']:.4g} kW"
            f" over {s['n']} points"
        )
    _print_hours(total, "total load")
    if args.figures:
        folder = Path(args.figures)
        g = 0
        pv_t = cs.pv_kw[:, g]
        sl = two_day_window(cs.time, te, days=args.plot_days, start=args.plot_start)
        f7 = plot_interval(
            folder / "fig7_pv_interval.png",
            cs.time[sl],
            pv_t[sl],
            cs.pv_kw_hat[sl, g],
            cs.pv_kw_lo[sl, g],
            cs.pv_kw_hi[sl, g],
            title=f"{args.case} PV unit {cs.pv_names[g]}",
            ylabel="P (kW)",
            alpha=args.alpha,
        )
        f8 = plot_interval(
            folder / "fig8_total_load_interval.png",
            cs.time[sl],
            y_tot[sl],
            c_tot[sl],
            lo_tot[sl],
            hi_tot[sl],
            title=f"{args.case} total load",
            ylabel="P (kW)",
            alpha=args.alpha,
        )
        reports = {
            "total load": by_slot(y_tot, lo_tot, hi_tot, hours, 24, te),
            "load elements": by_slot(cs.load_kw, cs.load_kw_lo, cs.load_kw_hi, hours2, 24, mask2),
            "PV (daylight)": by_slot(
                cs.pv_kw,
                cs.pv_kw_lo,
                cs.pv_kw_hi,
                np.broadcast_to(hours[:, None], cs.pv_kw.shape),
                24,
                pv_day,
            ),
        }
        fh = plot_coverage_by_hour(folder / "coverage_by_hour.png", reports, alpha=args.alpha)
        out["figures"] = [str(f7), str(f8), str(fh)]
        print("  figures: " + ", ".join(out["figures"]))
    return out


def _run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s", stream=sys.stderr)
    if args.case:
        if args.alpha != 0.05:
            raise ValueError("--case uses the default models at alpha 0.05")
        out = _run_case(args)
    else:
        if not 0.0 < args.alpha < 1.0:
            raise ValueError(f"--alpha must lie in (0, 1), got {args.alpha}")
        out = _run_series(args)
    if args.json:
        print(json.dumps(_clean(out)))
    return 0


def register(sub) -> None:
    p = add_command(
        sub,
        "conformal",
        description=__doc__.split("\n\n")[0],
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--csv", metavar="FILE", help="CSV file: timestamp + series, or LCL layout")
    src.add_argument(
        "--profile",
        metavar="NAME",
        help="built-in SimBench 2016 profile (H0-A, G4-A, L0-A, PV3, mv_urban ...)",
    )
    src.add_argument(
        "--case",
        metavar="CASE",
        help="a case (ieee13, ieee123, ieee8500): coverage of its series, figures",
    )
    p.add_argument("--column", help="series column of --csv (an LCLid for LCL files)")
    p.add_argument("--time-column", help="timestamp column of --csv (default: guessed)")
    p.add_argument("--alpha", type=float, default=0.05, help="miscoverage (default 0.05)")
    p.add_argument(
        "--train-frac",
        type=float,
        default=0.7,
        help="fraction fitted on; the rest is the online test (default 0.7)",
    )
    p.add_argument(
        "--kind",
        choices=("load", "pv", "other"),
        default=None,
        help="series kind for --csv: load and pv must be >= 0 and are clipped at "
        "0; pv gets one residual window per time-of-day step and daylight coverage; "
        "other has no sign (default: pv if the column name has 'pv' or 'solar', "
        "else load)",
    )
    p.add_argument("--tz", help="time zone of naive timestamps (default: UTC)")
    p.add_argument(
        "--repair",
        action="store_true",
        help="repair bad data (gaps, NaN, duplicates, negative loads), logged",
    )
    p.add_argument("--max-gap", type=int, default=4, help="longest gap --repair fills (steps)")
    p.add_argument("--resample", metavar="STEP", help="average --csv into STEP (e.g. 30min)")
    p.add_argument("--window", type=int, help="residual window length (per slot)")
    p.add_argument("--slots", type=int, help="residual windows per day (1: one window)")
    p.add_argument("--lags", type=int, help="lagged values as features")
    p.add_argument("--models", type=int, default=20, help="bootstrap models B (default 20)")
    p.add_argument("--update-every", type=int, default=1, help="online update period s")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed")
    p.add_argument("--grid", default=DEFAULT_GRID, help="SimBench grid of the built-in data")
    p.add_argument("--plot", metavar="PNG", help="save the series and its interval over days")
    p.add_argument("--plot-days", type=int, default=2, help="days plotted (default 2)")
    p.add_argument(
        "--plot-start",
        metavar="DATE",
        help="first plotted day (default: the first midnight of the test part)",
    )
    p.add_argument(
        "--figures",
        metavar="DIR",
        help="with --case: write Fig. 7, Fig. 8 and coverage by hour as PNG into DIR",
    )
    p.add_argument("--cache-dir", help="EnbPI cache (default $JAXVVO_CACHE or ~/.cache/jaxvvo)")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    p.add_argument("--json", action="store_true", help="end with one JSON object")
    p.set_defaults(func=_run)
