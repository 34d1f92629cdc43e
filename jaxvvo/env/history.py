"""The historical dataset: the utility's own controllers over the profiles (paper Section IV.A).

The ``jaxvvo dataset CASE`` command runs OpenDSS with its RegControl and CapControl logic (control
mode STATIC, :meth:`~jaxvvo.grid.opendss.OpenDSSCase.solve_controlled`) over every half-hour of the
case's profiles, each half-hour starting from the settings the previous one settled on (the first
from a freshly compiled feeder's: regulators at ratio 1.0, capacitors as compiled). It is the
paper's utility database, used for pre-training (the first 1000 hours, :func:`history_transitions`)
and as the "do nothing clever" baseline.

Parquet schema (one row per half-hour; ``<load>``, ``<pv>``, ``<group>``, ``<unit>``,
``<transformer>`` and ``<node>`` are OpenDSS element and node names, lower case):

=========================  ========  ===========================================================
column                     type      meaning
=========================  ========  ===========================================================
``row``                    int64     row in the case series
``time``                   datetime  start of the half-hour
``load_kw.<load>``         float64   load (kW); also ``load_kvar.<load>`` (kvar)
``pv_kw.<pv>``             float64   PV output (kW); ``pv_kvar.<pv>`` is 0 (no inverter control)
``tap.<group>``            int16     settled tap (0..32) of each regulator group: its first
                                     transformer's, the action's tap
``tap_xfmr.<transformer>`` int16     settled tap of every transformer of the groups (per-phase
                                     controllers may leave ganged units apart)
``cap.<unit>``             int8      settled capacitor unit state
``p_loss_kw``              float64   losses (kW); also ``q_loss_kvar``, ``source_kw``,
                                     ``source_kvar``
``v_min, v_max, v_mean``   float64   over the monitored phase voltages (pu)
``n_violations``           int32     monitored phase voltages outside the case's limits
``converged``              bool      OpenDSS converged
``control_iterations``     int32     OpenDSS control iterations
``vpu.<node>``             float32   every node's voltage (pu); only where the feeder has at most
                                     ``MAX_VOLTAGE_COLUMNS`` nodes (13- and 123-bus), or asked
=========================  ========  ===========================================================

The file's metadata (``jaxvvo.*`` keys) records the case, feeder, node names, monitored mask and
voltage limits.
"""

from __future__ import annotations

import json
from dataclasses import replace
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm.auto import tqdm

from jaxvvo.env.core import EnvState, observation, transition_from_summary, voltage_summary
from jaxvvo.env.environment import make_params, split_rows
from jaxvvo.env.obs import NOMINAL_V_PREV
from jaxvvo.env.reward import VoltageSummary, summarize
from jaxvvo.env.spaces import VVOAction, cap_commands, tap_commands
from jaxvvo.grid.scenario import Scenario
from jaxvvo.metrics import vvr_from_counts

__all__ = [
    "MAX_VOLTAGE_COLUMNS",
    "HistoryBatch",
    "baseline_metrics",
    "historical_dataset",
    "history_transitions",
    "read_dataset",
    "settings_before",
    "write_dataset",
]

#: Feeders with at most this many nodes get every node voltage in the dataset.
MAX_VOLTAGE_COLUMNS = 1000


