"""The figures of ``jaxvvo paper``, drawn from a results folder into ``DIR/figures/``.

- ``fig7_pv_interval.png``, ``fig8_total_load_interval.png``: two test days of the first PV
  unit's and of the total load's EnbPI interval (:func:`jaxvvo.cli.plots.plot_interval`);
- ``fig<9|12|13>_training.png``: every learner's training reward and largest voltage
  deviation, mean over seeds with their range (the paper's figure number of the case);
- ``fig10_voltages.png``: every method's lowest and highest voltage per half-hour of the first
  test week;
- ``fig11_actions_<method>.png``: one day of control actions of each robust learner (seed 0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from agents import load_logs
from jaxvvo.cli.paper_methods import BASELINES, PaperPlan
from jaxvvo.cli.plots import (
    plot_actions,
    plot_interval,
    plot_training_methods,
    plot_voltage_extremes,
    two_day_window,
)
from jaxvvo.data import total_load_intervals

__all__ = ["TRAINING_FIGURE", "paper_figures"]

#: The paper's figure number of the training curves, by case (9 for any other case).
TRAINING_FIGURE = {"ieee13": 9, "ieee123": 12, "ieee8500": 13}


def paper_figures(plan: PaperPlan, engine, data, sweep, result: dict, *, folder) -> list[Path]:
    """Draw, into ``folder``, every figure whose data the results folder holds; returns their
    paths."""
    out = Path(plan.out)
    fig = Path(folder)
    case = engine.case
    paths = []
    test = np.zeros(len(np.asarray(data.time)), bool)
    test[sweep] = True
    window = two_day_window(np.asarray(data.time), test)
    time = np.asarray(data.time)[window]
    if len(case.pvs):
        g = 0
        paths.append(plot_interval(
            fig / "fig7_pv_interval.png", time, np.asarray(data.pv_kw)[window, g],
            np.asarray(data.pv_kw_hat)[window, g], np.asarray(data.pv_kw_lo)[window, g],
            np.asarray(data.pv_kw_hi)[window, g], title=f"{case.name} PV unit {case.pvs[g].name}",
            ylabel="P (kW)", alpha=0.05,
        ))  # fmt: skip
    y, c, lo, hi = total_load_intervals(data)
    paths.append(plot_interval(
        fig / "fig8_total_load_interval.png", time, y[window], c[window], lo[window], hi[window],
        title=f"{case.name} total load", ylabel="P (kW)", alpha=0.05,
    ))  # fmt: skip
    methods = list(result["methods"])
    learners = [m for m in methods if m not in BASELINES]
    logs = {m: load_logs(out / m / "train_log.npz") for m in learners
            if (out / m / "train_log.npz").exists()}  # fmt: skip
    if logs:
        number = TRAINING_FIGURE.get(case.name, 9)
        paths.append(plot_training_methods(fig / f"fig{number}_training.png", logs,
                                           title=case.name))  # fmt: skip
    steps = {m: pd.read_csv(out / m / "steps.csv") for m in methods}
    if steps:
        paths.append(plot_voltage_extremes(fig / "fig10_voltages.png", steps, title=case.name,
                                           v_min=case.v_min, v_max=case.v_max))  # fmt: skip
    for m in learners:
        if "robust" not in m or not (out / m / "eval_test.npz").exists():
            continue
        with np.load(out / m / "eval_test.npz") as ev:
            record = {k: ev[k][0] for k in ("taps", "caps", "q", "reward")}
        paths.append(plot_actions(fig / f"fig11_actions_{m}.png", record,
                                  title=f"{case.name}, {m}"))  # fmt: skip
    return paths
