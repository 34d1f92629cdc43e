"""Networks shared by the agents: a flax MLP, ragged per-device heads, twin critics.

All networks are plain :class:`flax.linen.Module` objects used through ``init``/``apply`` on
explicit parameter pytrees. Shapes: ``B`` batch, ``D`` devices with heads, ``K`` options of the
widest head. Inputs are unbatched or batched alike (the MLP acts on the last axis).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "ACTIVATIONS",
    "MLP",
    "Branches",
    "apply_twin",
    "critic_input",
    "init_twin",
]

#: Hidden activations by the names Table II uses.
ACTIVATIONS = {"relu": nn.relu, "tanh": nn.tanh, "elu": nn.elu, "gelu": nn.gelu}

#: Logit given to the padding options of a narrower head: finite, so that 0 * log p stays 0.
_MASKED = -1e9


class MLP(nn.Module):
    """Dense layers ``hidden`` with ``activations`` (one per layer), then a linear output ``out``.

    ``out_scale``: when set, the output layer's kernel is drawn uniform in ``[-s, s]`` with zero
    bias (Lillicrap et al. 2016 use 3e-3 for DDPG) so initial outputs sit near the head's centre.
    ``param_dtype``: float32 (the default, what training uses) or float64 for exact-arithmetic
    checks; the computation runs in the promoted dtype of inputs and parameters.
    """

    hidden: Sequence[int]
    activations: Sequence[str]
    out: int
    out_scale: float | None = None
    param_dtype: str = "float32"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        dtype = jnp.dtype(self.param_dtype)
        for width, name in zip(self.hidden, self.activations, strict=True):
            x = ACTIVATIONS[name](nn.Dense(width, param_dtype=dtype)(x))
        if self.out_scale is None:
            return nn.Dense(self.out, param_dtype=dtype)(x)
        scale = self.out_scale

        def kernel_init(key, shape, dtype=jnp.float32):
            return jax.random.uniform(key, shape, dtype, -scale, scale)

        return nn.Dense(
            self.out, kernel_init=kernel_init, bias_init=nn.initializers.zeros, param_dtype=dtype
        )(x)


@dataclass(frozen=True)
class Branches:
    """A layout of ragged per-device heads in one flat output vector.

    ``sizes[d]`` options for device ``d``; the flat output holds them one after the other
    (``sum(sizes)`` entries). :meth:`pad` gathers them into ``[..., D, K]`` with ``K = max(sizes)``
    and the padding set to a large negative logit, so that max, argmax, softmax and entropies work
    per device in one vectorised call and the cost stays linear in the number of devices.
    """

    sizes: tuple[int, ...]

    @property
    def n(self) -> int:
        return len(self.sizes)

    @property
    def width(self) -> int:
        return max(self.sizes, default=0)

    @property
    def total(self) -> int:
        return int(sum(self.sizes))

    @property
    def mask(self) -> np.ndarray:
        """``[D, K]`` bool: True on real options."""
        return np.arange(self.width)[None, :] < np.asarray(self.sizes)[:, None]

    def _offsets(self) -> list[int]:
        return [0, *np.cumsum(self.sizes).tolist()]

    def pad(self, flat: jax.Array) -> jax.Array:
        """``flat[..., sum(sizes)]`` to ``[..., D, K]``, padding at a large negative value."""
        # Static slices and pads, not a gather: a gather's gradient is a scatter, slow on a CPU.
        off, k = self._offsets(), self.width
        rows = [
            jnp.pad(
                flat[..., off[d] : off[d + 1]],
                [(0, 0)] * (flat.ndim - 1) + [(0, k - size)],
                constant_values=_MASKED,
            )
            for d, size in enumerate(self.sizes)
        ]
        return jnp.stack(rows, axis=-2)

    def flatten(self, padded: jax.Array) -> jax.Array:
        """The inverse of :meth:`pad`: ``[..., D, K]`` to ``[..., sum(sizes)]``, padding dropped."""
        return jnp.concatenate([padded[..., d, :size] for d, size in enumerate(self.sizes)], -1)

    def one_hot(self, choice: jax.Array, dtype=jnp.float32) -> jax.Array:
        """``choice[..., D]`` int to the flat concatenated one-hot ``[..., sum(sizes)]``."""
        return self.flatten(jax.nn.one_hot(choice, self.width, dtype=dtype))


def critic_input(obs: jax.Array, *action_parts: jax.Array) -> jax.Array:
    """Concatenate the observation and the action encodings along the last axis."""
    dtype = obs.dtype
    return jnp.concatenate([obs, *(a.astype(dtype) for a in action_parts)], axis=-1)


def init_twin(module: nn.Module, key: jax.Array, x: jax.Array, n: int = 2):
    """``n`` independently initialised parameter sets of ``module``, stacked on a leading axis."""
    return jax.vmap(module.init, in_axes=(0, None))(jax.random.split(key, n), x)


def apply_twin(module: nn.Module, params, x: jax.Array) -> jax.Array:
    """Apply stacked parameters (from :func:`init_twin`) to one input: ``[n, ..., out]``."""
    return jax.vmap(module.apply, in_axes=(0, None))(params, x)
