"""Networks: Table II shapes and activations, ragged per-device heads, twin critics."""

import jax
import jax.numpy as jnp
import numpy as np
from tolerances import FLOAT32_ACCUM_ATOL, FLOAT32_ACCUM_RTOL, FLOAT32_RTOL

from agents.networks import MLP, Branches, apply_twin, init_twin


def test_mlp_layers_and_activations_match_the_config():
    net = MLP((30, 40, 80), ("tanh", "relu", "relu"), 7)
    x = jax.random.normal(jax.random.PRNGKey(0), (5, 12))
    params = jax.jit(net.init)(jax.random.PRNGKey(1), x)["params"]
    shapes = [params[f"Dense_{i}"]["kernel"].shape for i in range(4)]
    assert shapes == [(12, 30), (30, 40), (40, 80), (80, 7)]
    # the forward pass by hand, in numpy: tanh, relu, relu, linear
    p = jax.tree_util.tree_map(np.asarray, params)
    h = np.asarray(x)
    for i, act in enumerate((np.tanh, lambda z: np.maximum(z, 0), lambda z: np.maximum(z, 0))):
        h = act(h @ p[f"Dense_{i}"]["kernel"] + p[f"Dense_{i}"]["bias"])
    expected = h @ p["Dense_3"]["kernel"] + p["Dense_3"]["bias"]
    got = jax.jit(net.apply)({"params": params}, x)
    np.testing.assert_allclose(got, expected, rtol=FLOAT32_ACCUM_RTOL, atol=FLOAT32_ACCUM_ATOL)


def test_small_output_scale_bounds_the_last_layer():
    net = MLP((8,), ("relu",), 3, out_scale=3e-3)
    params = jax.jit(net.init)(jax.random.PRNGKey(0), jnp.zeros(4))["params"]
    assert np.abs(np.asarray(params["Dense_1"]["kernel"])).max() <= 3e-3
    assert np.abs(np.asarray(params["Dense_1"]["bias"])).max() == 0.0


def test_branches_pad_flatten_and_one_hot():
    heads = Branches((3, 1, 2))
    flat = jnp.arange(6.0)[None]  # devices: [0 1 2] [3] [4 5]
    padded, back, oh = jax.jit(
        lambda f: (heads.pad(f), heads.flatten(heads.pad(f)), heads.one_hot(jnp.array([2, 0, 1])))
    )(flat)
    padded = np.asarray(padded)
    assert padded.shape == (1, 3, 3)
    np.testing.assert_array_equal(padded[0, 0], [0, 1, 2])
    np.testing.assert_array_equal(padded[0, 2, :2], [4, 5])
    assert float(padded[0, 1, 1]) < -1e8 and float(padded[0, 2, 2]) < -1e8
    np.testing.assert_array_equal(back, flat)
    np.testing.assert_array_equal(padded.argmax(-1), [[2, 0, 1]])  # padding never wins
    np.testing.assert_array_equal(oh, [0, 0, 1, 1, 0, 1])
    assert heads.total == 6 and heads.width == 3 and heads.n == 3


def test_twin_critics_are_independent_copies():
    net = MLP((4,), ("relu",), 1)
    x = jnp.ones((5, 3))
    params = jax.jit(lambda k, x: init_twin(net, k, x))(jax.random.PRNGKey(0), x[0])
    out = jax.jit(lambda p, x: apply_twin(net, p, x))(params, x)
    assert out.shape == (2, 5, 1)
    one = jax.tree_util.tree_map(lambda p: p[1], params)
    np.testing.assert_allclose(out[1], jax.jit(net.apply)(one, x), rtol=FLOAT32_RTOL)
    assert not np.allclose(out[0], out[1])
