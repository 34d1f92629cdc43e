"""A replay buffer as a pytree ring: fixed capacity, oldest overwritten, uniform sampling.

Algorithm 1 lines 8-12: store while not full, then push the new transition and drop the oldest;
minibatches are drawn uniformly (``jax.random.randint``, with replacement) from what is stored.
Everything is a pure function of a :class:`BufferState`, jittable and vmappable over seeds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["BufferState", "buffer_add", "buffer_add_many", "buffer_init", "buffer_sample"]


@struct.dataclass
class BufferState:
    """``data``: the stored pytree, leaves ``[capacity, ...]``; ``insert`` the next slot to write
    (int32); ``size`` how many slots hold data (int32, at most ``capacity``)."""

    data: object
    insert: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return jax.tree_util.tree_leaves(self.data)[0].shape[0]


def buffer_init(example, capacity: int) -> BufferState:
    """An empty buffer for items shaped like ``example`` (one unbatched item)."""
    if capacity < 1:
        raise ValueError(f"replay buffer capacity must be >= 1, got {capacity}")
    data = jax.tree_util.tree_map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example
    )
    return BufferState(data=data, insert=jnp.int32(0), size=jnp.int32(0))


def buffer_add(state: BufferState, item, where=True) -> BufferState:
    """Write one item at ``insert`` (overwriting the oldest once full).

    ``where`` (bool, may be traced): False leaves the buffer as it was. The slot is then rewritten
    with its own content rather than the buffer being selected whole, so that the update stays an
    in-place write of one row inside ``lax.scan``.
    """
    slot = state.insert
    where = jnp.asarray(where)

    def write(buf, x):
        row = jnp.where(where, jnp.asarray(x, buf.dtype), buf[slot])
        return jax.lax.dynamic_update_index_in_dim(buf, row, slot, 0)

    data = jax.tree_util.tree_map(write, state.data, item)
    step = where.astype(jnp.int32)
    cap = state.capacity
    return BufferState(
        data=data,
        insert=(state.insert + step) % cap,
        size=jnp.minimum(state.size + step, cap).astype(jnp.int32),
    )


def buffer_add_many(state: BufferState, items) -> BufferState:
    """Write ``n`` items (leaves ``[n, ...]``) in order, as ``n`` calls of :func:`buffer_add`.

    Where ``n`` exceeds the capacity only the last ``capacity`` items remain, as with single adds.
    """
    n = jax.tree_util.tree_leaves(items)[0].shape[0]
    cap = state.capacity
    keep = min(n, cap)
    # Only the last `keep` items survive; writing them at their final slots in one scatter gives
    # the same buffer as n single adds, without a Python loop or a scan.
    slots = (state.insert + (n - keep) + jnp.arange(keep)) % cap
    data = jax.tree_util.tree_map(
        lambda buf, x: buf.at[slots].set(jnp.asarray(x, buf.dtype)[n - keep :]), state.data, items
    )
    return BufferState(
        data=data,
        insert=((state.insert + n) % cap).astype(jnp.int32),
        size=jnp.minimum(state.size + n, cap).astype(jnp.int32),
    )


def buffer_sample(state: BufferState, key: jax.Array, batch_size: int):
    """``batch_size`` items drawn uniformly with replacement from the stored ones.

    An empty buffer returns slot 0 (zeros); callers only sample once it holds data.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
    return jax.tree_util.tree_map(lambda buf: buf[idx], state.data)