def historical_dataset(engine, data, *, rows=None, voltages: bool | None = None, progress=True):
    """Run the case's own controllers over rows ``[a, b)`` of a case series.

    Args:
      engine: an :class:`~jaxvvo.grid.opendss.OpenDSSCase`.
      data: the case series (fields ``time``, ``load_kw``, ``load_kvar``, ``pv_kw``).
      rows: ``(a, b)``; default every row.
      voltages: store every node voltage; default where the feeder has at most
        :data:`MAX_VOLTAGE_COLUMNS` nodes.
      progress: show a tqdm bar.

    Returns:
      a DataFrame with the schema of this module (``attrs`` holds the metadata).
    """

    case = engine.case
    total = len(np.asarray(data.time))
    a, b = (0, total) if rows is None else (int(rows[0]), int(rows[1]))
    if not 0 <= a < b <= total:
        raise ValueError(f"case {case.name!r}: rows [{a}, {b}) outside the series of {total}")
    load_kw, load_kvar = np.asarray(data.load_kw, float), np.asarray(data.load_kvar, float)
    pv_kw = np.asarray(data.pv_kw, float)
    if load_kw.shape[1:] != (len(engine.loads),) or pv_kw.shape[1:] != (len(engine.pvs),):
        raise ValueError(
            f"case {case.name!r}: the series has {load_kw.shape[1:]} loads and {pv_kw.shape[1:]} "
            f"PV units, the case {len(engine.loads)} and {len(engine.pvs)}"
        )
    n = b - a
    keep_v = len(engine.nodes) <= MAX_VOLTAGE_COLUMNS if voltages is None else voltages
    R, C, X = len(case.regulators), len(case.capacitors), len(case.regulator_transformers)
    taps = np.zeros((n, R), np.int16)
    xfmr = np.zeros((n, X), np.int16)
    caps = np.zeros((n, C), np.int8)
    scalars = np.zeros((n, 4))
    ok = np.zeros(n, bool)
    ctrl = np.zeros(n, np.int32)
    vpu = np.zeros((n, len(engine.nodes)), np.float32 if keep_v else np.float64)
    stats = np.zeros((n, 4))
    summary = jax.jit(jax.vmap(summarize, in_axes=(0, 0, 0, None, None, None)), static_argnums=3)
    monitored = tuple(bool(m) for m in engine.monitored)
    chunk_v = []

    prev = engine.default_scenario()
    prev_x, start = None, "neutral"
    zeros = np.zeros(len(engine.pvs))
    for i in tqdm(range(n), desc=f"dataset {case.name}", disable=not progress, mininterval=1.0):
        t = a + i
        scenario = Scenario(load_kw[t], load_kvar[t], pv_kw[t], zeros, prev.taps, prev.caps)
        out = engine.solve_controlled(scenario, start=start, transformer_taps=prev_x)
        r = out.result
        taps[i], xfmr[i], caps[i] = out.taps, out.transformer_taps, out.caps
        scalars[i] = (r.p_loss_kw, r.q_loss_kvar, r.source_kw, r.source_kvar)
        ok[i], ctrl[i] = r.converged, out.control_iterations
        vpu[i] = r.vpu
        prev = scenario._replace(taps=out.taps, caps=out.caps)
        prev_x, start = out.transformer_taps, "scenario"
    for lo in range(0, n, 1024):
        hi = min(lo + 1024, n)
        s = summary(vpu[lo:hi].astype(float), scalars[lo:hi, 0], ok[lo:hi], monitored,
                    case.v_min, case.v_max)  # fmt: skip
        stats[lo:hi] = np.stack([s.v_min, s.v_max, s.v_mean, s.n_violations], axis=-1)
        chunk_v.append(np.asarray(s.ok))
    cols: dict[str, np.ndarray] = {
        "row": np.arange(a, b, dtype=np.int64),
        "time": pd.DatetimeIndex(data.time)[a:b],
    }
    for j, name in enumerate(engine.loads):
        cols[f"load_kw.{name}"] = load_kw[a:b, j]
    for j, name in enumerate(engine.loads):
        cols[f"load_kvar.{name}"] = load_kvar[a:b, j]
    for j, name in enumerate(engine.pvs):
        cols[f"pv_kw.{name}"] = pv_kw[a:b, j]
    for name in engine.pvs:
        cols[f"pv_kvar.{name}"] = np.zeros(n)
    for j, g in enumerate(case.regulators):
        cols[f"tap.{g.name}"] = taps[:, j]
    for j, name in enumerate(case.regulator_transformers):
        cols[f"tap_xfmr.{name}"] = xfmr[:, j]
    for j, u in enumerate(case.capacitors):
        cols[f"cap.{u.name}"] = caps[:, j]
    for j, name in enumerate(("p_loss_kw", "q_loss_kvar", "source_kw", "source_kvar")):
        cols[name] = scalars[:, j]
    for j, name in enumerate(("v_min", "v_max", "v_mean")):
        cols[name] = stats[:, j]
    cols["n_violations"] = stats[:, 3].astype(np.int32)
    cols["converged"] = ok
    cols["control_iterations"] = ctrl
    if keep_v:
        for j, node in enumerate(engine.nodes):
            cols[f"vpu.{node}"] = vpu[:, j]
    frame = pd.DataFrame(cols)
    frame.attrs.update(
        {
            "jaxvvo.case": case.name,
            "jaxvvo.feeder": engine.feeder.label,
            "jaxvvo.nodes": json.dumps(list(engine.nodes)),
            "jaxvvo.monitored": json.dumps([bool(m) for m in engine.monitored]),
            "jaxvvo.v_limits": json.dumps([case.v_min, case.v_max]),
            "jaxvvo.controller": "OpenDSS RegControl/CapControl, ControlMode=STATIC, each "
            "half-hour from the previous one's settings",
        }
    )
    return frame


