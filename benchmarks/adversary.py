"""The physics adversary's cost: environment steps and training steps against plain ones.

    python benchmarks/adversary.py [--algo ddpg] [--steps 200] [--batch 64] [--repeats 3]

On the 13-bus case (JAX power flow, synthetic profiles, float32 as the agents train), for the
environment without an adversary, with ``corners`` and with ``pgd`` (``K`` = ``--pgd-steps``,
default 5):

- ``env_us[1]``: one jitted ``env.step`` (one environment);
- ``env_us[B]``: one jitted ``vmap(env.step)`` over ``B`` environments (per call);
- ``train_us``: one iteration of Algorithm 1 inside the training chunk (act, environment step,
  buffer push, update; one seed), per iteration;
- the same over the plain environment's, ``*_x``.

Every configuration is timed in turn, round-robin over the repeats (minima of wall-clock
times), so a shared machine's load drifts over all alike; quote the ratios.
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

from agents import TrainConfig, get_config, make_agent, make_trainer  # noqa: E402
from agents.run import vmapped_trainer  # noqa: E402
from jaxvvo.data import synthetic_series  # noqa: E402
from jaxvvo.env import VVOAction, make_env, make_params  # noqa: E402
from jaxvvo.env.core import reset_state  # noqa: E402
from jaxvvo.grid import powerflow_network  # noqa: E402
from jaxvvo.grid.opendss import OpenDSSCase  # noqa: E402


def _runs(adversary: str, *, algo: str, steps: int, batch: int, pgd_steps: int, setup):
    engine, data, net = setup
    env = make_env(engine, adversary=adversary, adversary_steps=pgd_steps)
    params = make_params(
        env, engine, data, split="train", observe="actual", network=net, dtype=jnp.float32
    )
    spec = env.spec
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    states = jax.vmap(lambda k: reset_state(env, k, params))(keys)
    rng = np.random.default_rng(0)
    actions = VVOAction(
        taps=jnp.asarray(rng.integers(12, 21, (batch, spec.n_regulators)), jnp.int32),
        caps=jnp.asarray(rng.integers(0, 2, (batch, spec.n_capacitors)), jnp.int32),
        q=jnp.asarray(rng.uniform(-1, 1, (batch, spec.n_inverters)), jnp.float32),
    )
    one = jax.jit(env.step)
    many = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    first = jax.tree_util.tree_map(lambda a: a[0], (keys, states, actions))

    cfg = get_config(algo, "ieee13")
    agent = make_agent(algo, spec, env.obs_dim, cfg)
    trainer = make_trainer(env, agent, cfg, TrainConfig(total_steps=steps, chunk_steps=steps))
    init, _, chunk = vmapped_trainer(trainer)
    holder = {"s": init(jax.random.split(jax.random.PRNGKey(3), 1), params, None)}

    def train():
        holder["s"], logs = chunk(holder["s"], params, jnp.int32(steps))
        return logs["reward"]

    return {
        "env_us[1]": (lambda: one(*first, params)[2], 1),
        f"env_us[{batch}]": (lambda: many(keys, states, actions, params)[2], 1),
        "train_us": (train, steps),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", default="ddpg")
    parser.add_argument("--steps", type=int, default=200, help="training iterations per timing")
    parser.add_argument("--batch", type=int, default=64, help="environments vmapped")
    parser.add_argument("--pgd-steps", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    engine = OpenDSSCase("builtin:ieee13")
    setup = (engine, synthetic_series(engine, days=30), powerflow_network(engine))
    kinds = ("none", "corners", "pgd")
    runs = {
        k: _runs(k, algo=args.algo, steps=args.steps, batch=args.batch,
                 pgd_steps=args.pgd_steps, setup=setup)
        for k in kinds
    }  # fmt: skip
    for r in runs.values():  # compile and warm up
        for fn, _ in r.values():
            jax.block_until_ready(fn())
    best = {(k, m): float("inf") for k in kinds for m in runs[k]}
    for _ in range(args.repeats):
        for k in kinds:
            for m, (fn, n) in runs[k].items():
                w = time.perf_counter()
                jax.block_until_ready(fn())
                best[(k, m)] = min(best[(k, m)], 1e6 * (time.perf_counter() - w) / n)
    metrics = list(runs["none"])
    head = f"{'adversary':<10}" + "".join(f"{m:>14}{m.replace('_us', '_x'):>12}" for m in metrics)
    print(f"13-bus, {args.algo}, pgd K={args.pgd_steps}, float32")
    print(head)
    for k in kinds:
        cells = "".join(
            f"{best[(k, m)]:>14.0f}{best[(k, m)] / best[('none', m)]:>12.2f}" for m in metrics
        )
        print(f"{k:<10}{cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
