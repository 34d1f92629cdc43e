"""How low can the VVR of a split go? A grid-search floor and the case's own controllers.

For every test half-hour the JAX power flow (float32, vmapped) solves a grid of actions: every tap
position, every capacitor combination, and inverter Q fractions in {-1, 0, 1} (the first inverter
on its own, the others together). The fewest violated monitored phases over the grid, summed over
the split, gives an upper bound on the smallest VVR (Eq. 22) any policy can reach on that data;
the historical controllers (OpenDSS RegControl/CapControl, :mod:`jaxvvo.env.history`) give the
utility's own. The grid grows as 33^R 4^C: meant for the 13-bus case (1188 actions per step).

    JAXVVO_FEEDERS=... python benchmarks/vvr_floor.py ieee13 [--split test] [--json]
        [--loads NAME]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

# the checkout under test, ahead of benchmarks/ (whose conformal.py would shadow the package)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from jaxvvo.data import DEFAULT_LOADS, LOAD_PRESETS, build_case_series
from jaxvvo.env import split_rows, surrogate_physics
from jaxvvo.env.history import baseline_metrics, historical_dataset
from jaxvvo.env.spaces import inverter_kvar
from jaxvvo.grid.opendss import OpenDSSCase, Scenario
from jaxvvo.metrics import violation_counts, vvr_from_counts


def action_grid(case) -> jnp.ndarray:
    """[A, R + C + G] every tap and capacitor setting with inverter Q in {-1, 0, 1} (the
    first inverter on its own, the others together)."""
    R, C, G = len(case.regulators), len(case.capacitors), len(case.pvs)
    levels = (-1.0, 0.0, 1.0)
    qs = [(q0, *([q1] * (G - 1))) for q0 in levels for q1 in (levels if G > 1 else (0.0,))]
    grid = [
        (*taps, *caps, *(q if G else ()))
        for taps in itertools.product(range(case.taps.positions), repeat=R)
        for caps in itertools.product((0, 1), repeat=C)
        for q in (qs if G else qs[:1])
    ]
    return jnp.asarray(grid, jnp.float32)


def floor_counts(engine, data, rows, grid) -> np.ndarray:
    """[len(rows)] the fewest violated monitored phases over ``grid`` at each row (float32)."""
    case = engine.case
    mon = np.asarray(engine.monitored, bool)
    f32 = jnp.float32
    load_kw, load_kvar = jnp.asarray(data.load_kw, f32), jnp.asarray(data.load_kvar, f32)
    pv_kw = jnp.asarray(data.pv_kw, f32)
    kva = jnp.asarray([pv.kva_rated for pv in case.pvs], f32)
    R, C = len(case.regulators), len(case.capacitors)
    physics, net = surrogate_physics(engine)

    def violations(row, g):
        q = g[R + C :]
        s = Scenario(
            load_kw[row], load_kvar[row], pv_kw[row], inverter_kvar(q, pv_kw[row], kva),
            g[:R].astype(jnp.int32), g[R : R + C].astype(jnp.int32),
        )  # fmt: skip
        r = physics(net, s)
        n = violation_counts(r.vpu, mon, v_min=case.v_min, v_max=case.v_max)
        return jnp.where(r.converged, n, mon.sum())

    best_of = jax.jit(lambda row: jax.vmap(violations, in_axes=(None, 0))(row, grid).min())
    return np.array([int(best_of(r)) for r in rows])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("case", nargs="?", default="ieee13")
    p.add_argument("--split", default="test")
    p.add_argument("--json", action="store_true")
    p.add_argument("--loads", choices=list(LOAD_PRESETS), help="load construction (default "
                   "the data's default)")  # fmt: skip
    args = p.parse_args(argv)

    engine = OpenDSSCase(args.case)
    case = engine.case
    data = build_case_series(engine, loads=args.loads)
    a, b = split_rows(data, args.split)
    mon = np.asarray(engine.monitored, bool)
    t0 = time.perf_counter()
    hist = baseline_metrics(historical_dataset(engine, data, rows=(a, b), progress=False))
    t_hist = time.perf_counter() - t0

    grid = action_grid(case)
    t0 = time.perf_counter()
    best = floor_counts(engine, data, range(a, b), grid)
    t_grid = time.perf_counter() - t0
    out = {
        "case": case.name,
        "split": args.split,
        "loads": args.loads or DEFAULT_LOADS,
        "half_hours": int(b - a),
        "grid_actions": int(grid.shape[0]),
        "floor_vvr_pct": vvr_from_counts(best, int(mon.sum())),
        "floor_steps_with_violation": int((best > 0).sum()),
        "historical_vvr_pct": float(hist["vvr"]),
        "historical_loss_mw_mean": float(hist["loss_mw_mean"]),
        "historical_v_min": float(hist["v_min"]),
        "historical_v_max": float(hist["v_max"]),
        "seconds": {"historical": round(t_hist, 1), "grid": round(t_grid, 1)},
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
