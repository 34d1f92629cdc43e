"""What training and evaluation build of a case (:class:`Setup`), and runs rebuilt from run.json.

:func:`build_setup` is the default setup function of ``jaxvvo train`` and ``jaxvvo evaluate``:
the case's profiles (:mod:`jaxvvo.data`), the JAX power flow, the training environment and
split as the algorithm's config asks (robust observation, tap and capacitor commands, training
observation, physics adversary, episode starts), the historical controllers' pre-training
transitions, and the evaluation environments of every split (``eval_env``; ``"validation"``
is the end of the training split, :func:`eval_rows`). Tests and other feeders plug in their
own setup function with the same signature.

:func:`run_config` and :func:`rebuild_setup` read a run folder's ``run.json`` back into the
agent config and the setup it was trained with (:data:`ABSENT_FIELDS` for fields older runs do
not record, :data:`SETUP_FIELDS` for those the setup reads).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from agents import (
    Transition,
    get_config,
)
from agents.config import TABLE_COLUMNS
from jaxvvo.cli.data_options import (
    read_data,
    run_forecasts,
    run_loads,
)
from jaxvvo.data import LoadConstruction, Profiles, build_case_series, load_construction
from jaxvvo.env import ActionSpec, make_costs, make_env, make_params, split_rows, start_settings
from jaxvvo.env.history import historical_dataset, history_transitions, read_dataset
from jaxvvo.env.uncertainty import uncertainty_set
from jaxvvo.grid import powerflow_network
from jaxvvo.grid.opendss import OpenDSSCase

__all__ = [
    "ABSENT_FIELDS",
    "SETUP_FIELDS",
    "VALIDATION_DAYS",
    "Setup",
    "as_transition",
    "build_setup",
    "eval_rows",
    "obs_box",
    "rebuild_setup",
    "run_config",
    "setup_kwargs",
    "sweep_rows",
]


class Setup(NamedTuple):
    """What training and evaluation need of a case.

    ``env`` and ``params``: the training environment and its split; ``history``: pre-training
    transitions (an ``agents.Transition`` of ``[H]`` arrays) or ``None``; ``eval_env(split)``
    returns ``(env, params)`` whose one episode sweeps the split in order from its first
    midnight (``params.series.starts[0]``), forecasts observed, the environment made with
    ``info_voltages=True`` (the metrics are computed from every step's node voltages) and
    without a training adversary (its reward is Eq. (11) at the actual injections). A setup
    function is called as ``setup_fn(case, algo=..., history_path=..., progress=...)``, plus
    ``loads=...`` (a :class:`~jaxvvo.data.LoadConstruction`) when that is not the default
    construction, ``train_forecasts="loo"`` when so, and ``profiles=...`` (a
    :class:`~jaxvvo.data.Profiles`) for user data. ``series_row0(split)``, where
    given, is the case-series row of that environment's series row 0, so that the record's
    ``row`` (``row0 + info/t``) joins with the case series and the historical dataset.
    ``uncertainty(split, shrink)``, where given, is the
    :class:`~jaxvvo.env.uncertainty.UncertaintySet` of that environment's series rows (the
    EnbPI box shrunk by ``shrink``), which ``evaluate --adversary`` attacks in.
    """

    case_name: str
    env: Any
    params: Any
    history: Any
    eval_env: Callable[[str], tuple[Any, Any]]
    series_row0: Callable[[str], int] | None = None
    uncertainty: Callable[[str, float], Any] | None = None


def build_setup(
    case: str,
    *,
    algo: str,
    history_path=None,
    progress: bool = True,
    loads: LoadConstruction | None = None,
    profiles: Profiles | None = None,
    train_forecasts: str = "rolling",
    config_overrides: dict | None = None,
) -> Setup:
    """The default setup: the case's profiles (:mod:`jaxvvo.data`: ``profiles``, default
    SimBench's; loads built by ``loads``, default :data:`~jaxvvo.data.DEFAULT_LOADS`), the JAX
    power flow, the historical controllers' transitions; costs with Table II's reward scale;
    training episodes start as the algorithm's config says (:mod:`jaxvvo.env.starts`).
    ``train_forecasts``: the training rows' forecasts (:func:`jaxvvo.data.build_series`);
    ``config_overrides``: fields of the algorithm's config (:func:`agents.get_config`)."""
    engine = OpenDSSCase(case)
    data = build_case_series(
        engine, profiles, loads=loads, train_forecasts=train_forecasts, progress=progress
    )
    net = powerflow_network(engine)  # one network for the training and the test splits
    n_devices = ActionSpec.from_case(engine.case).n_devices
    cfg = get_config(algo, engine.case.name, n_devices=n_devices, **(config_overrides or {}))
    adversary = {} if cfg.adversary == "none" else {
        "adversary": cfg.adversary, "adversary_steps": cfg.adversary_steps,
        "adversary_shrink": cfg.adversary_shrink,
    }  # fmt: skip
    env = make_env(
        engine, robust=cfg.robust, tap_step=cfg.tap_step,
        cap_commands=cfg.cap_commands, observe_voltages=cfg.observe_voltages, **adversary,
    )  # fmt: skip
    costs = make_costs(scale=cfg.reward_scale, v_min=engine.case.v_min, v_max=engine.case.v_max)
    kw = {"costs": costs, "network": net}
    if history_path is not None:
        frame = read_dataset(history_path)
    else:
        frame = historical_dataset(
            engine, data, rows=split_rows(data, "history"), progress=progress
        )
    taps_prev, caps_prev = start_settings(cfg.episode_starts, engine, data, frame)
    params = make_params(
        env, engine, data, split="train", observe=cfg.train_observe, taps_prev=taps_prev,
        caps_prev=caps_prev, **kw,
    )  # fmt: skip
    batch, _ = history_transitions(
        env, engine, data, frame, split="history", costs=costs, observe=cfg.train_observe
    )

    def eval_env(split: str):
        a, b = eval_rows(data, split)
        # one episode over the whole split: the controller runs on, day after day
        first, stop = sweep_rows(data, split)
        # the training environment (its action and observation), one episode long; online
        # testing meets the actual injections only, so a training adversary is left out
        long_env = dataclasses.replace(
            env, episode_length=stop - first, info_voltages=True, adversary="none"
        )
        p = make_params(long_env, engine, data, split=(a, b), observe="forecast", **kw)
        return long_env, p

    def series_row0(split: str) -> int:
        # jaxvvo.env.obs.build_series keeps the row before the split (its t - 1) as row 0
        return max(eval_rows(data, split)[0] - 1, 0)

    def uncertainty(split: str, shrink: float):
        rows = (series_row0(split), eval_rows(data, split)[1])  # the eval series' rows
        return uncertainty_set(data, rows, shrink=shrink)

    return Setup(
        engine.case.name, env, params, as_transition(batch), eval_env, series_row0, uncertainty
    )


