"""A finished ``jaxvvo train`` folder rebuilt for inspection: setup, agent, config, seeds' states.

:func:`load_run` reads ``run.json`` and rebuilds what :func:`jaxvvo.cli.train.evaluate_run`
rebuilds before its sweep: the case's setup (the same data options and load construction), the
agent of the recorded algorithm with the recorded ``agent_config`` (Table II's for the case,
unless the run changed it), the trainer whose state the checkpoint holds, and that state, split
into one agent state per seed. Diagnostics and notebooks use it to look at a trained learner
without re-running the evaluation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax

from agents import (
    TrainConfig,
    Trainer,
    make_agent,
    make_trainer,
    restore_state,
    vmapped_trainer,
)
from agents.base import Agent
from agents.checkpoint import load_json
from jaxvvo.cli.setup import Setup, build_setup, obs_box, rebuild_setup, run_config

__all__ = ["LoadedRun", "load_run", "pretrained_states", "run_config"]


class LoadedRun(NamedTuple):
    """A trained run, rebuilt.

    Attributes:
      run: the folder's ``run.json``.
      setup: the case's :class:`~jaxvvo.cli.train.Setup` (``eval_env(split)`` gives the
        sweep's environment and parameters).
      agent: the learner's pure functions; ``config`` its config.
      states: one agent state per seed (no seed axis), in seed order.
      keys: ``[S, ...]`` the seeds' keys, as ``evaluate`` uses them.
      trainer: the :class:`~agents.Trainer` whose state the checkpoint holds.
      history: the pre-training transitions the run used (``None`` without pre-training).
    """

    run: dict
    setup: Setup
    agent: Agent
    config: Any
    states: list
    keys: jax.Array
    trainer: Trainer
    history: Any


def load_run(
    out, *, setup_fn: Callable[..., Setup] = build_setup, progress: bool = True
) -> LoadedRun:
    """Rebuild the run in folder ``out`` (``run.json`` and ``checkpoint.npz``).

    Raises:
      ValueError: ``out`` holds no ``run.json`` or no checkpoint.
    """
    out = Path(out)
    if not (out / "run.json").exists() or not (out / "checkpoint.npz").exists():
        raise ValueError(f"{out}: no run.json and checkpoint.npz (not a `jaxvvo train` folder)")
    run = load_json(out / "run.json")
    setup, config = rebuild_setup(run, setup_fn=setup_fn, progress=progress)
    spec = setup.env.action_spec
    agent = make_agent(run["algo"], spec, setup.env.obs_dim, config, obs_box=obs_box(setup.env))
    tc = run["train_config"]
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    train_config = TrainConfig(**{k: v for k, v in tc.items() if k in known})
    if not run["pretrain"]:
        train_config = dataclasses.replace(train_config, pretrain_steps=0)
    trainer = make_trainer(setup.env, agent, config, train_config)
    keys = jax.random.split(jax.random.PRNGKey(run["seed"]), run["n_seeds"])
    history = setup.history if run["pretrain"] else None
    state = restore_state(trainer, keys, setup.params, out, history)
    states = [
        jax.tree_util.tree_map(lambda x, i=i: x[i], state.agent) for i in range(run["n_seeds"])
    ]
    return LoadedRun(run, setup, agent, config, states, keys, trainer, history)


def pretrained_states(loaded: LoadedRun) -> list:
    """Each seed's agent state right after pre-training (the run's own ``init`` and
    ``pretrain`` with its keys, recomputed: the checkpoint keeps only the last state), for
    seeing what pre-training alone made of the learner. Without pre-training: the initial
    states."""
    init, pretrain, _ = vmapped_trainer(loaded.trainer)
    state = init(loaded.keys, loaded.setup.params, loaded.history)
    if loaded.history is not None and loaded.trainer.config.pretrain_steps > 0:
        state, _ = pretrain(state)
    n = len(loaded.states)
    return [jax.tree_util.tree_map(lambda x, i=i: x[i], state.agent) for i in range(n)]
