"""The historical controllers' worst-case VVR inside the uncertainty set, by the evaluation attack.

    python benchmarks/worst_case.py CASE [--split test] [--shrink 1.0 0.5] [--steps 20]
                                         [--restarts 4] [--history FILE] [--rows N]
                                         [--every N]

The case's default data (:func:`jaxvvo.data.build_case_series`), the historical controllers'
settled taps and capacitor states of every half-hour of the split (the historical dataset,
``--history`` parquet from ``jaxvvo dataset CASE`` or run here with OpenDSS; no inverter Q: the
controllers have none), and the evaluation's attack of ``jaxvvo evaluate --adversary pgd``
(:func:`jaxvvo.env.adversary.worst_case`) on the JAX power flow in float64, each half-hour's
settings held. Prints, per budget ``shrink``, the VVR (Eq. 22) of OpenDSS's own solution, that
of the JAX power flow at the actual injections (one tap per regulator group: a group whose
per-phase controllers left its units apart is solved at its first unit's tap) and the
worst-case VVR, so that the controllers are judged by the attack that judges the learners.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

jax.config.update("jax_enable_x64", True)

from jaxvvo.data import build_case_series  # noqa: E402
from jaxvvo.env import historical_dataset, read_dataset, split_rows  # noqa: E402
from jaxvvo.env.adversary import Decision, make_adversary, worst_case  # noqa: E402
from jaxvvo.env.environment import surrogate_physics  # noqa: E402
from jaxvvo.env.uncertainty import flat, uncertainty_set  # noqa: E402
from jaxvvo.grid.opendss import OpenDSSCase  # noqa: E402
from jaxvvo.metrics import vvr_from_counts  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("case")
    parser.add_argument("--split", default="test")
    parser.add_argument("--shrink", type=float, nargs="+", default=[1.0, 0.5])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--history", help="historical dataset parquet (jaxvvo dataset CASE)")
    parser.add_argument("--rows", type=int, help="only the split's first N half-hours")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--every", type=int, default=1, help="attack every N-th half-hour (evaluate's subset)"
    )
    args = parser.parse_args(argv)

    engine = OpenDSSCase(args.case)
    data = build_case_series(engine, progress=False)
    a, b = split_rows(data, args.split)
    if args.rows:
        b = min(b, a + args.rows)
    if args.history:
        frame = read_dataset(args.history)
        frame = frame[(frame["row"] >= a) & (frame["row"] < b)]
    else:
        frame = historical_dataset(engine, data, rows=(a, b), progress=False)
    case = engine.case
    taps = frame[[f"tap.{g.name.lower()}" for g in case.regulators]].to_numpy(np.int32)
    caps = frame[[f"cap.{c.name.lower()}" for c in case.capacitors]].to_numpy(np.int32)
    rows = frame["row"].to_numpy()
    keep = slice(None, None, args.every)
    taps, caps, rows = taps[keep], caps[keep], rows[keep]
    frame = frame.iloc[keep]
    n_mon = int(np.sum(engine.monitored))
    kva = jnp.asarray([pv.kva_rated for pv in case.pvs])
    g = len(case.pvs)
    d = Decision(jnp.asarray(taps), jnp.asarray(caps), jnp.zeros((len(rows), g)),
                 jnp.broadcast_to(kva, (len(rows), g)))  # fmt: skip
    x = flat(*(jnp.asarray(np.asarray(getattr(data, k))[rows]) for k in
               ("load_kw", "load_kvar", "pv_kw")))  # fmt: skip
    physics, net = surrogate_physics(engine)
    adv = make_adversary(physics, engine.monitored, n_loads=len(engine.loads))
    limits = (jnp.asarray(case.v_min), jnp.asarray(case.v_max))
    opendss = vvr_from_counts(frame["n_violations"].to_numpy(), n_mon)
    actual = jax.jit(jax.vmap(lambda xi, di: adv.evaluate(net, xi, di, limits)))(x, d)
    print(f"{case.name}, {args.split} rows [{a}, {b}), historical controllers; attack: "
          f"{args.steps} pgd steps, {args.restarts} random starts, corners, forecast, "
          "actual")  # fmt: skip
    print(f"{'shrink':>7}{'vvr_opendss_pct':>17}{'vvr_pct':>10}{'vvr_worst_pct':>15}"
          f"{'failed_solves':>15}{'seconds':>9}")  # fmt: skip
    opts = {"steps": args.steps, "restarts": args.restarts}
    for shrink in args.shrink:
        boxes = uncertainty_set(data, (a, b), shrink=shrink)
        boxes = jax.tree_util.tree_map(lambda v: v[rows - a], boxes)
        t0 = time.perf_counter()
        run = jax.jit(
            lambda k, boxes=boxes: worst_case(adv, net, d, boxes, x, limits, k, **opts)
        )
        found = jax.device_get(run(jax.random.PRNGKey(args.seed)))
        worst = np.maximum(np.asarray(found.n_violations), np.asarray(actual.n_violations))
        print(f"{shrink:>7.2f}{opendss:>17.3f}"
              f"{vvr_from_counts(np.asarray(actual.n_violations), n_mon):>10.3f}"
              f"{vvr_from_counts(worst, n_mon):>15.3f}{int(np.sum(found.n_failed)):>15d}"
              f"{time.perf_counter() - t0:>9.0f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
