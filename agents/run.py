"""The thin Python loop around a :class:`~agents.train.Trainer`: seeds, progress, logs, checkpoints.

:func:`fit` vmaps the trainer's pure functions over seeds, jits them once, and runs the chunks
one after the other with a tqdm bar. After each chunk it writes that chunk's per-step logs and
then the checkpoint of the whole training state (both atomically, see :mod:`agents.checkpoint`).
Called again on the same folder it resumes after the last checkpointed chunk: a killed run loses
at most the chunk in flight, which is recomputed identically, since all randomness lives in the
checkpointed keys.

With ``devices`` the seeds are split over that many devices of every process
(:mod:`agents.sharding`: a one-axis mesh and ``shard_map``); ``None`` is the unsharded path, one
device. Process 0 is the one writer of the folder's files; the others compute their seeds'
shard and read. The checkpoint holds the whole state, so a run resumes on another device or
process count (any that divides the seed count).

A run folder holds::

    run.json             what was run (algorithm, configs, seeds, sizes); checked on resume
    checkpoint.npz       the training state of every seed after the last finished chunk
    checkpoint.json      {"chunks_done": c, "steps_done": n, "pretrained": true}
    logs/pretrain.npz    per-update losses of pre-training, [S, P] per entry
    logs/chunk_00000.npz per-step logs of each chunk, [S, n] per entry
    train_log.npz        (when finished) every chunk concatenated, [S, T] per entry
    train_log.csv        (when finished) the same, tidy: one row per seed and step
    .lock                held (flock) by the writing process while it runs: one writer per folder
"""

from __future__ import annotations

import contextlib
import functools
import json
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from agents.checkpoint import (
    folder_lock,
    load_json,
    restore_pytree,
    save_json,
    save_pytree,
    save_text,
)
from agents.sharding import (
    barrier,
    check_seeds,
    gather,
    is_writer,
    replicate,
    seed_mesh,
    shard_seeds,
    sharded_trainer,
)
from agents.train import Trainer

__all__ = [
    "FitResult",
    "check_run",
    "fit",
    "load_logs",
    "logs_to_frame",
    "restore_state",
    "vmapped_trainer",
]


class FitResult(NamedTuple):
    """The training state of every seed (leaves ``[S, ...]``) and the per-step logs ``[S, T]``."""

    state: Any
    logs: dict
    finished: bool


@functools.lru_cache(maxsize=16)
def vmapped_trainer(trainer: Trainer):
    """``(init, pretrain, chunk)``: the trainer's functions vmapped over seeds (leading axis
    ``S`` of keys and states; ``env_params`` and the history shared) and jitted, once per
    trainer (cached); ``chunk`` donates its state."""
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))
    pretrain = jax.jit(jax.vmap(trainer.pretrain))
    chunk = jax.jit(jax.vmap(trainer.chunk, in_axes=(0, None, None)), donate_argnums=0)
    return init, pretrain, chunk


def _save_logs(path: Path, logs: dict) -> None:
    save_pytree(path, logs)


def load_logs(path: str | Path) -> dict:
    """A logs ``.npz`` written by :func:`fit` as a dict of arrays (names as logged)."""
    with np.load(path) as data:
        return {name[5:].strip("[]'\""): data[name] for name in sorted(data.files)}


def logs_to_frame(logs: dict):
    """Per-step logs ``{name: [S, T]}`` as a tidy :class:`pandas.DataFrame` (seed, step, ...)."""
    n_seeds, n_steps = next(iter(logs.values())).shape[:2]
    frame = {
        "seed": np.repeat(np.arange(n_seeds), n_steps),
        "step": np.tile(np.arange(n_steps), n_seeds),
    }
    for name, value in logs.items():
        if value.ndim == 2:
            frame[name] = value.reshape(-1)
    return pd.DataFrame(frame)


def restore_state(trainer: Trainer, keys, env_params, out_dir, history=None):
    """The checkpointed training state in ``out_dir`` (for evaluation or inspection)."""
    init, _, _ = vmapped_trainer(trainer)
    template = jax.eval_shape(init, keys, env_params, history)
    return restore_pytree(Path(out_dir) / "checkpoint.npz", template)


def check_run(out: Path, run: dict, *, write: bool = True) -> None:
    """Record ``run`` (the settings of a run, JSON-able) as ``out/run.json``, or check that the
    folder's recorded run has the same settings (a resumed run must be the same run).
    ``write=False`` (processes other than the writer): only check, where the file is there.

    Raises:
      ValueError: naming the settings that differ.
    """
    run = json.loads(json.dumps(run))
    path = out / "run.json"
    if not path.exists():
        if write:
            save_json(path, run)
        return
    old = load_json(path)
    diff = sorted(k for k in set(old) | set(run) if old.get(k) != run.get(k))
    if diff:
        raise ValueError(
            f"{path}: the folder holds a run with other settings ({', '.join(diff)}); "
            "choose another --out folder or delete this one"
        )