#: Days at the end of the training split that ``evaluate --split validation`` sweeps: where
#: configurations are compared, so that the test split is swept once, for the final table.
VALIDATION_DAYS = 14


def eval_rows(data, split: str) -> tuple[int, int]:
    """The rows an evaluation of ``split`` sweeps: a split of the case series, or
    ``"validation"``, the last :data:`VALIDATION_DAYS` days of the training split (rows the
    learners trained on, with the online forecasts of the test protocol in the state)."""
    if split != "validation":
        return split_rows(data, split)
    a, b = split_rows(data, "train")
    per_day = 1440 // int(getattr(data, "step_minutes", 30))
    n = VALIDATION_DAYS * per_day + 2  # whole days from a midnight, a row before and after
    if b - a < n:
        raise ValueError(f"the training split ({b - a} rows) is shorter than {n} rows")
    return b - n, b


def sweep_rows(data, split: str) -> tuple[int, int]:
    """The case-series rows ``[start, stop)`` an evaluation's sweep of ``split`` visits (the
    record's ``row``): from the first midnight after the split's first row to two rows before
    its end (the sweep's series keeps the row before each step and the one after)."""
    a, b = eval_rows(data, split)
    return _first_midnight(data.time, a, b), b - 2


def _first_midnight(time, a: int, b: int) -> int:
    index = pd.DatetimeIndex(np.asarray(time)[a:b])
    midnight = np.flatnonzero((index.hour == 0) & (index.minute == 0))
    ok = midnight[midnight >= 1]
    if ok.size == 0:
        raise ValueError(f"rows [{a}, {b}) hold no midnight after their first half-hour")
    return a + int(ok[0])


