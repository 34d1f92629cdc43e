"""A training run of :mod:`agents.run` on host devices and processes of its own, for the sharding
tests: JAX's device count and distributed runtime are fixed when its backend starts, so each
configuration runs in a fresh process (``python tests/sharding_worker.py ...``).

``--host-devices N`` host devices, then ``fit`` of a linear policy on the TargetAction probe
(float64, 4 seeds, 5 pre-training updates on a history, 2 chunks of 60 steps) into ``--out``
with ``--devices`` (``0``: the unsharded path), ``--max-chunks`` chunks in this call; with
``--coordinator`` the process joins a ``jax.distributed`` run. The writer saves the returned
logs and agent state to ``--result``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def linear_agent(env):
    """A least-squares linear policy for the inverters (taps and capacitors fixed): an agent with
    the interface of :class:`agents.base.Agent` that compiles in seconds, since what is tested is
    the sharding of the run, not a learner (the 13-bus test trains robust DDPG)."""
    import jax
    import jax.numpy as jnp

    from agents.base import Agent
    from agents.spaces import VVOAction

    spec = env.action_spec

    def init(key):
        w = 0.1 * jax.random.normal(key, (env.obs_dim, spec.n_inverters), jnp.float64)
        return {"w": w, "step": jnp.int32(0)}

    def act(key, state, obs, *, step=0, explore=True):
        q = jnp.tanh(obs @ state["w"])
        if explore:
            q = q + 0.3 * jax.random.normal(key, q.shape, q.dtype)
        taps = jnp.full((spec.n_regulators,), 16, jnp.int32)
        return VVOAction(taps=taps, caps=jnp.zeros((spec.n_capacitors,), jnp.int32), q=q)

    def update(key, state, batch, **_):
        def loss(w):
            # move towards the batch's actions weighted by their reward
            err = jnp.tanh(batch.obs @ w) - batch.action.q
            return jnp.mean(jnp.exp(batch.reward)[:, None] * err**2)

        value, grad = jax.value_and_grad(loss)(state["w"])
        return {"w": state["w"] - 0.5 * grad, "step": state["step"] + 1}, {"loss": value}

    def q(state, obs, action):
        return -jnp.sum((jnp.tanh(obs @ state["w"]) - action.q) ** 2)

    return Agent(init=init, act=act, update=update, q=q)


def trainer():
    from agents.probes import TargetAction
    from agents.train import TrainConfig, make_trainer

    env = TargetAction()
    agent = linear_agent(env)
    config = TrainConfig(
        total_steps=120, chunk_steps=60, pretrain_steps=5, learning_starts=16, buffer_size=256,
        batch_size=16,
    )  # fmt: skip

    class Cfg:  # the fields make_trainer reads of an algorithm's config
        batch_size, buffer_size, pretrain_steps, normalize_rewards = 16, 256, 5, False

    return make_trainer(env, agent, Cfg, config)


def vvo_trainer(total_steps: int, chunk_steps: int):
    """Robust DDPG on the 13-bus VVO environment (JAX power flow, synthetic profiles, a few
    steps): the slow test's run."""
    import jax.numpy as jnp

    from agents import TrainConfig, get_config, make_agent, make_trainer
    from jaxvvo.data import synthetic_series
    from jaxvvo.env import make_env, make_params
    from jaxvvo.grid import powerflow_network
    from jaxvvo.grid.opendss import OpenDSSCase

    engine = OpenDSSCase("builtin:ieee13")
    data = synthetic_series(engine, days=30)
    env = make_env(engine, robust=True)
    kw = {"dtype": jnp.float64, "network": powerflow_network(engine)}
    params = make_params(env, engine, data, split="train", observe="actual", **kw)
    cfg = get_config("robust_ddpg", "ieee13", param_dtype="float64", batch_size=8)
    agent = make_agent("robust_ddpg", env.action_spec, env.obs_dim, cfg)
    config = TrainConfig(
        total_steps=total_steps, chunk_steps=chunk_steps, pretrain_steps=0, learning_starts=4
    )
    return make_trainer(env, agent, cfg, config), params


def history(trainer):
    """Random transitions of the probe for pre-training (the linear learner's runs), else None."""
    if trainer.config.pretrain_steps == 0:
        return None
    import jax

    from agents.base import Transition
    from agents.probes import TargetAction, random_transitions

    return Transition(*random_transitions(TargetAction(), jax.random.PRNGKey(7), 64))


def run(trainer, params, keys, out, *, devices=None, max_chunks=None) -> dict:
    """``fit`` into ``out`` (with :func:`history`); its logs and agent parameters (gathered)
    as one flat dict."""
    import jax
    import numpy as np

    from agents.run import fit
    from agents.sharding import gather

    result = fit(
        trainer, keys, params, out, history=history(trainer), progress=False,
        max_chunks=max_chunks, devices=devices,
    )  # fmt: skip
    leaves = jax.tree_util.tree_leaves(gather(result.state.agent))
    return {
        **{f"log_{k}": v for k, v in result.logs.items()},
        **{f"param_{i:03d}": np.asarray(x) for i, x in enumerate(leaves)},
    }


def suite(out: Path, case: str) -> dict:
    """Every configuration one process can hold (its host devices fixed): ``whole`` (the
    unsharded path), ``d2`` (2 devices), ``d2_to_d1`` (1 chunk on 2 devices, resumed on 1),
    ``d1_to_d2`` (1 chunk unsharded, resumed on 2), and the error of 3 seeds on 2 devices."""
    import jax

    if case == "probe":
        tr, params = trainer(), None
    else:
        tr, params = vvo_trainer(8, 4)
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    results = {
        "whole": run(tr, params, keys, out / "whole"),
        "d2": run(tr, params, keys, out / "d2", devices=2),
    }
    first = run(tr, params, keys, out / "d2_to_d1", devices=2, max_chunks=1)
    results["d2_first"] = first
    results["d2_to_d1"] = run(tr, params, keys, out / "d2_to_d1", devices=1)
    run(tr, params, keys, out / "d1_to_d2", max_chunks=1)
    results["d1_to_d2"] = run(tr, params, keys, out / "d1_to_d2", devices=2)
    try:
        run(tr, params, keys[:3], out / "three", devices=2)
        error = ""
    except ValueError as err:
        error = str(err)
    flat = {f"{name}/{k}": v for name, r in results.items() for k, v in r.items()}
    return {**flat, "error": error}


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--host-devices", type=int, default=1)
    p.add_argument("--devices", type=int, default=0)
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--out", required=True)
    p.add_argument("--result")
    p.add_argument("--max-chunks", type=int)
    p.add_argument("--coordinator")
    p.add_argument("--num-processes", type=int)
    p.add_argument("--process-id", type=int)
    p.add_argument("--suite", choices=["probe", "ieee13"], help="run suite() into --result")
    args = p.parse_args(argv)

    from agents.sharding import configure_devices, is_writer

    configure_devices(
        devices=args.host_devices,
        coordinator=args.coordinator,
        num_processes=args.num_processes,
        process_id=args.process_id,
    )
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    if args.suite:
        np.savez(args.result, **suite(Path(args.out), args.suite))
        return 0
    keys = jax.random.split(jax.random.PRNGKey(3), args.seeds)
    try:
        result = run(trainer(), None, keys, args.out, devices=args.devices or None,
                     max_chunks=args.max_chunks)  # fmt: skip
    except ValueError as err:
        print(f"ValueError: {err}")
        return 3
    if args.result and is_writer():
        np.savez(args.result, **result)
    print("devices", len(jax.devices()), "processes", jax.process_count())
    return 0


if __name__ == "__main__":
    sys.exit(main())
