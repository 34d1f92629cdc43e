"""Agent speed: one update at batch 64, and a training step with 1 and 4 seeds vmapped.

    python benchmarks/agents.py [--algos ddpg sac dqn robust_ddpg] [--steps 500] [--json]
                                [--devices 1 2]

For each algorithm, on the 13-bus case's sizes (observation of the environment, plain or robust
for robust DDPG; one regulator, two capacitors, three inverters):

- ``update_us``: one ``agent.update`` on a minibatch of 64 (a ``lax.scan`` of updates);
- ``step_us[S]``: one iteration of Algorithm 1 inside the training chunk (act, environment step,
  buffer push, update) with ``S`` seeds vmapped, per iteration (not per seed);
- ``seeds4_over_1``: ``step_us[4] / step_us[1]`` (the goal is below 2);
- ``full_run_s``: a full 13-bus training of one seed extrapolated from ``step_us[1]``: 19,354
  steps plus 500 pre-training updates, compilation excluded (the goal is below 120 s).

With ``--devices D ...`` (host devices on a CPU, made before JAX starts) each training step is
also timed with the seeds sharded over ``D`` devices (:mod:`agents.sharding`), 1 and 4 seeds,
beside the unsharded path in the same process, the configurations timed in turn (round-robin
over the repeats, so that a shared machine's load drifts over all alike): a second table and,
with ``--json``, a last line ``{"devices": {"D": {ALGO: {"step_ms_1_seed", "step_ms_4_seeds",
"cores_4_seeds"}}}, "unsharded": {...}}`` (a seed count that does not split over ``D`` devices
is ``null``; ``cores_4_seeds`` is CPU time over wall time).

The environment is the VVO environment with the JAX power flow on synthetic profiles (the
table's ``env`` column says so). Times are wall-clock minima over repeats and also
CPU times (``process_time``, all threads) since this machine is shared; quote the ratios.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents import TrainConfig, Transition, get_config, make_agent, make_trainer  # noqa: E402
from agents.probes import TargetAction, random_transitions  # noqa: E402
from agents.run import vmapped_trainer  # noqa: E402
from agents.sharding import (  # noqa: E402
    configure_devices,
    replicate,
    seed_mesh,
    shard_seeds,
    sharded_trainer,
)
from jaxvvo.data import synthetic_series  # noqa: E402
from jaxvvo.env import make_env, make_params  # noqa: E402
from jaxvvo.grid import powerflow_network  # noqa: E402
from jaxvvo.grid.opendss import OpenDSSCase  # noqa: E402


def _timed(fn, repeats: int):
    jax.block_until_ready(fn())  # compile and warm up
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus)


def _vvo_env(robust: bool):
    """The 13-bus VVO environment with the JAX power flow on synthetic profiles."""
    engine = OpenDSSCase("builtin:ieee13")
    data = synthetic_series(engine, days=30)
    env = make_env(engine, robust=robust)
    net = powerflow_network(engine)
    kw = {"dtype": jnp.float32, "network": net}
    params = make_params(env, engine, data, split="train", observe="actual", **kw)
    return env, params


def _stepper(fns, params, seeds: int, steps: int, mesh=None):
    """A call of ``steps`` training iterations of ``seeds`` seeds with ``fns = (init, _,
    chunk)`` (``mesh``: sharded over it), compiled and warmed up."""
    init, _, chunk = fns
    keys = jax.random.split(jax.random.PRNGKey(3), seeds)
    if mesh is not None:
        keys, params = shard_seeds(keys, mesh), replicate(params, mesh)
    holder = {"s": init(keys, params, None)}

    def run():
        holder["s"], logs = chunk(holder["s"], params, jnp.int32(steps))
        return logs["reward"]

    jax.block_until_ready(run())
    return run


def _interleaved(runs: dict, steps: int, repeats: int) -> dict:
    """``{name: (wall ms per iteration, CPU time / wall time)}``: minima over ``repeats``
    rounds, each round timing every run once, so that a shared machine's load drifts over all
    of them alike. CPU time over wall time is about the cores kept busy."""
    best = {name: (float("inf"), 0.0) for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            w, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(run())
            wall, cpu = time.perf_counter() - w, time.process_time() - c
            if wall < best[name][0]:
                best[name] = (wall, cpu)
    return {name: (1e3 * w / steps, c / w) for name, (w, c) in best.items()}


def bench(algo: str, steps: int, repeats: int, devices=()) -> dict:
    robust = algo == "robust_ddpg"
    env, params = _vvo_env(robust)
    kind = "vvo+powerflow"
    cfg = get_config(algo, "ieee13")
    agent = make_agent(algo, env.action_spec, env.obs_dim, cfg)

    # one update at batch 64, on transitions of the probe's shape
    probe = TargetAction(obs_dim=env.obs_dim)
    data = random_transitions(probe, jax.random.PRNGKey(0), 64)
    batch = Transition(*data)
    state = jax.jit(agent.init)(jax.random.PRNGKey(1))
    keys = jax.random.split(jax.random.PRNGKey(2), steps)
    updates = jax.jit(
        lambda s, ks: jax.lax.scan(lambda s, k: (agent.update(k, s, batch)[0], None), s, ks)[0]
    )
    wall, cpu = _timed(lambda: updates(state, keys), repeats)
    row = {"algo": algo, "env": kind, "obs_dim": env.obs_dim}
    row["update_us"] = 1e6 * wall / steps
    row["update_cpu_us"] = 1e6 * cpu / steps

    trainer = make_trainer(env, agent, cfg, TrainConfig(total_steps=steps, chunk_steps=steps))
    init, _, chunk = vmapped_trainer(trainer)
    for seeds in (1, 4):
        st = init(jax.random.split(jax.random.PRNGKey(3), seeds), params, None)
        holder = {"s": st}

        def run(holder=holder):
            holder["s"], logs = chunk(holder["s"], params, jnp.int32(steps))
            return logs["reward"]

        wall, cpu = _timed(run, repeats)
        row[f"step_us[{seeds}]"] = 1e6 * wall / steps
        row[f"step_cpu_us[{seeds}]"] = 1e6 * cpu / steps
    row["seeds4_over_1"] = row["step_us[4]"] / row["step_us[1]"]
    row["seeds4_over_1_cpu"] = row["step_cpu_us[4]"] / row["step_cpu_us[1]"]
    row["full_run_s"] = (19354 * row["step_us[1]"] + 500 * row["update_us"]) / 1e6
    if devices:
        row.update(_device_times(trainer, params, steps, repeats, devices))
    return row


def _device_times(trainer, params, steps: int, repeats: int, devices) -> dict:
    """``unsharded`` and ``sharded[D]``: ``step_ms_1_seed``, ``step_ms_4_seeds`` (``None``
    where the seeds do not split over ``D`` devices) and ``cores_4_seeds``, timed interleaved."""
    configs = {"unsharded": (vmapped_trainer(trainer), None)}
    for d in devices:
        mesh = seed_mesh(d)
        configs[str(d)] = (sharded_trainer(trainer, mesh), mesh)
    runs = {
        (name, seeds): _stepper(fns, params, seeds, steps, mesh)
        for name, (fns, mesh) in configs.items()
        for seeds in (1, 4)
        if seeds % (1 if mesh is None else mesh.devices.size) == 0
    }
    times = _interleaved(runs, steps, repeats)

    def entry(name):
        one, four = times.get((name, 1)), times[(name, 4)]
        return {
            "step_ms_1_seed": None if one is None else one[0],
            "step_ms_4_seeds": four[0],
            "cores_4_seeds": four[1],
        }

    return {
        "unsharded": entry("unsharded"),
        "sharded": {str(d): entry(str(d)) for d in devices},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algos", nargs="+", default=["robust_ddpg", "ddpg", "sac", "dqn"])
    parser.add_argument("--steps", type=int, default=500, help="updates/steps per timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="end with one JSON object")
    parser.add_argument(
        "--devices", type=int, nargs="+", default=[], help="also time the seeds sharded over D "
        "devices, for each D (host devices on a CPU)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.devices:
        configure_devices(devices=max(args.devices))  # before JAX starts its backend
    rows = [bench(a, args.steps, args.repeats, tuple(args.devices)) for a in args.algos]
    cols = [
        ("algo", "{}"), ("env", "{}"), ("obs_dim", "{}"), ("update_us", "{:.0f}"),
        ("step_us[1]", "{:.0f}"), ("step_us[4]", "{:.0f}"), ("seeds4_over_1", "{:.2f}"),
        ("seeds4_over_1_cpu", "{:.2f}"), ("full_run_s", "{:.1f}"),
    ]  # fmt: skip
    print(" | ".join(c for c, _ in cols))
    print(" | ".join("---" for _ in cols))
    for r in rows:
        print(" | ".join(f.format(r[c]) for c, f in cols))
    if args.devices:
        _device_table(rows, args.devices)
    if args.json:
        print(json.dumps({r["algo"]: r for r in rows}))
    if args.json and args.devices:
        print(
            json.dumps(
                {
                    "devices": {
                        str(d): {r["algo"]: r["sharded"][str(d)] for r in rows}
                        for d in args.devices
                    },
                    "unsharded": {r["algo"]: r["unsharded"] for r in rows},
                }
            )
        )
    return 0


def _device_table(rows, devices) -> None:
    """ms per training step: unsharded, then per device count; and the two ratios of the
    goals (4 seeds on the most devices over 4 on one; 1 seed on 1 device over unsharded)."""

    def fmt(v):
        return "-" if v is None else f"{v:.2f}"

    head = ["algo", "unsharded S=1", "unsharded S=4"]
    head += [f"D={d} S={s}" for d in devices for s in (1, 4)]
    head += [f"cores D={d} S=4" for d in devices]
    head += [f"S=4 D={max(devices)}/D=1", "S=1 D=1/unsharded"]
    print()
    print(" | ".join(head))
    print(" | ".join("---" for _ in head))
    for r in rows:
        sh, un = r["sharded"], r["unsharded"]
        cells = [r["algo"], fmt(un["step_ms_1_seed"]), fmt(un["step_ms_4_seeds"])]
        cells += [fmt(sh[str(d)][f"step_ms_{s}_seed{'s' if s > 1 else ''}"])
                  for d in devices for s in (1, 4)]  # fmt: skip
        cells += [fmt(sh[str(d)]["cores_4_seeds"]) for d in devices]
        one = sh.get("1", {})
        many = sh[str(max(devices))]["step_ms_4_seeds"]
        ratio4 = many / one["step_ms_4_seeds"] if one else None
        ratio1 = one["step_ms_1_seed"] / un["step_ms_1_seed"] if one else None
        cells += [fmt(ratio4), fmt(ratio1)]
        print(" | ".join(cells))


if __name__ == "__main__":
    sys.exit(main())
