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
    get_config,
    make_agent,
    make_trainer,
    restore_state,
    vmapped_trainer,
)
from agents.base import Agent
from agents.checkpoint import load_json
from jaxvvo.cli.data_options import run_forecasts, run_loads
from jaxvvo.cli.train import Setup, build_setup, setup_kwargs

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


def run_config(run: dict, case_name: str, n_devices: int):
    """The agent config a ``run.json`` records: Table II's for the case with every field the
    file names replaced by its value (lists as tuples).

    Raises:
      ValueError: the file names a field the algorithm's config does not have (a run of
        another version of the learners).
    """
    base = get_config(run["algo"], case_name, n_devices=n_devices)
    recorded = run.get("agent_config", {})
    fields = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(recorded) - fields)
    if unknown:
        raise ValueError(
            f"run.json's agent_config has fields {unknown} that {type(base).__name__} lacks "
            "(a run of another version of the learners?)"
        )
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in recorded.items()}
    return dataclasses.replace(base, **values)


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
    extra = setup_kwargs(
        run_loads(run), run_forecasts(run), run.get("data"), run.get("config_overrides")
    )
    setup = setup_fn(
        run["case"], algo=run["algo"], history_path=run["history"], progress=progress, **extra
    )
    spec = setup.env.action_spec
    config = run_config(run, setup.case_name, spec.n_devices)
    agent = make_agent(run["algo"], spec, setup.env.obs_dim, config)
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
