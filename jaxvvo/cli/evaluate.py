"""Online testing of a trained agent on the VVO environment: the sweep's record, the metrics.

``jaxvvo evaluate`` (:func:`jaxvvo.cli.train.evaluate_run`) runs each seed's deterministic policy
through one episode spanning the test split with :func:`agents.rollout`, on an environment made
with ``info_voltages=True`` so that every step's node voltages come back with its ``info``;
:func:`sweep_record` shapes that rollout into the evaluation record. The paper's metrics (Tables
III-V: loss mean and std, VVR Eq. 22, voltage extremes) are computed by
:func:`jaxvvo.metrics.summarize` from the voltages themselves, as for the MICP baseline:
:func:`metrics_rows` gives one row per seed and one over all seeds' steps. The figures are in
:mod:`jaxvvo.cli.plots`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from jaxvvo.metrics import summarize, vvr_from_counts

__all__ = ["adversary_rows", "metrics_rows", "record_frame", "sweep_record"]


def sweep_record(record: dict) -> dict:
    """The evaluation record of one seed's :func:`agents.rollout` (host arrays ``[T, ...]``).

    Entries, in name order (the order of a pytree's dict): ``caps``, ``info/<name>`` for every
    scalar ``info`` entry, ``obs``, ``q``, ``reward``, ``taps`` and ``vpu`` (node voltages, pu,
    the rollout's ``info/vpu``). The rollout's ``terminated`` and ``truncated`` are left out:
    the sweep is one episode, without resets.
    """
    r = {k: v for k, v in record.items() if k not in ("terminated", "truncated")}
    r["vpu"] = r.pop("info/vpu")
    return {k: np.asarray(r[k]) for k in sorted(r)}


def metrics_rows(records, monitored, *, name: str, seconds_per_step: float, v_min, v_max):
    """One :class:`jaxvvo.metrics.MetricsRow` per seed (``records`` a list of sweep records) and
    one over every seed's steps pooled, with the seeds' spread of loss and VVR as extra columns."""
    lim = {"v_min": float(v_min), "v_max": float(v_max)}

    def per_step(n):  # summarize reads one number as the total over all steps
        return np.full(n, float(seconds_per_step))

    rows = [
        summarize(f"{name} seed {i}", r["info/p_loss_kw"], r["vpu"], monitored,
                  per_step(len(r["reward"])), **lim)
        for i, r in enumerate(records)
    ]  # fmt: skip
    pooled = summarize(
        f"{name} (all seeds)",
        np.concatenate([r["info/p_loss_kw"] for r in records]),
        np.concatenate([r["vpu"] for r in records]),
        monitored,
        per_step(sum(len(r["reward"]) for r in records)),
        **lim,
        seeds=len(records),
        vvr_pct_std=float(np.std([r.vvr_pct for r in rows])),
        loss_mean_mw_std=float(np.std([r.loss_mean_mw for r in rows])),
    )
    return [*rows, pooled]


def record_frame(records):
    """Every seed's sweep as one tidy DataFrame (seed, step, actions, reward, ``info``)."""
    frames = []
    for seed, r in enumerate(records):
        cols = {"seed": np.full(len(r["reward"]), seed), "step": np.arange(len(r["reward"]))}
        for name, value in r.items():
            if name in ("obs", "vpu"):
                continue
            value = np.asarray(value)
            if value.ndim == 1:
                cols[name] = value
            else:
                cols.update({f"{name}.{j}": value[:, j] for j in range(value.shape[1])})
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True)


def adversary_rows(found, records, monitored, *, name: str, steps: int, restarts: int,
                   shrink: float) -> pd.DataFrame:  # fmt: skip
    """``metrics_<split>_adversary.csv``: one row per seed and one pooled.

    Columns: ``name``, ``vvr_pct`` (Eq. 22 of the sweep at the actual injections, the
    environment's power flow), ``vvr_worst_pct`` (the same with every step's count the worst
    of the actual one and the attack's, :func:`jaxvvo.env.adversary.worst_case`),
    ``failed_solves`` (the attack's solves that did not converge), ``steps``, ``restarts``,
    ``shrink`` (the attack's options), ``n_steps`` (half-hours).

    Args:
      found: per seed, the attack's host ``AttackResult`` of ``[T]``.
      records: per seed, the sweep record (its ``info/n_violations``).
    """
    n_mon = int(np.sum(monitored))
    opts = {"steps": steps, "restarts": restarts, "shrink": shrink}

    def row(label, actual, worst, failed):
        return {"name": label, "vvr_pct": vvr_from_counts(actual, n_mon),
                "vvr_worst_pct": vvr_from_counts(worst, n_mon), "failed_solves": int(failed),
                **opts, "n_steps": int(np.size(actual))}  # fmt: skip

    rows, actual_all, worst_all, failed_all = [], [], [], 0
    for i, (f, r) in enumerate(zip(found, records, strict=True)):
        actual = np.asarray(r["info/n_violations"])
        worst = np.maximum(actual, np.asarray(f.n_violations))
        failed = int(np.sum(f.n_failed))
        rows.append(row(f"{name} seed {i}", actual, worst, failed))
        actual_all.append(actual)
        worst_all.append(worst)
        failed_all += failed
    rows.append(row(f"{name} (all seeds)", np.concatenate(actual_all),
                    np.concatenate(worst_all), failed_all))  # fmt: skip
    return pd.DataFrame(rows)
