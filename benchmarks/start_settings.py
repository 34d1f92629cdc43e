"""How much the settings in force matter on a feeder: the environment against the historical
controllers, and the violations of holding each kind of episode start.

Usage::

    python benchmarks/start_settings.py CASE [--history DATASET.parquet] [--rows 64]
        [--episodes 8] [--json]

Two tables, on the case's default data (:func:`jaxvvo.data.build_case_series`):

1. **The environment against the dataset**: on ``--rows`` random half-hours of the history split,
   the environment's own power flow at the controllers' settled settings, the dataset's loads
   and no inverter Q, beside the dataset's OpenDSS solution (violated phases per step, loss,
   extreme voltages). Equal numbers say the learners train on the physics the controllers ran.
2. **Holding the start**: ``--episodes`` training episodes from each kind of start
   (:data:`jaxvvo.env.EPISODE_STARTS`), every setting held at its start and no inverter Q, for
   one day: violated phases at the first step and per step over the day, beside the
   controllers' per step on the history split. A start far above the controllers' level at the
   first step is one a policy must move away from at once.

``--history``: a dataset from ``jaxvvo dataset CASE --split history`` (built here otherwise,
which takes minutes on a large feeder). ``--json`` ends with one JSON line of both tables.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

# the checkout under test, ahead of benchmarks/ (whose agents.py would shadow the package)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from jaxvvo.data import build_case_series
from jaxvvo.env import (
    EPISODE_STARTS,
    VVOAction,
    history_transitions,
    make_costs,
    make_env,
    make_params,
    read_dataset,
    settings_before,
    split_rows,
    start_settings,
)
from jaxvvo.env.core import EnvState
from jaxvvo.env.history import historical_dataset
from jaxvvo.grid import powerflow_network
from jaxvvo.grid.opendss import OpenDSSCase


def against_dataset(env, engine, data, frame, net, costs, n_rows: int, seed: int = 0) -> dict:
    """Table 1 (see the module docstring)."""
    total = len(np.asarray(data.time))
    taps_prev, caps_prev = settings_before(frame, engine, total)
    a, b = split_rows(data, "history")
    params = make_params(
        env, engine, data, split=(a, b), observe="actual", costs=costs, network=net,
        taps_prev=taps_prev, caps_prev=caps_prev, need_starts=False,
    )  # fmt: skip
    batch, _ = history_transitions(env, engine, data, frame, split="history", costs=costs)
    first = max(a - 1, 0)  # the series' row 0 is the history split's row before its first
    n = min(n_rows, batch.obs.shape[0])
    pick = np.sort(np.random.default_rng(seed).choice(batch.obs.shape[0], n, replace=False))
    local = pick + 1
    s = params.series
    g = len(engine.pvs)
    cdtype = jnp.complex64 if s.pv_kw.dtype == jnp.float32 else jnp.complex128

    def one(t, taps_now, caps_now, taps, caps):
        state = EnvState(t, jnp.int32(0), taps_now, caps_now, jnp.zeros(g, s.pv_kw.dtype),
                         jnp.zeros(len(engine.nodes), cdtype))  # fmt: skip
        action = VVOAction(taps, caps, jnp.zeros(g))
        _, _, _, _, _, info = env.step(jax.random.key(0), state, action, params)
        return info["n_violations"], info["p_loss_kw"], info["v_min"], info["v_max"]

    sub = frame.set_index("row").loc[local + first]
    act = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[pick], batch.action)
    nv, loss, vmin, vmax = jax.jit(jax.vmap(one))(
        jnp.asarray(local, jnp.int32), s.taps_prev[local], s.caps_prev[local], act.taps, act.caps
    )
    env_row = {"violations": nv.mean(), "loss_kw": loss.mean(), "v_min": vmin.min(),
               "v_max": vmax.max()}  # fmt: skip
    data_row = {"violations": sub["n_violations"].mean(), "loss_kw": sub["p_loss_kw"].mean(),
                "v_min": sub["v_min"].min(), "v_max": sub["v_max"].max()}  # fmt: skip
    return {
        "rows": int(n),
        "env": {k: float(v) for k, v in env_row.items()},
        "dataset": {k: float(v) for k, v in data_row.items()},
        "max_abs_violation_difference": int(np.abs(np.asarray(nv) - sub["n_violations"]).max()),
    }


def holding_starts(env, engine, data, frame, net, costs, episodes: int, seed: int = 0) -> dict:
    """Table 2 (see the module docstring)."""
    out = {}
    for kind in EPISODE_STARTS:
        taps_prev, caps_prev = start_settings(kind, engine, data, frame, seed=seed)
        params = make_params(
            env, engine, data, split="train", observe="actual", costs=costs, network=net,
            taps_prev=taps_prev, caps_prev=caps_prev,
        )  # fmt: skip

        def day(key, params=params):
            _, state = env.reset(key, params)
            hold = VVOAction(state.taps, state.caps, jnp.zeros(len(engine.pvs)))

            def body(state, k):
                _, state, _, _, _, info = env.step(k, state, hold, params)
                return state, info["n_violations"]

            _, nv = jax.lax.scan(body, state, jax.random.split(key, env.episode_length))
            return nv

        keys = jax.random.split(jax.random.key(seed), episodes)
        nv = np.asarray(jax.jit(jax.vmap(day))(keys))
        out[kind] = {"first_step": float(nv[:, 0].mean()), "per_step": float(nv.mean())}
    out["controllers (history)"] = {"first_step": None,
                                    "per_step": float(frame["n_violations"].mean())}  # fmt: skip
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("case")
    ap.add_argument("--history", help="historical dataset parquet (jaxvvo dataset CASE)")
    ap.add_argument("--rows", type=int, default=64)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    engine = OpenDSSCase(args.case)
    data = build_case_series(engine, progress=False)
    if args.history:
        frame = read_dataset(args.history)
    else:
        frame = historical_dataset(engine, data, rows=split_rows(data, "history"))
    net = powerflow_network(engine)
    costs = make_costs(v_min=engine.case.v_min, v_max=engine.case.v_max)
    env = make_env(engine)
    n_mon = int(np.sum(engine.monitored))
    first = against_dataset(env, engine, data, frame, net, costs, args.rows)
    print(f"{engine.case.name}: {n_mon} monitored phases; {first['rows']} history half-hours")
    print("| physics | violated phases per step | loss (kW) | V min (pu) | V max (pu) |")
    print("| --- | --- | --- | --- | --- |")
    for name in ("env", "dataset"):
        r = first[name]
        print(f"| {name} | {r['violations']:.2f} | {r['loss_kw']:.2f} | {r['v_min']:.4f} | "
              f"{r['v_max']:.4f} |")  # fmt: skip
    second = holding_starts(env, engine, data, frame, net, costs, args.episodes)
    print(f"\n{args.episodes} training days from each start, every setting held")
    print("| start | violated phases, first step | per step over the day |")
    print("| --- | --- | --- |")
    for kind, r in second.items():
        head = "-" if r["first_step"] is None else f"{r['first_step']:.1f}"
        print(f"| {kind} | {head} | {r['per_step']:.1f} |")
    if args.json:
        print(json.dumps({"case": engine.case.name, "against_dataset": first, "holding": second}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
