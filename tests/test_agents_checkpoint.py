"""Checkpoints: exact round trip of mixed pytrees, clear errors, atomic replacement."""

import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from agents.checkpoint import CheckpointError, restore_pytree, save_pytree


class Pair(NamedTuple):
    a: jax.Array
    b: dict


@struct.dataclass
class Holder:
    pair: Pair
    key: jax.Array
    typed_key: jax.Array
    n: jax.Array


def _tree(seed=0):
    k = jax.random.PRNGKey(seed)
    return Holder(
        pair=Pair(a=jax.random.normal(k, (3, 2)), b={"z": jnp.arange(4, dtype=jnp.int32)}),
        key=k,
        typed_key=jax.random.key(seed + 1),
        n=jnp.bool_(True),
    )


def test_round_trip_is_exact(tmp_path):
    tree = _tree()
    save_pytree(tmp_path / "c.npz", tree)
    back = restore_pytree(tmp_path / "c.npz", jax.eval_shape(lambda: _tree(5)))
    for x, y in zip(jax.tree_util.tree_leaves(tree), jax.tree_util.tree_leaves(back)):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    # the restored typed key draws the same numbers
    np.testing.assert_array_equal(
        jax.random.normal(tree.typed_key, (3,)), jax.random.normal(back.typed_key, (3,))
    )


def test_mismatch_names_the_leaf(tmp_path):
    save_pytree(tmp_path / "c.npz", _tree())
    other = _tree().replace(pair=Pair(a=jnp.zeros((3, 5)), b={"z": jnp.zeros(4, jnp.int32)}))
    with pytest.raises(
        CheckpointError, match=r"pair.a.*is float64\[3, 2\], expected float64\[3, 5\]"
    ):
        restore_pytree(tmp_path / "c.npz", other)
    with pytest.raises(CheckpointError, match="leaves"):
        restore_pytree(tmp_path / "c.npz", {"only": jnp.zeros(1)})


def test_a_failed_write_leaves_the_old_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "c.npz"
    save_pytree(path, {"x": jnp.ones(3)})

    def boom(*args, **kwargs):
        raise KeyboardInterrupt  # killed half-way through writing

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(KeyboardInterrupt):
        save_pytree(path, {"x": jnp.zeros(3)})
    np.testing.assert_array_equal(restore_pytree(path, {"x": jnp.zeros(3)})["x"], 1.0)
    assert [p.name for p in tmp_path.iterdir()] == ["c.npz"]  # no temporary file left


def test_a_second_writer_of_a_folder_is_refused_until_the_first_is_done(tmp_path):
    from agents.checkpoint import FolderBusyError, folder_lock

    with folder_lock(tmp_path / "run"):
        # flock: a second open of the lock file conflicts, in this process as in another
        with pytest.raises(FolderBusyError, match=f"process {os.getpid()} on .* is writing"):
            with folder_lock(tmp_path / "run"):
                pass
    with folder_lock(tmp_path / "run"):  # released
        pass