def as_transition(batch):
    """The historical dataset's :class:`~jaxvvo.env.history.HistoryBatch` as the agents'
    :class:`~agents.Transition` (``None`` stays ``None``)."""
    if batch is None:
        return None
    return Transition(batch.obs, batch.action, batch.reward, batch.next_obs, batch.done)


def obs_box(env):
    """The environment's :class:`~jaxvvo.env.ForecastBox` (robust observations), else ``None``."""
    return env.layout.forecast_box() if env.layout.robust else None


def setup_kwargs(
    loads: LoadConstruction, forecasts: str, data: dict | None = None, overrides=None
) -> dict:
    """The keyword arguments a setup function gets for a run's data options and config
    overrides; defaults are left out, so setup functions without those options keep working."""
    out = {} if loads == load_construction() else {"loads": loads}
    if overrides:
        out["config_overrides"] = dict(overrides)
    if forecasts != "rolling":
        out["train_forecasts"] = forecasts
    if data is not None:
        out["profiles"] = read_data(data)
    return out


#: Config fields a ``run.json`` may lack (written before the field existed) and the value its
#: run used, so that a missing field never takes today's default.
ABSENT_FIELDS = {
    "adversary": "none",
    "cap_commands": False,
    "observe_voltages": False,
    "robust": False,
    "sa_weight": 0.0,
    "tap_step": 0,
    "train_observe": "actual",
}
#: Config fields the setup reads (the environment, the training split, the costs).
SETUP_FIELDS = (
    "adversary",
    "adversary_shrink",
    "adversary_steps",
    "cap_commands",
    "episode_starts",
    "observe_voltages",
    "reward_scale",
    "robust",
    "tap_step",
    "train_observe",
)


def run_config(run: dict, case_name: str, n_devices: int | None):
    """The agent config a ``run.json`` records: Table II's for the case with every field the
    file names replaced by its value (lists as tuples), and :data:`ABSENT_FIELDS` where the
    file's ``agent_config`` lacks them.

    Raises:
      ValueError: the file names a field the algorithm's config does not have (a run of
        another version of the learners).
    """
    base = get_config(run["algo"], case_name, n_devices=n_devices)
    recorded = run.get("agent_config", {})
    fields = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(recorded) - fields)
    if unknown:
        raise ValueError(
            f"run.json's agent_config has fields {unknown} that {type(base).__name__} lacks "
            "(a run of another version of the learners?)"
        )
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in recorded.items()}
    if recorded:
        values |= {k: v for k, v in ABSENT_FIELDS.items() if k in fields and k not in recorded}
    return dataclasses.replace(base, **values)


def rebuild_setup(
    run: dict, *, setup_fn: Callable[..., Setup] = build_setup, progress: bool = True, data=None
):
    """The setup and agent config of a recorded run (``run.json``), as it was trained, whatever
    today's defaults: ``(setup, config)``. The setup gets the run's data options and config
    overrides, plus every :data:`SETUP_FIELDS` value the recorded config holds where today's
    default differs. ``data``: the data options, in place of the run's."""
    overrides = dict(run.get("config_overrides") or {})
    recorded = run.get("agent_config") or {}
    if recorded:
        # the setup's fields are alike in every Table II column: any column compares them
        today = get_config(run["algo"], TABLE_COLUMNS[0], **overrides)
        then = run_config(run, TABLE_COLUMNS[0], None)
        overrides |= {
            k: getattr(then, k) for k in SETUP_FIELDS if getattr(then, k) != getattr(today, k)
        }
    extra = setup_kwargs(run_loads(run), run_forecasts(run), data or run.get("data"), overrides)
    setup = setup_fn(
        run["case"], algo=run["algo"], history_path=run["history"], progress=progress, **extra
    )
    return setup, run_config(run, setup.case_name, setup.env.action_spec.n_devices)