def write_dataset(frame: pd.DataFrame, path) -> None:
    """Write a dataset to parquet, its ``attrs`` as the file's key-value metadata."""
    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta.update({k.encode(): str(v).encode() for k, v in frame.attrs.items()})
    pq.write_table(table.replace_schema_metadata(meta), path)


def read_dataset(path) -> pd.DataFrame:
    """Read a dataset written by :func:`write_dataset` (metadata back in ``attrs``)."""
    table = pq.read_table(path)
    frame = table.to_pandas()
    for k, v in (table.schema.metadata or {}).items():
        if k.startswith(b"jaxvvo."):
            frame.attrs[k.decode()] = v.decode()
    return frame


def _columns(frame, prefix: str, names, where: str) -> np.ndarray:
    missing = [f"{prefix}.{n}" for n in names if f"{prefix}.{n}" not in frame.columns]
    if missing:
        raise ValueError(f"{where}: the dataset has no column {missing[0]!r}")
    return np.stack([frame[f"{prefix}.{n}"].to_numpy() for n in names], axis=-1).reshape(
        len(frame), len(names)
    )


def settings_before(frame: pd.DataFrame, engine, total: int) -> tuple[np.ndarray, np.ndarray]:
    """``(taps_prev[total, R], caps_prev[total, C])``: the settings in force before each row of
    the case series (the previous row's settled ones; the case's compiled ones where the
    dataset has no previous row), for :func:`jaxvvo.env.make_params`."""
    case = engine.case
    where = f"dataset of {case.name!r}"
    base = engine.default_scenario()
    taps = np.tile(base.taps, (total, 1)).astype(np.int32)
    caps = np.tile(base.caps, (total, 1)).astype(np.int32)
    rows = frame["row"].to_numpy()
    nxt = rows + 1
    keep = nxt < total
    taps[nxt[keep]] = _columns(frame, "tap", [g.name for g in case.regulators], where)[keep]
    caps[nxt[keep]] = _columns(frame, "cap", [u.name for u in case.capacitors], where)[keep]
    return taps, caps


class HistoryBatch(NamedTuple):
    """``(obs, action, reward, next_obs, done)`` of historical half-hours (leading axis T)."""

    obs: Any
    action: Any
    reward: Any
    next_obs: Any
    done: Any


