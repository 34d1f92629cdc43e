"""Environment steps per second: the vmapped JAX environment against its OpenDSS twin.

For each feeder, the OpenDSS twin (:class:`jaxvvo.env.twin.OpenDSSVVOEnv`: the same pre- and
post-physics code, OpenDSS at Tolerance=1e-10 as the physics) steps random actions one at a
time; the functional environment (:class:`jaxvvo.env.VVOEnv`, the JAX power flow) steps the
same kind of actions for 1 to 4096 environments at once, ``--steps`` steps inside one jitted
``lax.scan`` (dispatch amortised, as in training). Bare OpenDSS solves (controls off, at the
engine's default Tolerance=1e-4, loads set per element: what PowerGym-style environments pay)
are timed too, for reference. Ratios are steps per second over the twin's, measured in the same
run. Load and PV are :func:`jaxvvo.data.synthetic_series` (speed does not depend on the
data). Batches stop growing once one call takes longer than ``--budget`` seconds.

    python benchmarks/env.py --feeders ieee13 ieee123 ieee8500 --json

``--json`` ends the output with one line ``{feeder: {"best_ratio": r, "steps_per_s": x, ...}}``.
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
from jaxvvo.env.twin import OpenDSSVVOEnv
from jaxvvo.grid import powerflow_network
from jaxvvo.grid.opendss import OpenDSSCase


def _time(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def time_twin(engine, data, n_steps: int) -> dict:
    twin = OpenDSSVVOEnv(engine, data, split="all", observe="actual")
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
        engine.dss.Text.Command(f"Set Tolerance={engine.tolerance}")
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
    env = make_env(engine)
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
    args = parser.parse_args(argv)
    if args.x64:
        jax.config.update("jax_enable_x64", True)  # before any array: none is made at import

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; float64: "
          f"{jax.config.jax_enable_x64}")  # fmt: skip
    summary = {}
    for feeder in args.feeders:
        engine = OpenDSSCase(feeder)
        data = synthetic_series(engine, days=4)
        twin_steps = args.twin_steps if len(engine.nodes) < 2000 else max(args.twin_steps // 10, 10)
        twin = time_twin(engine, data, twin_steps)
        print(f"{feeder}: OpenDSS twin {twin['twin_steps_per_s']:.0f} steps/s "
              f"({1e3 / twin['twin_steps_per_s']:.2f} ms/step); bare OpenDSS solve "
              f"{twin['opendss_ms_per_solve']:.2f} ms", flush=True)  # fmt: skip
        entry = {**twin}
        if not args.twin_only:
            sur = time_surrogate(engine, data, args.batches, args.steps, args.budget)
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
