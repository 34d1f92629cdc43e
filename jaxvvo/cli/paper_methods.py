"""The methods of ``jaxvvo paper``, each a job that writes one folder of the results.

Every method writes ``DIR/<method>/steps.csv``: one row per seed and test half-hour, columns
``seed``, ``row`` (the case-series row), ``loss_kw`` (exact active loss), ``n_violations``
(monitored phases outside the limits), ``v_min``, ``v_max``, ``v_mean`` (pu, over the monitored
phases), so that the report computes every table the same way from one format, on the whole
split or on any subset of rows. Where the evaluation attack ran, ``DIR/<method>/worst.csv``
holds ``seed``, ``row``, ``n_worst`` (the most monitored phases violated at the actual
injections or at any point the attack tried inside the uncertainty set, the decisions held)
and ``failed`` (the attack's solves that did not converge). ``DIR/<method>/done.json`` marks a
finished method: its seconds, seeds and ``ms_per_decision`` (learners: one jitted actor call;
MICP: the mean seconds of a step, in ms).

- ``controllers``: the case's own OpenDSS RegControl/CapControl over the test split
  (:func:`jaxvvo.env.history.historical_dataset`), no inverter Q.
- ``micp``, ``micp_oracle``: the MICP planned on the forecasts and on the actual injections
  (:func:`jaxvvo.micp.baseline.run_baseline`, relax-round-fix), judged by OpenDSS, on the rows
  of :attr:`PaperPlan.micp_rows`, in parts of :data:`MICP_PART` rows each (``part_*.csv``), so
  that a run cut off resumes at its last part.
- a learner (any name of :data:`agents.ALL_ALGORITHMS`): ``jaxvvo train`` into the method's
  folder (which resumes from its checkpoint), then ``jaxvvo evaluate``.

Every method's decisions on the attack rows (:attr:`PaperPlan.attack_rows`) are attacked by
:func:`attack_decisions`, the evaluation attack of ``jaxvvo evaluate --adversary pgd``
(:func:`jaxvvo.env.adversary.worst_case`) on the JAX power flow.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from agents.checkpoint import save_text
from jaxvvo.cli.data_options import read_data
from jaxvvo.cli.setup import sweep_rows
from jaxvvo.data import build_case_series, load_construction
from jaxvvo.env import split_rows, surrogate_physics
from jaxvvo.env.adversary import Decision, make_adversary, worst_case
from jaxvvo.env.history import historical_dataset, write_dataset
from jaxvvo.env.uncertainty import flat, uncertainty_set
from jaxvvo.grid.opendss import OpenDSSCase

__all__ = [
    "BASELINES",
    "MICP_PART",
    "STEP_COLUMNS",
    "PaperPlan",
    "attack_decisions",
    "attack_rows",
    "case_series",
    "finish_micp",
    "is_done",
    "micp_parts",
    "micp_rows",
    "run_attack",
    "run_controllers",
    "run_floor",
    "run_history",
    "run_learner",
    "run_micp_part",
    "write_done",
    "write_json",
]

#: The methods that are not learners.
BASELINES = ("controllers", "micp", "micp_oracle")
#: Columns of every method's ``steps.csv``.
STEP_COLUMNS = ("seed", "row", "loss_kw", "n_violations", "v_min", "v_max", "v_mean")
#: MICP rows per part file (a resumed run redoes at most one part).
MICP_PART = 256


@dataclass(frozen=True)
class PaperPlan:
    """Everything the jobs of one ``jaxvvo paper`` run share (stored as ``DIR/plan.json``).

    Attributes:
      case: the case or feeder (a name or a ``.dss`` path).
      out: the results folder.
      seeds, steps, seed, chunk: the learners' seeds (vmapped), training samples, master seed
        and steps per checkpoint.
      loads, train_forecasts, data: the data options (a load construction's fields, the
        training rows' forecasts, user profiles or ``None``; :mod:`jaxvvo.cli.data_options`).
      micp_every: the MICP runs on every ``micp_every``-th row of the test sweep.
      micp_time_limit: seconds per MICP step for the local search.
      micp_corrections: exact-power-flow voltage corrections per MICP step.
      attack_every: the attack runs on every ``attack_every``-th row of the test sweep.
      attack_steps, attack_restarts, attack_shrink: the attack's pgd steps, random starts and
        budget (:func:`jaxvvo.env.adversary.worst_case`, :func:`~jaxvvo.env.uncertainty_set`).
      history: the historical dataset's parquet (the history split), shared by the learners.
    """

    case: str
    out: str
    seeds: int
    steps: int
    seed: int
    chunk: int
    loads: dict
    train_forecasts: str
    data: dict | None
    micp_every: int
    micp_time_limit: float
    attack_every: int
    attack_steps: int
    attack_restarts: int
    attack_shrink: float
    micp_corrections: int = 1

    @property
    def history(self) -> str:
        return str(Path(self.out) / "history.parquet")

    def folder(self, method: str) -> Path:
        return Path(self.out) / method

    def as_dict(self) -> dict:
        return asdict(self)


def case_series(plan: PaperPlan, *, progress: bool = False):
    """``(engine, data, sweep)``: the compiled case, its case series built with the plan's data
    options (as the learners' setup builds it) and the test sweep's rows ``[T]``; built once per
    process for the same options (jobs run one after another in a process share it)."""
    key = json.dumps([plan.case, plan.loads, plan.train_forecasts, plan.data], sort_keys=True)
    if key not in _SERIES:
        _SERIES.clear()
        _ATTACKS.clear()  # keyed by the engine's id
        _SERIES[key] = _case_series(plan, progress)
    return _SERIES[key]


_SERIES: dict = {}
_ATTACKS: dict = {}
#: Half-hours attacked at once; calls are padded to a multiple, so a process compiles once.
ATTACK_BATCH = 64


def _case_series(plan: PaperPlan, progress: bool):
    engine = OpenDSSCase(plan.case)
    data = build_case_series(
        engine,
        read_data(plan.data),
        loads=load_construction(plan.loads),
        train_forecasts=plan.train_forecasts,
        progress=progress,
    )
    return engine, data, np.arange(*sweep_rows(data, "test"))


def micp_rows(plan: PaperPlan, sweep: np.ndarray) -> np.ndarray:
    """The test rows the MICP runs on: every ``micp_every``-th of the sweep."""
    return sweep[:: plan.micp_every]


def attack_rows(plan: PaperPlan, sweep: np.ndarray) -> np.ndarray:
    """The test rows every method is attacked on: every ``attack_every``-th of the sweep."""
    return sweep[:: plan.attack_every]


def is_done(folder: Path) -> bool:
    return (Path(folder) / "done.json").exists()


def write_done(folder: Path, **info) -> None:
    """Mark a method finished (written last, atomically: a reader sees all of it or none)."""
    write_json(Path(folder) / "done.json", info)


def write_json(path: Path, obj) -> None:
    """Write ``obj`` as JSON, atomically, keys in their order (the methods' order is the
    report's)."""
    save_text(path, json.dumps(obj, indent=1, default=float))


def _write_csv(frame: pd.DataFrame, path: Path) -> None:
    save_text(path, frame.to_csv(index=False))


def run_history(plan: PaperPlan) -> dict:
    """The historical controllers over the history split (the learners' pre-training data),
    written once to :attr:`PaperPlan.history`."""
    path = Path(plan.history)
    if path.exists():
        return {"skipped": True}
    start = time.perf_counter()
    engine, data, _ = case_series(plan)
    frame = historical_dataset(engine, data, rows=split_rows(data, "history"), progress=False)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write_dataset(frame, tmp)
    os.replace(tmp, path)
    return {"seconds": time.perf_counter() - start}


def run_controllers(plan: PaperPlan) -> dict:
    """The case's own controllers over the test split: ``steps.csv`` and ``worst.csv``."""
    folder = plan.folder("controllers")
    if is_done(folder):
        return {"skipped": True}
    start = time.perf_counter()
    engine, data, sweep = case_series(plan)
    a, b = split_rows(data, "test")  # from the split's start, so the controllers settle first
    frame = historical_dataset(engine, data, rows=(a, b), voltages=False, progress=False)
    frame = frame[frame["row"].isin(sweep)]
    if not frame["converged"].all():
        bad = frame.loc[~frame["converged"], "row"].tolist()
        print(f"controllers: OpenDSS did not converge at rows {bad[:20]} (counted as given)")
    steps = pd.DataFrame({
        "seed": 0, "row": frame["row"].to_numpy(), "loss_kw": frame["p_loss_kw"].to_numpy(),
        "n_violations": frame["n_violations"].to_numpy(), "v_min": frame["v_min"].to_numpy(),
        "v_max": frame["v_max"].to_numpy(), "v_mean": frame["v_mean"].to_numpy(),
    })  # fmt: skip
    _write_csv(steps, folder / "steps.csv")
    case = engine.case
    chosen = frame[frame["row"].isin(attack_rows(plan, sweep))]
    _attack_one_seed(plan, engine, data, chosen, np.zeros((len(chosen), len(case.pvs))), folder)
    seconds = time.perf_counter() - start
    write_done(folder, seconds=seconds, seeds=1, ms_per_decision=None)
    return {"seconds": seconds}


def _attack_one_seed(plan: PaperPlan, engine, data, chosen: pd.DataFrame, q, folder) -> None:
    """``worst.csv`` of a one-seed method: its settings in force at the ``chosen`` rows
    (columns ``row``, ``tap.<regulator>``, ``cap.<capacitor>``, ``n_violations``) and inverter
    fractions ``q`` attacked, never below the row's own count."""
    case = engine.case
    taps = chosen[[f"tap.{g.name}" for g in case.regulators]].to_numpy(np.int32)
    caps = chosen[[f"cap.{c.name}" for c in case.capacitors]].to_numpy(np.int32)
    worst = attack_decisions(plan, engine, data, chosen["row"].to_numpy(), taps, caps, q)
    worst["n_worst"] = np.maximum(worst["n_worst"], chosen["n_violations"].to_numpy())
    _write_csv(worst.assign(seed=0)[["seed", "row", "n_worst", "failed"]], folder / "worst.csv")


def run_micp_part(plan: PaperPlan, *, method: str, part: int) -> dict:
    """Part ``part`` of the MICP's rows (``plan`` ``"forecast"`` for ``micp``, ``"actual"``
    for ``micp_oracle``): ``part_<k>.csv`` with the step columns and the decisions."""
    from jaxvvo.micp.baseline import BaselineConfig, run_baseline  # SCIP and Clarabel
    from jaxvvo.micp.step import SolverOptions

    folder = plan.folder(method)
    path = folder / f"part_{part:04d}.csv"
    if path.exists():
        return {"skipped": True}
    start = time.perf_counter()
    engine, data, sweep = case_series(plan)
    rows = micp_rows(plan, sweep)[part * MICP_PART : (part + 1) * MICP_PART]
    config = BaselineConfig(
        options=SolverOptions(
            method="rrf", time_limit=plan.micp_time_limit, corrections=plan.micp_corrections
        ),
        plan="actual" if method == "micp_oracle" else "forecast",
    )
    records = run_baseline(engine, data, rows.tolist(), config)
    mon = np.asarray(engine.monitored, bool)
    case = engine.case
    out = []
    for r in records:
        v = np.asarray(r.judgement.vpu, float)[mon]
        d = r.result.decision
        out.append({
            "seed": 0, "row": r.index, "loss_kw": r.judgement.loss_kw,
            "n_violations": int(r.judgement.violations), "v_min": v.min(), "v_max": v.max(),
            "v_mean": v.mean(), "seconds": r.result.seconds,
            **{f"tap.{g.name}": int(t) for g, t in zip(case.regulators, d.taps, strict=True)},
            **{f"cap.{c.name}": int(s) for c, s in zip(case.capacitors, d.caps, strict=True)},
            **{f"q_kvar.{p.name}": float(x) for p, x in zip(case.pvs, d.q_kvar, strict=True)},
        })  # fmt: skip
    seconds = time.perf_counter() - start
    write_json(folder / f"part_{part:04d}.json", {"seconds": seconds})
    _write_csv(pd.DataFrame(out), path)
    return {"seconds": seconds}


def micp_parts(plan: PaperPlan, n_rows: int) -> int:
    return -(-n_rows // MICP_PART)


def finish_micp(plan: PaperPlan, *, method: str, parts: int) -> dict:
    """Join the MICP's parts into ``steps.csv``, attack its decisions on the attack rows."""
    folder = plan.folder(method)
    if is_done(folder):
        return {"skipped": True}
    start = time.perf_counter()
    frame = pd.concat([pd.read_csv(folder / f"part_{k:04d}.csv") for k in range(parts)])
    _write_csv(frame[list(STEP_COLUMNS)], folder / "steps.csv")
    engine, data, sweep = case_series(plan)
    case = engine.case
    chosen = frame[frame["row"].isin(attack_rows(plan, sweep))]
    if len(chosen) == 0:  # no common row: attack the MICP's own rows
        chosen = frame
    rows = chosen["row"].to_numpy()
    kvar = chosen[[f"q_kvar.{p.name}" for p in case.pvs]].to_numpy(float)
    kva = np.asarray([p.kva_rated for p in case.pvs], float)
    pv = np.asarray(data.pv_kw, float)[rows]
    headroom = np.sqrt(np.maximum(kva**2 - pv**2, 0.0))
    q = np.divide(kvar, headroom, out=np.zeros_like(kvar), where=headroom > 0)
    _attack_one_seed(plan, engine, data, chosen, q, folder)
    per_step = float(frame["seconds"].mean())
    parts_s = sum(json.loads(p.read_text())["seconds"] for p in folder.glob("part_*.json"))
    write_done(folder, seconds=parts_s + time.perf_counter() - start, seeds=1,
               ms_per_decision=1000.0 * per_step, steps=len(frame))  # fmt: skip
    return {"seconds": time.perf_counter() - start}


def run_learner(plan: PaperPlan, *, method: str) -> dict:
    """Train (or resume) and evaluate learner ``method``; ``steps.csv`` from the sweep."""
    from jaxvvo.cli.train import evaluate_run, train_run

    folder = plan.folder(method)
    if is_done(folder) or (folder / "steps.csv").exists():
        return {"skipped": True}
    start = time.perf_counter()
    summary = train_run(
        plan.case, algo=method, seeds=plan.seeds, steps=plan.steps, out=folder,
        chunk=plan.chunk, seed=plan.seed, history=plan.history, progress=False,
        loads=plan.loads, train_forecasts=plan.train_forecasts, data=plan.data,
    )  # fmt: skip
    if not summary["finished"]:
        raise RuntimeError(f"{method}: training stopped before its {plan.steps} steps")
    trained = time.perf_counter()
    result = evaluate_run(folder, progress=False)
    ev = np.load(folder / "eval_test.npz")
    n_seeds, n_steps = ev["reward"].shape
    steps = pd.DataFrame({
        "seed": np.repeat(np.arange(n_seeds), n_steps), "row": ev["row"].ravel(),
        "loss_kw": ev["info/p_loss_kw"].ravel(), "n_violations": ev["info/n_violations"].ravel(),
        "v_min": ev["info/v_min"].ravel(), "v_max": ev["info/v_max"].ravel(),
        "v_mean": ev["info/v_mean"].ravel(),
    })  # fmt: skip
    times = {"train_s": trained - start, "evaluate_s": time.perf_counter() - trained,
             "ms_per_decision": result["ms_per_decision"]}  # fmt: skip
    write_json(folder / "paper_times.json", times)
    _write_csv(steps, folder / "steps.csv")
    return {"seconds": time.perf_counter() - start}


def run_attack(plan: PaperPlan, *, method: str) -> dict:
    """The attack on learner ``method``'s sweep (every seed) on the attack rows."""
    folder = plan.folder(method)
    if is_done(folder):
        return {"skipped": True}
    start = time.perf_counter()
    engine, data, sweep = case_series(plan)
    with np.load(folder / "eval_test.npz") as z:
        ev = {k: z[k] for k in ("row", "taps", "caps", "q", "info/n_violations")}
    chosen = np.isin(ev["row"], attack_rows(plan, sweep))  # [S, T]
    seed = np.broadcast_to(np.arange(chosen.shape[0])[:, None], chosen.shape)[chosen]
    worst = attack_decisions(plan, engine, data, ev["row"][chosen], ev["taps"][chosen],
                             ev["caps"][chosen], ev["q"][chosen])  # fmt: skip
    worst["n_worst"] = np.maximum(worst["n_worst"], ev["info/n_violations"][chosen])
    worst = worst.assign(seed=seed)[["seed", "row", "n_worst", "failed"]]
    _write_csv(worst, folder / "worst.csv")
    times = json.loads((folder / "paper_times.json").read_text())
    attack_s = time.perf_counter() - start
    write_done(folder, seconds=times["train_s"] + times["evaluate_s"] + attack_s,
               seeds=int(chosen.shape[0]), attack_s=attack_s, **times)  # fmt: skip
    return {"seconds": attack_s}


def attack_decisions(plan: PaperPlan, engine, data, rows, taps, caps, q):
    """The evaluation attack on held decisions at case-series ``rows``.

    Args:
      rows: ``[T]`` case-series rows (a row may repeat: several seeds' decisions); taps
        ``[T, R]`` positions in force; caps ``[T, C]`` states; q ``[T, G]`` inverter fractions
        of the headroom (:func:`~jaxvvo.env.spaces.inverter_kvar`).

    Returns:
      a DataFrame: ``row``, ``n_worst`` (the attack's most violated phases, the actual
      injections included), ``failed`` (solves that did not converge). The random restarts
      draw from the plan's seed, one key per call.
    """
    rows = np.asarray(rows, np.int64)
    n = rows.size
    if n == 0:
        return pd.DataFrame({"row": rows, "n_worst": rows, "failed": rows})
    pad = np.concatenate([np.arange(n), np.full(-n % ATTACK_BATCH, n - 1)])
    rows_p = rows[pad]
    case = engine.case
    dtype = jnp.result_type(float)
    lo = int(rows.min())
    boxes = uncertainty_set(data, (lo, int(rows.max()) + 1), shrink=plan.attack_shrink)
    boxes = jax.tree_util.tree_map(lambda v: v[rows_p - lo], boxes)
    x = flat(*(jnp.asarray(np.asarray(getattr(data, k), float)[rows_p], dtype)
               for k in ("load_kw", "load_kvar", "pv_kw")))  # fmt: skip
    kva = jnp.asarray([p.kva_rated for p in case.pvs], dtype)
    d = Decision(jnp.asarray(np.asarray(taps)[pad], jnp.int32),
                 jnp.asarray(np.asarray(caps)[pad], jnp.int32),
                 jnp.clip(jnp.asarray(np.asarray(q)[pad], dtype), -1.0, 1.0),
                 jnp.broadcast_to(kva, (pad.size, kva.size)))  # fmt: skip
    limits = (jnp.asarray(case.v_min, dtype), jnp.asarray(case.v_max, dtype))
    run, net = _attack(engine, plan.attack_steps, plan.attack_restarts)
    found = jax.device_get(run(net, d, boxes, x, limits, jax.random.PRNGKey(plan.seed)))
    return pd.DataFrame({"row": rows, "n_worst": np.asarray(found.n_violations, np.int64)[:n],
                         "failed": np.asarray(found.n_failed, np.int64)[:n]})  # fmt: skip


def _attack(engine, steps: int, restarts: int):
    """The jitted attack of a case and its network, made once per process and engine."""
    key = (id(engine), steps, restarts)
    if key not in _ATTACKS:
        physics, net = surrogate_physics(engine)
        adv = make_adversary(physics, engine.monitored, n_loads=len(engine.loads))
        opts = {"steps": steps, "restarts": restarts, "batch_size": ATTACK_BATCH}
        run = jax.jit(lambda net, d, b, x, lim, k: worst_case(adv, net, d, b, x, lim, k, **opts))
        _ATTACKS[key] = (run, net)
    return _ATTACKS[key]


def run_floor(plan: PaperPlan) -> dict:
    """The VVR floor on the MICP's rows (:func:`jaxvvo.env.floor.floor_counts`: the full grid
    of settings where it is small enough, else a coordinate search): ``DIR/floor.json``."""
    from jaxvvo.env.floor import floor_counts

    path = Path(plan.out) / "floor.json"
    if path.exists():
        return {"skipped": True}
    start = time.perf_counter()
    engine, data, sweep = case_series(plan)
    rows = micp_rows(plan, sweep)
    found = floor_counts(engine, data, rows, search="auto")
    n_mon = int(np.sum(engine.monitored))
    counts = np.asarray(found.counts)
    seconds = time.perf_counter() - start
    write_json(path, {
        "floor_vvr_pct": 100.0 * float(counts.sum()) / (counts.size * n_mon),
        "steps": int(counts.size), "search": found.search, "description": found.description,
        "steps_with_violation": int((counts > 0).sum()), "seconds": seconds,
    })  # fmt: skip
    return {"seconds": seconds}
