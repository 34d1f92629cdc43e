"""Environment steps per second: the vmapped JAX environment against its OpenDSS twin.

For each feeder, the OpenDSS twin (:class:`jaxvvo.env.twin.OpenDSSVVOEnv`: the same pre- and
post-physics code, OpenDSS as the physics, starting each solve from its previous solution)
steps random actions one at a time; the functional environment (:class:`jaxvvo.env.VVOEnv`,
the JAX power flow, warm-started from the previous half-hour's voltages) steps the same kind
of actions for 1 to 4096 environments at once, ``--steps`` steps inside one jitted
``lax.scan`` (dispatch amortised, as in training). The twin runs at equal accuracy: the
loosest OpenDSS tolerance of a 1-2-5 grid whose worst voltage error (against OpenDSS at
1e-12, over random actions on the series' half-hours) is at most the surrogate's
(``--twin-tol`` to fix it). Bare OpenDSS solves (controls off, Tolerance=1e-4, loads set per
element: what PowerGym-style environments pay) are timed too, for reference. Ratios are steps
per second over the twin's, measured in the same run. Load and PV are
:func:`jaxvvo.data.synthetic_series` (speed does not depend on the data). Batches stop growing
once one call takes longer than ``--budget`` seconds.

    python benchmarks/env.py --feeders ieee13 ieee123 ieee8500 --json
    python benchmarks/env.py --quick --json      # a run under two minutes, the same JSON

``--json`` ends the output with one line ``{feeder: {"best_ratio": r, "steps_per_s": x,
"twin_tolerance": t, "surrogate_err_pu": e, ...}}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout under test

from jaxvvo.data import synthetic_series
from jaxvvo.env import VVOAction, make_env, make_params
from jaxvvo.env.core import pre_physics
from jaxvvo.env.twin import OpenDSSVVOEnv
from jaxvvo.grid import powerflow_network
from jaxvvo.grid.opendss import OpenDSSCase, Scenario

#: OpenDSS tolerances tried for the twin, loosest first (benchmarks/powerflow.py's grid).
TOLERANCES = (1e-4, 5e-5, 2e-5, 1e-5, 5e-6, 2e-6, 1e-6, 5e-7, 2e-7, 1e-7, 5e-8, 2e-8, 1e-8, 1e-9)
#: --quick: per feeder (batches, twin steps), and the rollout length.
QUICK = {"ieee13": ([64, 1024], 40), "ieee123": ([16, 256], 20), "ieee8500": ([4], 4)}
QUICK_STEPS = 8


def _time(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _random_actions(spec, rng, n):
    return VVOAction(
        taps=jnp.asarray(rng.integers(0, 33, (n, spec.n_regulators)), jnp.int32),
        caps=jnp.asarray(rng.integers(0, 2, (n, spec.n_capacitors)), jnp.int32),
        q=jnp.asarray(rng.uniform(-1, 1, (n, spec.n_inverters)), jnp.float32),
    )


def _host(x):
    x = np.asarray(x)
    return x.astype(np.float64) if x.dtype.kind == "f" else x


def equal_accuracy(engine, data, n: int) -> dict:
    """The surrogate environment's worst voltage error (pu) on ``n`` consecutive half-hours
    with random actions, each solve warm-started from the one before, against OpenDSS at
    1e-12; and the loosest twin tolerance of :data:`TOLERANCES` whose error is at most that."""
    env = make_env(engine, warm_start=True)
    net = powerflow_network(engine)
    params = make_params(env, engine, data, split="all", observe="actual", network=net)
    _, state = env.reset(jax.random.key(0), params)
    acts = _random_actions(env.spec, np.random.default_rng(7), n)
    pre = jax.jit(lambda st, a: pre_physics(env, params, st, a))
    scenarios, vpu = [], []
    for k in range(n):
        a = jax.tree_util.tree_map(lambda x, k=k: x[k], acts)
        sc = pre(state, a)
        scenarios.append(Scenario(*(_host(x) for x in sc)))
        physics = env.physics(net, sc, state.voltages)
        vpu.append(np.asarray(physics.vpu, np.float64))
        # the next half-hour, from this one's voltages (all the physics reads of the state)
        state = state._replace(t=state.t + 1, voltages=physics.voltages)
    old = engine.tolerance
    engine.dss.Text.Command("Set Tolerance=1e-12")
    refs = [engine.solve(s).vpu for s in scenarios]
    err = max(float(np.max(np.abs(v - r))) for v, r in zip(vpu, refs, strict=True))
    pick, pick_err = TOLERANCES[-1], None
    for tol in TOLERANCES:
        engine.dss.Text.Command(f"Set Tolerance={tol:g}")
        e = max(
            float(np.max(np.abs(engine.solve(s).vpu - r)))
            for s, r in zip(scenarios, refs, strict=True)
        )
        pick, pick_err = tol, e
        if e <= err:
            break
    engine.dss.Text.Command(f"Set Tolerance={old:g}")
    return {"surrogate_err_pu": err, "twin_tolerance": pick, "twin_err_pu": pick_err}


def time_twin(engine, data, n_steps: int, tolerance: float) -> dict:
    old = engine.tolerance
    twin = OpenDSSVVOEnv(engine, data, split="all", observe="actual", tolerance=tolerance)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (n_steps + 5, twin.action_space.shape[0])).astype(np.float32)
    twin.reset(seed=0)
    for a in actions[:5]:  # compile the jitted pieces
        twin.step(a)

    def run():
        twin.reset(seed=1)
        for a in actions[5:]:
            _, _, _, truncated, _ = twin.step(a)
            if truncated:
                twin.reset()

    seconds = _time(run, 2)
    base = engine.default_scenario()
    engine.dss.Text.Command("Set Tolerance=0.0001")
    try:
        solves = min(20, n_steps)
        scenarios = [
            base._replace(load_kw=data.load_kw[i], load_kvar=data.load_kvar[i])
            for i in range(solves)
        ]
        bare = _time(lambda: [engine.solve(s) for s in scenarios], 2) / solves
    finally:
        engine.dss.Text.Command(f"Set Tolerance={old:g}")
        engine.tolerance = old
    return {"twin_steps_per_s": n_steps / seconds, "opendss_ms_per_solve": 1e3 * bare}


def _time_batch(env, params, b: int, n_steps: int) -> dict:
    spec = env.spec
    keys = jax.random.split(jax.random.key(0), b)
    _, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    rng = np.random.default_rng(b)
    actions = VVOAction(
        taps=jnp.asarray(rng.integers(0, 33, (n_steps, b, spec.n_regulators)), jnp.int32),
        caps=jnp.asarray(rng.integers(0, 2, (n_steps, b, spec.n_capacitors)), jnp.int32),
        q=jnp.asarray(rng.uniform(-1, 1, (n_steps, b, spec.n_inverters))),
    )
    vstep = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def body(carry, a):
        state, keys = carry
        keys = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
        _, state, reward, _, _, info = vstep(keys, state, a, params)
        return (state, keys), (reward, info["converged"])

    rollout = jax.jit(lambda state, actions, keys: jax.lax.scan(body, (state, keys), actions)[1])
    start = time.perf_counter()
    jax.block_until_ready(rollout(state, actions, keys))
    compile_s = time.perf_counter() - start
    seconds = _time(lambda: jax.block_until_ready(rollout(state, actions, keys)), 2)
    rewards, ok = rollout(state, actions, keys)
    return {
        "steps_per_s": b * n_steps / seconds,
        "seconds": seconds,
        "compile_s": compile_s,
        "converged": float(np.mean(np.asarray(ok))),
        "finite": bool(np.all(np.isfinite(np.asarray(rewards)))),
    }


def time_surrogate(engine, data, batches, n_steps: int, budget: float) -> dict:
    env = make_env(engine, warm_start=True)
    net = powerflow_network(engine)
    params = make_params(env, engine, data, split="all", observe="actual", network=net)
    out = {}
    for b in batches:
        r = out[b] = _time_batch(env, params, b, n_steps)
        print(
            f"    batch {b:5d}: {r['steps_per_s']:12.0f} steps/s "
            f"(compile {r['compile_s']:.1f} s, converged {r['converged']:.3f})",
            flush=True,
        )
        if r["seconds"] > budget:
            break
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--feeders", nargs="+", default=["ieee13", "ieee123", "ieee8500"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 4, 16, 64, 256, 1024, 4096])
    parser.add_argument("--steps", type=int, default=48, help="steps per timed rollout")
    parser.add_argument("--twin-steps", type=int, default=200, help="twin steps timed")
    parser.add_argument("--budget", type=float, default=30.0, help="seconds per call to stop at")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")
    parser.add_argument("--twin-only", action="store_true", help="time the OpenDSS side only")
    parser.add_argument("--x64", action="store_true", help="run JAX in float64")
    parser.add_argument(
        "--twin-tol",
        type=float,
        default=0.0,
        help="the twin's OpenDSS tolerance (0: equal accuracy)",
    )
    parser.add_argument(
        "--quick", action="store_true", help="a run under two minutes (fewer batches and steps)"
    )
    args = parser.parse_args(argv)
    if args.x64:
        jax.config.update("jax_enable_x64", True)  # before any array: none is made at import

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; float64: "
          f"{jax.config.jax_enable_x64}")  # fmt: skip
    summary = {}
    for feeder in args.feeders:
        engine = OpenDSSCase(feeder)
        data = synthetic_series(engine, days=4 if not args.quick else 3)
        big = len(engine.nodes) >= 2000
        twin_steps = args.twin_steps if not big else max(args.twin_steps // 10, 10)
        batches, steps, budget = args.batches, args.steps, args.budget
        if args.quick:
            batches, twin_steps = QUICK.get(feeder, ([1, 16], 10))
            steps, budget = QUICK_STEPS, min(budget, 5.0)
        acc = (
            {"surrogate_err_pu": None, "twin_tolerance": args.twin_tol, "twin_err_pu": None}
            if args.twin_tol
            else equal_accuracy(engine, data, 4 if big or args.quick else 12)
        )
        twin = time_twin(engine, data, twin_steps, acc["twin_tolerance"])
        err = "" if acc["surrogate_err_pu"] is None else (
            f" (surrogate's error {acc['surrogate_err_pu']:.1e} pu, the twin's "
            f"{acc['twin_err_pu']:.1e} pu)"
        )  # fmt: skip
        print(f"{feeder}: OpenDSS twin at Tolerance={acc['twin_tolerance']:g}{err}: "
              f"{twin['twin_steps_per_s']:.0f} steps/s "
              f"({1e3 / twin['twin_steps_per_s']:.2f} ms/step); bare OpenDSS solve "
              f"{twin['opendss_ms_per_solve']:.2f} ms", flush=True)  # fmt: skip
        entry = {**twin, **acc}
        if not args.twin_only:
            sur = time_surrogate(engine, data, batches, steps, budget)
            best_b = max(sur, key=lambda b: sur[b]["steps_per_s"])
            entry.update(
                best_ratio=sur[best_b]["steps_per_s"] / twin["twin_steps_per_s"],
                steps_per_s=sur[best_b]["steps_per_s"],
                best_batch=best_b,
                batches={str(b): v for b, v in sur.items()},
            )
            print(f"{feeder}: best {entry['steps_per_s']:.0f} steps/s at batch {best_b}: "
                  f"{entry['best_ratio']:.1f}x the twin", flush=True)  # fmt: skip
        summary[feeder] = entry
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
