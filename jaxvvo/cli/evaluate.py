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

from jaxvvo.metrics import summarize

__all__ = ["metrics_rows", "record_frame", "sweep_record"]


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
