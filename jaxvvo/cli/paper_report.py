"""The tables of ``jaxvvo paper``, from a results folder: the JSON summary and ``report.md``.

:func:`collect` reads every finished method's ``steps.csv`` and ``worst.csv``
(:mod:`jaxvvo.cli.paper_methods`) and computes, the same way for every method, on the whole test
sweep and on the MICP's rows (``subset``):

- ``vvr_pct``: Eq. (22) over every seed's steps pooled; ``vvr_pct_seed_std``: the spread of the
  seeds' own VVRs (population standard deviation; 0 for one seed);
- ``loss_mean_mw``, ``loss_std_mw``: mean and standard deviation of the loss over the test
  half-hours (every seed's pooled), as the paper's Tables IV-V; ``loss_mean_mw_seed_std`` the
  spread of the seeds' means;
- ``v_min_pu``, ``v_max_pu``, ``v_mean_pu``: over the monitored phases and steps (Table III);
- ``vvr_worst_pct``: Eq. (22) with every attacked step's count the worst the attack found
  (``None`` where no step of the rows was attacked);
- ``vvr_ci95_pct``: on the subset, a 95 % bootstrap interval of the VVR over its half-hours.

:func:`write_report` writes ``report.md``: Tables III-VI in the paper's layout with its
published numbers beside ours (:data:`PUBLISHED`), the subset's table, the VVR floor, the
figures and a provenance stamp.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = [
    "METRIC_KEYS",
    "PUBLISHED",
    "collect",
    "findings",
    "method_metrics",
    "write_report",
]

#: The keys of every method's entry in the JSON summary (and of its ``subset``).
METRIC_KEYS = (
    "vvr_pct", "vvr_pct_seed_std", "loss_mean_mw", "loss_std_mw", "v_min_pu", "v_max_pu",
    "v_mean_pu", "ms_per_decision", "seeds", "vvr_worst_pct",
)  # fmt: skip

#: The paper's Tables III-VI (and Section IV.E's MICP times, in ms per decision), by case.
PUBLISHED = {
    "ieee13": {
        "micp": {"loss_mean_mw": 3.60e-2, "loss_std_mw": None, "vvr_pct": 0.0,
                 "v_min_pu": 0.9683, "v_max_pu": 1.0283, "v_mean_pu": 1.0016,
                 "ms_per_decision": 3700.0},
        "dqn": {"loss_mean_mw": 3.50e-2, "loss_std_mw": 2.66e-2, "vvr_pct": 2.5,
                "v_min_pu": 0.9329, "v_max_pu": 1.0708, "v_mean_pu": 1.0053,
                "ms_per_decision": 2.23},
        "sac": {"loss_mean_mw": 3.81e-2, "loss_std_mw": 2.85e-2, "vvr_pct": 4.37,
                "v_min_pu": 0.8908, "v_max_pu": 1.0450, "v_mean_pu": 0.9923,
                "ms_per_decision": 3.39},
        "ddpg": {"loss_mean_mw": 3.80e-2, "loss_std_mw": 2.74e-2, "vvr_pct": 2.29,
                 "v_min_pu": 0.9375, "v_max_pu": 1.0621, "v_mean_pu": 1.0068,
                 "ms_per_decision": 2.63},
        "robust_ddpg": {"loss_mean_mw": 4.11e-2, "loss_std_mw": 2.74e-2, "vvr_pct": 0.0,
                        "v_min_pu": 0.9558, "v_max_pu": 1.0484, "v_mean_pu": 1.0082,
                        "ms_per_decision": 2.94},
    },
    "ieee123": {
        "micp": {"loss_mean_mw": 1.46e-1, "loss_std_mw": None, "vvr_pct": 0.0,
                 "ms_per_decision": 52200.0},
        "dqn": {"loss_mean_mw": 1.24e-1, "loss_std_mw": 9.01e-2, "vvr_pct": 10.45,
                "ms_per_decision": 13.61},
        "sac": {"loss_mean_mw": 1.26e-1, "loss_std_mw": 8.86e-2, "vvr_pct": 6.57,
                "ms_per_decision": 15.06},
        "ddpg": {"loss_mean_mw": 1.28e-1, "loss_std_mw": 9.86e-2, "vvr_pct": 7.61,
                 "ms_per_decision": 13.80},
        "robust_ddpg": {"loss_mean_mw": 1.33e-1, "loss_std_mw": 7.53e-2, "vvr_pct": 0.0,
                        "ms_per_decision": 14.34},
    },
    "ieee8500": {
        "micp": {"loss_mean_mw": 4.51e-1, "loss_std_mw": None, "vvr_pct": 0.0,
                 "ms_per_decision": 1.8e6},
        "dqn": {"loss_mean_mw": 2.27e-1, "loss_std_mw": 2.93e-1, "vvr_pct": 8.39,
                "ms_per_decision": 63.66},
        "sac": {"loss_mean_mw": 2.30e-1, "loss_std_mw": 2.97e-1, "vvr_pct": 8.61,
                "ms_per_decision": 68.37},
        "ddpg": {"loss_mean_mw": 3.5e-1, "loss_std_mw": 2.32e-1, "vvr_pct": 6.29,
                 "ms_per_decision": 66.92},
        "robust_ddpg": {"loss_mean_mw": 3.92e-1, "loss_std_mw": 2.12e-1, "vvr_pct": 0.0,
                        "ms_per_decision": 66.02},
    },
}  # fmt: skip

_BOOTSTRAP = 2000


def _vvr(counts: np.ndarray, n_mon: int) -> float:
    return 100.0 * float(np.sum(counts)) / (counts.size * n_mon)


def method_metrics(steps: pd.DataFrame, worst: pd.DataFrame | None, n_mon: int, *,
                   ms_per_decision=None, rows=None, ci: bool = False) -> dict:  # fmt: skip
    """The summary of one method (the module docstring's keys) on ``rows`` (default: all).

    Args:
      steps, worst: the method's ``steps.csv`` and ``worst.csv`` frames.
      n_mon: monitored phases of the case.
      ci: add ``vvr_ci95_pct``, a percentile bootstrap over the half-hours (every seed of a
        half-hour resampled together; seeded, so the report is reproducible).
    """
    if rows is not None:
        steps = steps[steps["row"].isin(rows)]
        worst = None if worst is None else worst[worst["row"].isin(rows)]
    if steps.empty:
        raise ValueError("no steps of the method on the rows asked for")
    by_seed = steps.groupby("seed")
    seed_vvr = by_seed["n_violations"].apply(lambda c: _vvr(c.to_numpy(), n_mon))
    loss = steps["loss_kw"].to_numpy() / 1000.0
    out = {
        "vvr_pct": _vvr(steps["n_violations"].to_numpy(), n_mon),
        "vvr_pct_seed_std": float(np.std(seed_vvr.to_numpy())),
        "loss_mean_mw": float(loss.mean()),
        "loss_std_mw": float(loss.std()),
        "v_min_pu": float(steps["v_min"].min()),
        "v_max_pu": float(steps["v_max"].max()),
        "v_mean_pu": float(steps["v_mean"].mean()),
        "ms_per_decision": ms_per_decision,
        "seeds": int(steps["seed"].nunique()),
        "vvr_worst_pct": None
        if worst is None or worst.empty
        else _vvr(worst["n_worst"].to_numpy(), n_mon),
        "loss_mean_mw_seed_std": float(np.std((by_seed["loss_kw"].mean() / 1000.0).to_numpy())),
        "vvr_pct_seed_range": [float(seed_vvr.min()), float(seed_vvr.max())],
        "steps": int(steps["row"].nunique()),
    }
    if ci:
        per_row = steps.groupby("row")["n_violations"].agg(["sum", "count"])
        counts, n = per_row["sum"].to_numpy(float), per_row["count"].to_numpy(float)
        rng = np.random.default_rng(0)
        pick = rng.integers(0, counts.size, size=(_BOOTSTRAP, counts.size))
        boot = 100.0 * counts[pick].sum(1) / (n[pick].sum(1) * n_mon)
        out["vvr_ci95_pct"] = [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))]
    return out


def collect(out, methods, n_mon: int, *, floor: dict | None = None, case: str) -> dict:
    """The JSON summary of results folder ``out`` (finished ``methods`` only, in order)."""
    out = Path(out)
    result: dict = {"case": case, "methods": {}}
    micp = next((m for m in ("micp", "micp_oracle") if (out / m / "done.json").exists()), None)
    subset = None if micp is None else pd.read_csv(out / micp / "steps.csv")["row"].unique()
    for m in methods:
        folder = out / m
        if not (folder / "done.json").exists():
            continue
        done = json.loads((folder / "done.json").read_text())
        steps = pd.read_csv(folder / "steps.csv")
        worst = pd.read_csv(folder / "worst.csv") if (folder / "worst.csv").exists() else None
        ms = done.get("ms_per_decision")
        entry = method_metrics(steps, worst, n_mon, ms_per_decision=ms)
        entry["seconds"] = done.get("seconds")
        if subset is not None:
            entry["subset"] = method_metrics(steps, worst, n_mon, ms_per_decision=ms,
                                             rows=subset, ci=True)  # fmt: skip
        result["methods"][m] = entry
    result["subset_steps"] = None if subset is None else len(subset)
    result["floor_vvr_pct"] = None if floor is None else floor.get("floor_vvr_pct")
    if floor is not None:
        result["floor"] = floor
    return result


def _f(x, spec: str = ".4f") -> str:
    if x is None:
        return ""
    return format(x, spec)


def _e(x) -> str:
    return "" if x is None else f"{x:.3e}"


def _label(m: str) -> str:
    return {"controllers": "controllers (OpenDSS)", "micp": "MICP (forecasts)",
            "micp_oracle": "MICP (actual values)"}.get(m, m)  # fmt: skip


def _table(header, rows) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _vvr_cell(e: dict) -> str:
    lo, hi = e["vvr_pct_seed_range"]
    spread = f" ({lo:.4f}-{hi:.4f})" if e["seeds"] > 1 else ""
    return f"{e['vvr_pct']:.4f}{spread}"


def findings(methods: dict, *, key: str | None = None) -> list[str]:
    """The report's plain statements, from the numbers: the safest method online and under
    the attack, the one that loses least, and which reach VVR 0 at what loss. ``key``:
    ``"subset"`` for the MICP's half-hours; else the methods that cover the whole sweep."""
    if key is None:
        most = max(e["steps"] for e in methods.values())
        rows = {m: e for m, e in methods.items() if e["steps"] == most}
    else:
        rows = {m: e[key] for m, e in methods.items() if key in e}
    oracle = rows.pop("micp_oracle", None)  # perfect foresight: not an online method
    if not rows:
        return []

    def best(field):
        have = {m: e[field] for m, e in rows.items() if e.get(field) is not None}
        if not have:
            return None, None
        low = min(have.values())
        return [m for m, v in have.items() if v == low], low

    out = []
    safe, vvr = best("vvr_pct")
    out.append(f"Safest online: {', '.join(safe)} (VVR {vvr:.4f} %).")
    worst, wv = best("vvr_worst_pct")
    if worst:
        out.append(f"Safest under the attack: {', '.join(worst)} (worst-case VVR {wv:.4f} %).")
    cheap, loss = best("loss_mean_mw")
    cheap_vvr = ", ".join(f"{rows[m]['vvr_pct']:.4f} %" for m in cheap)
    out.append(f"Least loss: {', '.join(cheap)} ({loss:.4g} MW mean, at VVR {cheap_vvr}).")
    zero = [m for m, e in rows.items() if e["vvr_pct"] == 0.0]
    if zero:
        said = ", ".join(f"{m} ({rows[m]['loss_mean_mw']:.4g} MW)" for m in zero)
        out.append(f"VVR 0 on every half-hour and seed: {said}.")
    else:
        out.append("No method reaches VVR 0.")
    if oracle is not None:
        out.append(f"The MICP planned on the actual values (perfect foresight, not an online "
                   f"method): VVR {oracle['vvr_pct']:.4f} %, loss "
                   f"{oracle['loss_mean_mw']:.4g} MW.")  # fmt: skip
    r = rows.get("robust_ddpg")
    if r is not None:
        out.append(
            f"The paper's robust DDPG (its Tables IV-V: VVR 0): {r['vvr_pct']:.4f} % here, "
            f"seeds {r['vvr_pct_seed_range'][0]:.4f}-{r['vvr_pct_seed_range'][1]:.4f} %."
        )
    return out


def write_report(path, result: dict, *, provenance: dict, figures: list[str]) -> Path:
    """Write the report (``report.md``) at ``path`` from :func:`collect`'s summary; ``figures``
    relative to its folder; returns ``path``."""
    case = result["case"]
    paper = PUBLISHED.get(case, {})
    methods = result["methods"]
    lines = [f"# The paper's experiments on `{case}`", ""]
    lines += [
        f"Generated by `{provenance['command']}` on {provenance['date']} "
        f"(commit {provenance['commit']}, {provenance['machine']}); whole command "
        f"{provenance['wall_minutes']:.1f} min of wall time over {provenance['invocations']} "
        "invocation(s). Every number below is computed by the command from the run folders "
        f"in `{provenance['out']}`.", "",
    ]  # fmt: skip
    lines += [f"Test sweep: {provenance['test_steps']} half-hours; learners: "
              f"{provenance['seeds']} seeds each, {provenance['steps']} training samples, "
              "Table II's hyperparameters for the case. The VVR range in brackets is the seeds' "
              "(lowest to highest).", ""]  # fmt: skip
    lines += ["## Findings", ""]
    lines += [f"- {x}" for x in findings(methods)]
    n_sub = result.get("subset_steps")
    if n_sub is not None and n_sub < provenance["test_steps"]:
        lines += [f"- On the MICP's {n_sub} half-hours: " + " ".join(
            findings(methods, key="subset"))]  # fmt: skip
    lines += ["", "## Table III: voltage magnitude (pu), whole test sweep", ""]
    rows = []
    for m, e in methods.items():
        p = paper.get(m, {})
        rows.append([_label(m), str(e["steps"]), _f(e["v_min_pu"]), _f(e["v_max_pu"]),
                     _f(e["v_mean_pu"]), _f(p.get("v_min_pu")), _f(p.get("v_max_pu")),
                     _f(p.get("v_mean_pu"))])  # fmt: skip
    lines += _table(["method", "half-hours", "min", "max", "mean", "paper: min", "paper: max",
                     "paper: mean"], rows)  # fmt: skip
    lines += ["", "## Tables IV-V: loss and VVR, whole test sweep", ""]
    rows = []
    for m, e in methods.items():
        p = paper.get(m, {})
        rows.append([
            _label(m), str(e["steps"]), _e(e["loss_mean_mw"]), _e(e["loss_std_mw"]),
            _e(e["loss_mean_mw_seed_std"]) if e["seeds"] > 1 else "", _vvr_cell(e),
            _f(e["vvr_worst_pct"], ".4f"), _e(p.get("loss_mean_mw")), _e(p.get("loss_std_mw")),
            _f(p.get("vvr_pct"), ".2f"),
        ])  # fmt: skip
    lines += _table(["method", "half-hours", "loss mean (MW)", "loss std (MW)",
                     "seeds' std of the mean", "VVR %", "worst-case VVR %",
                     "paper: loss mean", "paper: loss std", "paper: VVR %"], rows)  # fmt: skip
    attack = provenance["attack"]
    lines += ["", f"Worst-case VVR: one half-hour in {attack['every']} of the sweep attacked "
              f"inside the EnbPI box (budget {attack['shrink']}), the decisions held: "
              f"{attack['steps']} pgd steps from the better corner and from {attack['restarts']} "
              "random starts, the corners, the forecast and the actual injections "
              "(`jaxvvo evaluate --adversary pgd`); for the MICPs, on the attacked half-hours "
              "they ran on.", ""]  # fmt: skip
    if n_sub is not None and n_sub < provenance["test_steps"]:
        lines += [f"## The MICP's half-hours ({n_sub}, one in {provenance['micp_every']} of "
                  "the sweep)", ""]  # fmt: skip
        rows = []
        for m, e in methods.items():
            s = e.get("subset")
            if s is None:
                continue
            lo, hi = s["vvr_ci95_pct"]
            rows.append([_label(m), _e(s["loss_mean_mw"]), _e(s["loss_std_mw"]),
                         f"{s['vvr_pct']:.4f}", f"{lo:.4f}-{hi:.4f}",
                         _f(s["vvr_worst_pct"], ".4f"), _f(s["v_min_pu"]),
                         _f(s["v_max_pu"])])  # fmt: skip
        lines += _table(
            [
                "method",
                "loss mean (MW)",
                "loss std (MW)",
                "VVR %",
                "VVR 95 % interval",
                "worst-case VVR %",
                "V min",
                "V max",
            ],
            rows,
        )
        lines += ["", "The interval is a percentile bootstrap over the half-hours "
                  "(every seed of a half-hour together, 2000 resamples).", ""]  # fmt: skip
    lines += ["## Table VI: time per decision", ""]
    rows = []
    for m, e in methods.items():
        if e["ms_per_decision"] is None:
            continue
        p = paper.get(m, {}).get("ms_per_decision")
        rows.append([_label(m), f"{e['ms_per_decision']:.3g}", "" if p is None else f"{p:.4g}"])
    lines += _table(["method", "ms per decision", "paper: ms per sample"], rows)
    lines += ["", "Learners: one jitted deterministic actor call (median of 200, compilation "
              "excluded); MICP: the mean wall time of a step (relax-round-fix, both OpenDSS "
              "verdicts excluded). The paper's MICP figures are its Section IV.E seconds per "
              "step.", ""]  # fmt: skip
    floor = result.get("floor")
    if floor:
        lines += ["## The VVR floor", "", f"{floor['description']}: VVR "
                  f"{floor['floor_vvr_pct']:.4f} % over {floor['steps']} half-hours "
                  f"({floor['seconds']:.0f} s): the fewest violations the search found at each "
                  "half-hour, an upper bound on the least VVR any policy can reach there.",
                  ""]  # fmt: skip
    lines += ["## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures]
    lines += ["", "## Run times", ""]
    rows = [[_label(m), f"{e['seconds'] / 60:.1f}" if e.get("seconds") else ""]
            for m, e in methods.items()]  # fmt: skip
    lines += _table(["method", "minutes (its own jobs)"], rows)
    lines += ["", f"Machine: {provenance['machine']}; jobs at once: {provenance['jobs']}.", ""]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path
