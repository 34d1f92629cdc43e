"""The MICP baseline over a series of half-hours: decide on forecasts, judge on actuals.

:func:`run_baseline` walks the chosen steps of a :class:`~jaxvvo.data.CaseSeries`:
each step's MICP is built from the forecast loads and PV (``plan="forecast"``, the default:
the online setting) or from the actual ones (``plan="actual"``: an oracle with perfect
forecasts, the MICP alone), linearised at balanced angles or calibrated at the previous step's
settings in OpenDSS, solved by :func:`solve_step`, and its decision judged twice by an exact
power flow (:mod:`jaxvvo.micp.judge`): with the actual injections (the verdict: loss, VVR) and
with the injections it planned on (the model's own error, free of forecast error; the same
judgement when planning on the actuals). :func:`metrics_row` turns the records into the shared
metrics table row (:mod:`jaxvvo.metrics`) plus the MICP's own columns (gap, fallbacks, model
error, VVR at the planned injections).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from jaxvvo.metrics import MetricsRow, summarize, vvr
from jaxvvo.micp.judge import (
    Judge,
    Judgement,
    exact_squared_voltages,
    judge,
    make_judge,
    scenario_of,
)
from jaxvvo.micp.linearize import linearize, reference_from_opendss
from jaxvvo.micp.model import MICPConfig, StepInput
from jaxvvo.micp.network import from_opendss
from jaxvvo.micp.step import Decision, SolverOptions, StepResult, solve_step

__all__ = ["BaselineConfig", "StepRecord", "metrics_row", "run_baseline"]


@dataclass(frozen=True)
class BaselineConfig:
    """Everything that shapes a baseline run.

    Attributes:
      micp: costs, margin and guards of the model.
      options: solver choice, time limit per step, corrections.
      linearization: ``"balanced"`` (LinDist3Flow) or ``"calibrated"`` (phase ratios from
        OpenDSS at the previous step's settings and this step's forecast).
      coupling: ``"effective"`` or ``"self"`` impedance in loss and quadratic terms.
      secondaries: split-phase secondaries as ``"equivalent"`` nodes or lumped on the ``"primary"``.
      judge: exact power flow for the verdict (a backend of :data:`jaxvvo.micp.judge.BACKENDS`).
      plan: plan on the ``"forecast"`` injections (online) or the ``"actual"`` ones (oracle).
    """

    micp: MICPConfig = field(default_factory=MICPConfig)
    options: SolverOptions = field(default_factory=SolverOptions)
    linearization: str = "balanced"
    coupling: str = "effective"
    secondaries: str = "equivalent"
    judge: str = "opendss"
    plan: str = "forecast"


class StepRecord(NamedTuple):
    """One step: its index and time (h), the MICP's answer, the exact verdict at the actual
    injections (``judgement``) and at the injections the MICP planned on (``planned``)."""

    index: int
    time: float
    result: StepResult
    judgement: Judgement
    planned: Judgement


def run_baseline(
    engine,
    series,
    steps: Iterable[int],
    config: BaselineConfig | None = None,
    *,
    judge_by: Judge | None = None,
    progress: bool = False,
) -> list[StepRecord]:
    """Run the baseline on ``steps`` (indices into ``series``); see the module docstring.

    Args:
      judge_by: the exact power flow of the verdicts, made once by the caller
        (:func:`~jaxvvo.micp.judge.make_judge` of ``engine``, backend ``config.judge``); made
        here when None.
      progress: show a progress bar.

    Raises:
      ValueError: a bad setting, or ``judge_by`` of another backend than ``config.judge``.
      RuntimeError: the exact power flow did not converge at a decision.
    """
    config = BaselineConfig() if config is None else config
    if config.linearization not in ("balanced", "calibrated"):
        raise ValueError(
            f"linearization must be 'balanced' or 'calibrated', not {config.linearization!r}"
        )
    if config.plan not in ("forecast", "actual"):
        raise ValueError(f"plan must be 'forecast' or 'actual', not {config.plan!r}")
    if judge_by is not None and judge_by.backend != config.judge:
        raise ValueError(
            f"judge_by is the {judge_by.backend!r} judge, the config asks for {config.judge!r}"
        )
    case = engine.case
    net = from_opendss(engine, secondaries=config.secondaries)
    lin = linearize(net, coupling=config.coupling)
    by = make_judge(engine, config.judge) if judge_by is None else judge_by
    default = engine.default_scenario()
    prev = Decision(default.taps, default.caps, np.zeros(len(case.pvs)))
    steps = list(steps)
    # the series' arrays are computed from its factorised store on every access: take the
    # steps' rows once (one [T, L] product each), not the whole array at every step
    rows = np.asarray(steps, dtype=np.int64)
    actuals = [np.asarray(series.load_kw)[rows], np.asarray(series.load_kvar)[rows]]
    actuals.append(np.asarray(series.pv_kw)[rows])
    forecasts = actuals
    if config.plan != "actual":
        forecasts = [np.asarray(series.load_kw_hat)[rows], np.asarray(series.load_kvar_hat)[rows]]
        forecasts.append(np.asarray(series.pv_kw_hat)[rows])
    it = tqdm(steps, desc=f"micp {case.name}", unit="step") if progress else steps
    records = []
    for i, t in enumerate(it):
        actual = tuple(a[i] for a in actuals)
        fc = tuple(f[i] for f in forecasts)
        step = StepInput(*fc)
        if config.linearization == "calibrated":
            ref, _ = reference_from_opendss(net, engine, scenario_of(prev, *fc))
            lin = linearize(net, ref, coupling=config.coupling)

        def exact(decision, fc=fc):
            r = engine.solve(scenario_of(decision, *fc))
            return exact_squared_voltages(net, r.vpu)

        res = solve_step(
            net,
            lin,
            step,
            config.micp,
            config.options,
            v_min=case.v_min,
            v_max=case.v_max,
            exact=exact if config.options.corrections else None,
        )
        limits = dict(v_min=case.v_min, v_max=case.v_max)
        verdict = judge(by, net, res, *actual, **limits)
        planned = verdict if config.plan == "actual" else judge(by, net, res, *fc, **limits)
        for j, what in ((verdict, "actual"), (planned, "planned")):
            if not j.converged:
                raise RuntimeError(
                    f"case {case.name!r} step {t}: the exact power flow ({config.judge}) did "
                    f"not converge at the MICP's decision with the {what} injections"
                )
        records.append(StepRecord(int(t), float(series.hours[t]), res, verdict, planned))
        prev = res.decision
    return records


def metrics_row(name: str, records: list[StepRecord], engine) -> MetricsRow:
    """The shared metrics row of a run, with the MICP's columns appended."""
    if not records:
        raise ValueError("no steps to summarise")
    j = [r.judgement for r in records]
    planned = [r.planned for r in records]
    s = [r.result for r in records]
    gaps = np.array([x.gap for x in s])
    fallback = [r.index for r in records if r.result.mode != "hard"]
    return summarize(
        name,
        [x.loss_kw for x in j],
        np.stack([x.vpu for x in j]),
        engine.monitored,
        [x.seconds for x in s],
        v_min=engine.case.v_min,
        v_max=engine.case.v_max,
        gap_mean_pct=100 * float(np.mean(gaps)),
        gap_max_pct=100 * float(np.max(gaps)),
        scip_steps=sum(1 for x in s if x.method == "scip"),
        fallback_steps=len(fallback),
        corrected_steps=sum(1 for x in s if x.corrections),
        vvr_planned_pct=vvr(
            np.stack([x.vpu for x in planned]),
            engine.monitored,
            v_min=engine.case.v_min,
            v_max=engine.case.v_max,
        ),
        model_loss_err_pct=float(np.mean([x.loss_error_pct for x in planned])),
        model_loss_err_abs_pct=float(np.mean(np.abs([x.loss_error_pct for x in planned]))),
        model_v_err_max_pu=float(np.max([x.v_error_max for x in planned])),
        model_v_err_mean_pu=float(np.mean([x.v_error_mean for x in planned])),
        cone_gap_max=float(np.max([x.cone_gap for x in s])),
    )
