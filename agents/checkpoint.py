"""Checkpoints of arbitrary pytrees as ``.npz`` files, written atomically.

Why not orbax or ``flax.serialization``: the training state holds the environment's state, which
may be any registered pytree (NamedTuple, flax or chex dataclass, plain tuples), and it is small
(megabytes) and lives on one host. ``flax.serialization`` only walks node types registered with
flax, and orbax brings asynchronous, multi-host, tensorstore machinery this does not need. Here
the leaves are flattened with their key paths (``jax.tree_util``), saved with numpy's ``savez``,
and restored into a template of the same structure, checking every path, shape and dtype so a
checkpoint of another configuration fails with the leaf it disagrees on. The file is written to a
temporary name and renamed over the old one (``os.replace``), so a run killed at any moment leaves
either the previous checkpoint or the new one, never half of one. PRNG keys of the typed kind are
stored as their raw key data.

:func:`folder_lock` keeps a second writer out of a run folder (two jobs of a sweep given the same
``--out``): an advisory ``flock`` on ``FOLDER/.lock``, released by the kernel when its process
ends, so a killed run leaves no stale lock behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
from pathlib import Path

import jax
import numpy as np

__all__ = [
    "CheckpointError",
    "FolderBusyError",
    "folder_lock",
    "load_json",
    "restore_pytree",
    "save_json",
    "save_pytree",
    "save_text",
]


class CheckpointError(ValueError):
    """A checkpoint that does not match what the caller expects (file and leaf named)."""


class FolderBusyError(ValueError):
    """Another process holds the folder's lock (it is writing there now)."""


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike):
    """Hold ``folder/.lock`` (exclusive, non-blocking) for the ``with`` block.

    Raises:
      FolderBusyError: another process holds it, naming the folder and that process.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / ".lock"
    with open(path, "a+") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise FolderBusyError(
                f"{folder}: {holder} is writing this run folder; wait for it to finish or "
                "choose another --out folder"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"process {os.getpid()} on {os.uname().nodename}\n")
        f.flush()
        try:
            yield
        finally:
            f.seek(0)
            f.truncate()
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def save_pytree(path: str | os.PathLike, tree) -> None:
    """Save every leaf of ``tree`` (arrays or scalars) to the ``.npz`` file ``path``, atomically."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    arrays = {}
    for i, (kp, leaf) in enumerate(leaves):
        value = jax.random.key_data(leaf) if _is_key(leaf) else leaf
        arrays[f"{i:05d}{jax.tree_util.keystr(kp)}"] = np.asarray(value)
    _atomic_write(Path(path), lambda f: np.savez(f, **arrays))


def restore_pytree(path: str | os.PathLike, template):
    """Load ``path`` into the structure of ``template`` (arrays or ``jax.ShapeDtypeStruct``)."""
    path = Path(path)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    with np.load(path) as data:
        names = sorted(data.files)
        if len(names) != len(leaves):
            raise CheckpointError(
                f"{path}: {len(names)} arrays, but the training state has {len(leaves)} leaves "
                "(a checkpoint of another algorithm or configuration?)"
            )
        out = []
        for name, (kp, ref) in zip(names, leaves, strict=True):
            want = f"{len(out):05d}{jax.tree_util.keystr(kp)}"
            if name != want:
                raise CheckpointError(f"{path}: leaf {name[5:]!r} where {want[5:]!r} was expected")
            value = data[name]
            key_leaf = _is_key(ref)
            ref_shape = (
                jax.eval_shape(jax.random.key_data, ref).shape if key_leaf else np.shape(ref)
            )
            ref_dtype = np.uint32 if key_leaf else np.dtype(ref.dtype)
            if value.shape != tuple(ref_shape) or value.dtype != ref_dtype:
                raise CheckpointError(
                    f"{path}: leaf {want[5:]!r} is {value.dtype}{list(value.shape)}, "
                    f"expected {np.dtype(ref_dtype)}{list(ref_shape)}"
                )
            out.append(jax.random.wrap_key_data(value) if key_leaf else jax.numpy.asarray(value))
    return jax.tree_util.tree_unflatten(treedef, out)


def save_json(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    text = json.dumps(obj, indent=2, sort_keys=True).encode()
    _atomic_write(Path(path), lambda f: f.write(text))


def save_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8), atomically."""
    data = text.encode()
    _atomic_write(Path(path), lambda f: f.write(data))


def load_json(path: str | os.PathLike):
    with open(path) as f:
        return json.load(f)
