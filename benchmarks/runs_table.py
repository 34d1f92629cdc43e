"""One markdown row per evaluated run folder: the learner, its settings, test metrics per seed.

Usage::

    python benchmarks/runs_table.py runs/ieee123-ddpg runs/ieee123-sac ... [--label NAME=DIR]

Each folder is one ``jaxvvo train`` run evaluated by ``jaxvvo evaluate`` (``metrics_test.csv``
and ``eval_test.npz``). A row gives the algorithm with the config overrides the run was trained
with, the pooled VVR (Eq. 22) with each seed's, the mean loss (MW) with each seed's, the
voltage range, each regulator's mean tap over the test sweep (averaged over seeds), and
whether every seed acts on the state (:func:`agents.diagnostics.policy_behaviour`: the discrete
settings change at least once a day on average and no inverter's Q is pinned).

``--compact`` gives the seeds' range (min-max) in place of every seed's value, and the pooled
VVR of the folder's other evaluations where they exist: ``metrics_validation.csv`` (``jaxvvo
evaluate DIR --split validation``, where configurations are compared) and the worst case of
``metrics_test_adversary.csv`` (``jaxvvo evaluate DIR --adversary pgd``) beside the online VVR
of the same attacked steps.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

# the checkout under test, ahead of benchmarks/ (whose agents.py would shadow the package)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.diagnostics import policy_behaviour


def _pooled_vvr(path: Path) -> str:
    if not path.exists():
        return "-"
    metrics = pd.read_csv(path)
    seeds = metrics.iloc[:-1]["vvr_pct"]
    return f"{metrics.iloc[-1]['vvr_pct']:.3f} ({seeds.min():.3f}-{seeds.max():.3f})"


def _worst_vvr(path: Path) -> str:
    if not path.exists():
        return "-"
    metrics = pd.read_csv(path)
    seeds, pooled = metrics.iloc[:-1], metrics.iloc[-1]
    return (
        f"{pooled['vvr_worst_pct']:.2f} ({seeds['vvr_worst_pct'].min():.2f}-"
        f"{seeds['vvr_worst_pct'].max():.2f}; online {pooled['vvr_pct']:.3f})"
    )


def run_row(folder: Path, label: str | None = None, *, compact: bool = False) -> dict:
    """The table row of one evaluated run folder (see the module docstring)."""
    run = json.loads((folder / "run.json").read_text())
    metrics = pd.read_csv(folder / "metrics_test.csv")
    seeds, pooled = metrics.iloc[:-1], metrics.iloc[-1]
    record = np.load(folder / "eval_test.npz")
    acts = []
    for s in range(record["taps"].shape[0]):
        b = policy_behaviour(record["taps"][s], record["caps"][s], record["q"][s])
        acts.append(bool(b["acts_on_state"]))
    overrides = run.get("config_overrides") or {}
    name = label or run["algo"] + "".join(f" {k}={v}" for k, v in sorted(overrides.items()))
    vvr = " / ".join(f"{v:.2f}" for v in seeds["vvr_pct"])
    loss = " / ".join(f"{v:.4f}" for v in seeds["loss_mean_mw"])
    taps = record["taps"].mean(axis=(0, 1))
    if compact:
        return {
            "run": name,
            "seeds": len(seeds),
            "validation VVR % (range)": _pooled_vvr(folder / "metrics_validation.csv"),
            "test VVR % (range)": _pooled_vvr(folder / "metrics_test.csv"),
            "worst-case VVR % (range; online, same steps)": _worst_vvr(
                folder / "metrics_test_adversary.csv"
            ),
            "loss MW (range)": f"{pooled['loss_mean_mw']:.4f} "
            f"({seeds['loss_mean_mw'].min():.4f}-{seeds['loss_mean_mw'].max():.4f})",
            "V min-max (pu)": f"{pooled['v_min_pu']:.3f}-{pooled['v_max_pu']:.3f}",
            "acts on state": f"{sum(acts)}/{len(acts)}",
        }
    return {
        "run": name,
        "VVR % (seeds)": f"{pooled['vvr_pct']:.2f} ({vvr})",
        "loss MW (seeds)": f"{pooled['loss_mean_mw']:.4f} ({loss})",
        "V min-max (pu)": f"{pooled['v_min_pu']:.3f}-{pooled['v_max_pu']:.3f}",
        "mean taps": " ".join(f"{t:.1f}" for t in taps),
        "acts on state": "/".join("yes" if a else "no" for a in acts),
    }


def markdown(rows: list[dict]) -> str:
    """``rows`` as a markdown table."""
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "| " + " | ".join("---" for _ in cols) + " |"]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="*", type=Path, help="evaluated run folders")
    parser.add_argument(
        "--label", action="append", default=[], metavar="NAME=DIR", help="a run with a row name"
    )
    parser.add_argument(
        "--compact", action="store_true", help="seed ranges, and the validation VVR"
    )
    args = parser.parse_args(argv)
    items = [(None, f) for f in args.folders]
    for pair in args.label:
        name, _, folder = pair.rpartition("=")  # the name may hold "=", a folder does not
        items.append((name, Path(folder)))
    missing = [str(f) for _, f in items if not (f / "metrics_test.csv").exists()]
    if missing:
        parser.error(f"not evaluated (no metrics_test.csv): {', '.join(missing)}")
    print(markdown([run_row(f, name, compact=args.compact) for name, f in items]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