def history_transitions(
    env, engine, data, frame: pd.DataFrame, *, split="history", costs=None, observe="actual"
):
    """Pre-training transitions from the dataset, built with the environment's own code.

    Every half-hour ``t`` of the split that has a ``t - 1`` and a ``t + 1`` becomes one
    transition: the observation with the settings in force before it (the previous half-hour's
    settled taps and capacitors, no inverter Q) and actual values in place of forecasts (the
    paper's AMI/SCADA assumption; ``observe="forecast"``: the split's forecasts, as a learner
    trained on forecasts sees them); the action the controllers settled on (``q = 0``: the utility
    does not use the inverters; as tap commands where ``env`` takes them,
    :func:`~jaxvvo.env.spaces.tap_commands`); the reward of Eq. (11) from that half-hour's
    OpenDSS solution (recomputed from the stored voltages where the dataset has them); ``done``
    only where the power flow failed and ``env.terminate_on_failure`` is set (half-hours chain
    without end).

    Returns:
      ``(batch, info)``: a :class:`HistoryBatch` with ``obs[T, obs_dim]``, ``action``
      (:class:`VVOAction` of ``[T, ...]`` arrays), ``reward[T]``, ``next_obs[T, obs_dim]``,
      ``done[T]``; and the environment's ``info`` as a dict of ``[T]`` arrays.
    """

    case = engine.case
    where = f"dataset of {case.name!r}"
    total = len(np.asarray(data.time))
    a, b = split_rows(data, split)
    taps_prev, caps_prev = settings_before(frame, engine, total)
    # the step's pure pieces only (the physics is the dataset's): parameters without a network
    params = make_params(
        replace(env, physics=None), engine, data, split=(a, b), observe=observe, costs=costs,
        taps_prev=taps_prev, caps_prev=caps_prev, need_starts=False,
    )  # fmt: skip
    first = max(a - 1, 0)  # global row of local row 0
    local = np.arange(1, b - first - 1)
    rows = local + first
    by_row = frame.set_index("row")
    missing = np.setdiff1d(rows, by_row.index.to_numpy())
    if missing.size:
        raise ValueError(f"{where}: no row {int(missing[0])} (needed for split {split!r})")
    sub = by_row.loc[rows]
    taps = _columns(sub, "tap", [g.name for g in case.regulators], where).astype(np.int32)
    caps = _columns(sub, "cap", [u.name for u in case.capacitors], where).astype(np.int32)
    p_loss = sub["p_loss_kw"].to_numpy(float)
    ok = sub["converged"].to_numpy(bool)
    if all(f"vpu.{n}" in sub.columns for n in engine.nodes):
        vpu = _columns(sub, "vpu", engine.nodes, where).astype(float)
        summary = jax.vmap(summarize, in_axes=(0, 0, 0, None, None, None))(
            vpu, p_loss, ok, np.asarray(engine.monitored), params.costs.v_min, params.costs.v_max
        )
    else:
        limits = json.loads(frame.attrs.get("jaxvvo.v_limits", "null") or "null")
        if limits is not None and not np.allclose(
            limits, [float(params.costs.v_min), float(params.costs.v_max)]
        ):
            raise ValueError(f"{where}: counts were taken at limits {limits}; store voltages")
        summary = VoltageSummary(
            p_loss_kw=jnp.where(ok, p_loss, 0.0),
            n_violations=jnp.asarray(sub["n_violations"].to_numpy(np.int32)),
            v_min=jnp.asarray(sub["v_min"].to_numpy(float)),
            v_max=jnp.asarray(sub["v_max"].to_numpy(float)),
            v_mean=jnp.asarray(sub["v_mean"].to_numpy(float)),
            ok=jnp.asarray(ok),
        )
    s = params.series
    G = len(engine.pvs)
    # the half-hour before each row is the row before it (the rows are consecutive); the
    # first has none in the split and reads nominal, as an episode's first step does
    measured = jax.vmap(lambda m: voltage_summary(env, m, s.pv_kw.dtype))(summary)
    nominal = jnp.asarray(NOMINAL_V_PREV, s.pv_kw.dtype)[None]
    state = EnvState(
        t=jnp.asarray(local, jnp.int32),
        step=jnp.zeros(len(local), jnp.int32),
        taps=s.taps_prev[local],
        caps=s.caps_prev[local],
        pv_kvar=jnp.zeros((len(local), G), s.pv_kw.dtype),
        v_prev=jnp.concatenate([nominal, measured[:-1]]),
    )
    scenario = Scenario(
        load_kw=s.load_kw[local],
        load_kvar=s.load_kvar[local],
        pv_kw=s.pv_kw[local],
        pv_kvar=jnp.zeros((len(local), G), s.pv_kw.dtype),
        taps=jnp.asarray(taps),
        caps=jnp.asarray(caps),
    )

    def one(state, scenario, summary):
        obs = observation(env, params, state)
        final_obs, _, reward, terminated, _, info = transition_from_summary(
            env, params, state, scenario, summary
        )
        return obs, final_obs, reward, terminated, info

    obs, next_obs, reward, done, info = jax.jit(jax.vmap(one))(state, scenario, summary)
    info = {k: v for k, v in info.items() if k != "final_obs"}
    q = jnp.zeros((len(local), G), env.obs_dtype)
    # in command form where the environment's actions are tap moves; a move longer than
    # tap_step is cut to it, so the stored action is the nearest the learner could have taken
    commands = tap_commands(env.spec, s.taps_prev[local], taps)
    switches = cap_commands(env.spec, s.caps_prev[local], caps)
    action = VVOAction(taps=commands, caps=switches, q=q)
    return HistoryBatch(obs, action, reward, next_obs, done), info


def baseline_metrics(frame: pd.DataFrame) -> dict:
    """The historical controller as a baseline, in the paper's metrics (Tables III-V).

    Returns ``loss_mw_mean``, ``loss_mw_std`` (over half-hours), ``vvr`` (Eq. 22: violations
    over half-hours times monitored phase voltages, in %), ``v_min``, ``v_max``, ``v_mean`` (pu,
    over all half-hours), ``switchings`` (tap positions moved plus capacitor switchings, summed)
    and ``half_hours``.
    """
    monitored = json.loads(frame.attrs["jaxvvo.monitored"])
    n_ph = int(np.sum(monitored))
    loss = frame["p_loss_kw"].to_numpy() / 1000.0
    moves = 0
    for prefix in ("tap.", "cap."):
        cols = [c for c in frame.columns if c.startswith(prefix)]
        if cols:
            moves += int(np.abs(np.diff(frame[cols].to_numpy(np.int64), axis=0)).sum())
    return {
        "half_hours": len(frame),
        "loss_mw_mean": float(loss.mean()),
        "loss_mw_std": float(loss.std()),
        "vvr": vvr_from_counts(frame["n_violations"].to_numpy(), n_ph),
        "v_min": float(frame["v_min"].min()),
        "v_max": float(frame["v_max"].max()),
        "v_mean": float(frame["v_mean"].mean()),
        "switchings": moves,
    }
