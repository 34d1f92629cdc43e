"""The ring replay buffer: order, wrap-around, masked writes, uniform sampling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agents.buffer import buffer_add, buffer_add_many, buffer_init, buffer_sample

ITEM = {"x": jnp.zeros((2,), jnp.float32), "i": jnp.int32(0)}


def _item(k):
    return {"x": jnp.array([k, -k], jnp.float32), "i": jnp.int32(k)}


def test_wrap_around_keeps_the_newest_and_drops_the_oldest():
    buf = buffer_init(ITEM, 5)
    add = jax.jit(buffer_add)
    for k in range(1, 8):  # 7 items into 5 slots
        buf = add(buf, _item(k))
    assert int(buf.size) == 5 and int(buf.insert) == 2
    # slots 0, 1 were overwritten by items 6, 7; items 3, 4, 5 remain in slots 2..4
    np.testing.assert_array_equal(buf.data["i"], [6, 7, 3, 4, 5])
    np.testing.assert_array_equal(buf.data["x"][:, 1], [-6, -7, -3, -4, -5])


def test_add_many_equals_repeated_add():
    for n in (3, 5, 12):
        one = buffer_add(buffer_init(ITEM, 5), _item(100))
        seq = one
        for k in range(n):
            seq = buffer_add(seq, _item(k))
        many = buffer_add_many(one, jax.vmap(_item)(jnp.arange(n)))
        np.testing.assert_array_equal(many.data["i"], seq.data["i"])
        np.testing.assert_array_equal(many.data["x"], seq.data["x"])
        assert int(many.size) == int(seq.size) and int(many.insert) == int(seq.insert)


def test_masked_add_changes_nothing():
    buf = buffer_add(buffer_init(ITEM, 4), _item(1))
    same = buffer_add(buf, _item(9), where=jnp.bool_(False))
    np.testing.assert_array_equal(same.data["i"], buf.data["i"])
    assert int(same.size) == 1 and int(same.insert) == 1


def test_sampling_is_uniform_over_the_stored_items_only():
    buf = buffer_init(ITEM, 10)
    for k in range(1, 5):  # 4 of 10 slots filled
        buf = buffer_add(buf, _item(k))
    draws = buffer_sample(buf, jax.random.PRNGKey(0), 40_000)["i"]
    counts = np.bincount(np.asarray(draws), minlength=10)
    assert counts[0] == 0 and counts[5:].sum() == 0
    # each of the 4 items: 10,000 expected, binomial std 87; allow 5 std
    np.testing.assert_allclose(counts[1:5], 10_000, atol=5 * 87)


def test_capacity_must_be_positive():
    with pytest.raises(ValueError, match="capacity must be >= 1"):
        buffer_init(ITEM, 0)