def fit(
    trainer: Trainer,
    keys,
    env_params,
    out_dir: str | Path,
    *,
    history=None,
    run_info: dict | None = None,
    progress: bool = True,
    max_chunks: int | None = None,
    devices: int | None = None,
) -> FitResult:
    """Train one seed per key (``keys[S, ...]``) with checkpoints and logs in ``out_dir``.

    ``run_info``: JSON-able description of the run (algorithm, configs), stored in ``run.json``
    and compared on resume. ``max_chunks``: stop after that many chunks in this call (the rest
    resumes on the next call); ``finished`` says whether the run is complete. ``devices``: split
    the seeds over that many devices of each process (``None``: the unsharded path in one
    process, all local devices under several); the returned state is then sharded likewise
    (under several processes, each holds its own seeds' shard).

    Raises:
      ValueError: the seeds do not split evenly over the devices, the folder holds another
        run (:func:`check_run`), or another process is writing it
        (:class:`~agents.checkpoint.FolderBusyError`).
    """
    out = Path(out_dir)
    cfg = trainer.config
    keys = jnp.asarray(keys)
    run = {
        **(run_info or {}),
        "n_seeds": int(keys.shape[0]),
        "keys": np.asarray(jax.random.key_data(keys) if _typed(keys) else keys).tolist(),
        "train_config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
        "history_transitions": None
        if history is None
        else int(jax.tree.leaves(history)[0].shape[0]),
    }
    writer = is_writer()
    if devices is None and jax.process_count() > 1:
        devices = jax.local_device_count()  # the unsharded path would run every seed everywhere
    mesh = None if devices is None else seed_mesh(devices)
    if mesh is None:
        init, pretrain, chunk = vmapped_trainer(trainer)
    else:
        check_seeds(int(keys.shape[0]), mesh)
        init, pretrain, chunk = sharded_trainer(trainer, mesh)
        keys = shard_seeds(keys, mesh)
        env_params, history = replicate((env_params, history), mesh)
    # one writer per folder: the lock keeps a second job (same --out) out while this one runs
    with folder_lock(out) if writer else contextlib.nullcontext():
        check_run(out, run, write=writer)
        ckpt, meta_path = out / "checkpoint.npz", out / "checkpoint.json"
        if meta_path.exists() and ckpt.exists():
            meta = load_json(meta_path)
            state = restore_pytree(ckpt, jax.eval_shape(init, keys, env_params, history))
            if mesh is not None:
                state = shard_seeds(state, mesh)
        else:
            state = init(keys, env_params, history)
            if history is not None and cfg.pretrain_steps > 0:
                state, metrics = pretrain(state)
                metrics = gather(metrics)
                if writer:
                    _save_logs(out / "logs" / "pretrain.npz", metrics)
            meta = {"chunks_done": 0, "steps_done": 0, "pretrained": history is not None}
            _checkpoint(out, state, meta, writer)

        done = meta["chunks_done"]
        stop = cfg.n_chunks if max_chunks is None else min(cfg.n_chunks, done + max_chunks)
        bar = tqdm(
            total=cfg.total_steps,
            initial=meta["steps_done"],
            unit="step",
            desc=f"train x{keys.shape[0]} seeds",
            disable=not (progress and writer),
        )
        for c in range(done, stop):
            n_active = min(cfg.chunk_steps, cfg.total_steps - c * cfg.chunk_steps)
            state, logs = chunk(state, env_params, jnp.int32(n_active))
            logs = {k: np.asarray(v)[:, :n_active] for k, v in gather(logs).items()}
            if writer:
                _save_logs(out / "logs" / f"chunk_{c:05d}.npz", logs)
            meta = {**meta, "chunks_done": c + 1, "steps_done": meta["steps_done"] + n_active}
            _checkpoint(out, state, meta, writer)
            bar.update(n_active)
            if "reward" in logs:
                bar.set_postfix(reward=f"{logs['reward'].mean():.3f}")
        bar.close()

        barrier(f"fit {out}")  # the writer's log files are all there before anyone reads them
        all_logs = _gather_logs(out, meta["chunks_done"])
        finished = meta["chunks_done"] == cfg.n_chunks
        if finished and all_logs and writer:
            _save_logs(out / "train_log.npz", all_logs)
            save_text(out / "train_log.csv", logs_to_frame(all_logs).to_csv(index=False))
        return FitResult(state=state, logs=all_logs, finished=finished)


def _checkpoint(out: Path, state, meta: dict, writer: bool) -> None:
    """The whole state (gathered from every process: all call this) written by the writer,
    the state first and then the metadata that points at it (each file atomically)."""
    host = gather(state)
    if writer:
        save_pytree(out / "checkpoint.npz", host)
        save_json(out / "checkpoint.json", meta)


def _typed(keys) -> bool:
    return jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key)


def _gather_logs(out: Path, n_chunks: int) -> dict:
    parts = [load_logs(out / "logs" / f"chunk_{c:05d}.npz") for c in range(n_chunks)]
    if not parts:
        return {}
    return {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}
