"""The data flags of ``train``, ``evaluate`` and ``dataset``: ``--profiles FILE`` (load
series: a plain CSV or a London smart-meter file), ``--pv-profiles FILE`` (PV series; default
SimBench's) and ``--time-column NAME`` (:func:`jaxvvo.data.user_profiles`); and the load
construction of ``train`` and ``dataset``, ``--loads NAME`` and ``--kw-per-customer KW``
(:mod:`jaxvvo.data.construction`), and ``--train-forecasts rolling|loo`` (what the training rows'
forecasts are, :func:`jaxvvo.data.build_series`).

The options travel as a JSON-able dict ``{"profiles", "pv_profiles", "time_column"}`` with
absolute paths (what ``train`` stores in ``run.json`` under ``data``), or ``None`` for the
default SimBench profiles.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from jaxvvo.data import (
    DEFAULT_LOADS,
    LOAD_PRESETS,
    TRAIN_FORECASTS,
    LoadConstruction,
    Profiles,
    load_construction,
    user_profiles,
)

__all__ = [
    "add_data_arguments",
    "add_load_arguments",
    "data_options",
    "load_options",
    "read_data",
    "run_forecasts",
    "run_loads",
]

# run.json files written before the load constructions name only the normalisation
_LEGACY = {"mean": "single-mean", "peak": "single-peak"}


def add_data_arguments(p: argparse.ArgumentParser, *, default: str = "SimBench's") -> None:
    """Add ``--profiles``, ``--pv-profiles`` and ``--time-column`` to a parser."""
    p.add_argument(
        "--profiles",
        metavar="FILE",
        help="load series: a CSV with a timestamp column and one column per load/customer "
        "series (any regular step, brought to 30 min), or a London smart-meter (LCL) file; "
        f"default {default}",
    )
    p.add_argument(
        "--pv-profiles",
        metavar="FILE",
        help="PV series: a CSV with a timestamp column and one column per PV series (per unit "
        "of its maximum); default SimBench's PV by time of year (needs --profiles)",
    )
    p.add_argument(
        "--time-column",
        metavar="NAME",
        help="timestamp column of the CSV files (default: time/timestamp/datetime/date, else "
        "the first column)",
    )


def data_options(args: argparse.Namespace) -> dict | None:
    """The parsed flags as the options dict (paths made absolute), or ``None`` when none is
    given.

    Raises:
      ValueError: ``--pv-profiles`` or ``--time-column`` without ``--profiles``.
    """
    if args.profiles is None:
        if args.pv_profiles is not None or args.time_column is not None:
            raise ValueError("--pv-profiles and --time-column need --profiles")
        return None
    return {
        "profiles": str(Path(args.profiles).absolute()),
        "pv_profiles": None if args.pv_profiles is None else str(Path(args.pv_profiles).absolute()),
        "time_column": args.time_column,
    }


def read_data(options: dict | None) -> Profiles | None:
    """The profiles the options name (:func:`jaxvvo.data.user_profiles`); ``None`` for
    ``None``."""
    if options is None:
        return None
    return user_profiles(
        options["profiles"], options.get("pv_profiles"), time_column=options.get("time_column")
    )


def add_load_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--loads``, ``--kw-per-customer`` and ``--train-forecasts`` to a parser."""
    p.add_argument(
        "--train-forecasts",
        choices=TRAIN_FORECASTS,
        default="rolling",
        help="forecasts on the training rows: rolling (default; online, of models fitted on the "
        "history alone, as the test's) or loo (leave-one-out, of models that saw them)",
    )
    p.add_argument(
        "--loads",
        choices=list(LOAD_PRESETS),
        default=DEFAULT_LOADS,
        help=f"load construction (default {DEFAULT_LOADS}: each load element the mean of its "
        "customers, sized to the feeder's coincident peak; single-mean: one customer per "
        "element at mean 1 times the case's load scale; see docs/data.md)",
    )
    p.add_argument(
        "--kw-per-customer",
        type=float,
        metavar="KW",
        help="diversified peak kW of one customer, which sets the customers per aggregate "
        "element (default 5)",
    )


def load_options(args: argparse.Namespace) -> LoadConstruction:
    """The load construction the flags name."""
    return load_construction(args.loads, kw_per_customer=args.kw_per_customer)


def run_loads(run: dict) -> LoadConstruction:
    """The load construction a ``run.json`` records (its ``loads`` fields, or, in a file from
    before the constructions, its ``load_normalization``: ``single-mean`` or ``single-peak``)."""
    if "loads" in run:
        return load_construction(run["loads"])
    return load_construction(_LEGACY[run.get("load_normalization", "mean")])


def run_forecasts(run: dict) -> str:
    """The training rows' forecasts a ``run.json`` records (``"loo"`` in a file from before the
    option)."""
    return run.get("train_forecasts", "loo")
