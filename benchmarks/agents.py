"""Agent speed: one update at batch 64, and a training step with 1 and 4 seeds vmapped.

    python benchmarks/agents.py [--algos ddpg sac dqn robust_ddpg] [--steps 500] [--json]

For each algorithm, on the 13-bus case's sizes (observation of the environment, plain or robust
for robust DDPG; one regulator, two capacitors, three inverters):

- ``update_us``: one ``agent.update`` on a minibatch of 64 (a ``lax.scan`` of updates);
- ``step_us[S]``: one iteration of Algorithm 1 inside the training chunk (act, environment step,
  buffer push, update) with ``S`` seeds vmapped, per iteration (not per seed);
- ``seeds4_over_1``: ``step_us[4] / step_us[1]`` (the goal is below 2);
- ``full_run_s``: a full 13-bus training of one seed extrapolated from ``step_us[1]``: 19,354
  steps plus 500 pre-training updates, compilation excluded (the goal is below 120 s).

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


def bench(algo: str, steps: int, repeats: int) -> dict:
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
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algos", nargs="+", default=["robust_ddpg", "ddpg", "sac", "dqn"])
    parser.add_argument("--steps", type=int, default=500, help="updates/steps per timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="end with one JSON object")
    args = parser.parse_args(argv)
    rows = [bench(a, args.steps, args.repeats) for a in args.algos]
    cols = [
        ("algo", "{}"), ("env", "{}"), ("obs_dim", "{}"), ("update_us", "{:.0f}"),
        ("step_us[1]", "{:.0f}"), ("step_us[4]", "{:.0f}"), ("seeds4_over_1", "{:.2f}"),
        ("seeds4_over_1_cpu", "{:.2f}"), ("full_run_s", "{:.1f}"),
    ]  # fmt: skip
    print(" | ".join(c for c, _ in cols))
    print(" | ".join("---" for _ in cols))
    for r in rows:
        print(" | ".join(f.format(r[c]) for c, f in cols))
    if args.json:
        print(json.dumps({r["algo"]: r for r in rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
