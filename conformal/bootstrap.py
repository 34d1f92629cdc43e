"""Block bootstrap for EnbPI, as bootstrap counts.

EnbPI trains ``B`` models, each on a bootstrap resample of the training rows. Sampling with
replacement is the same, for a least-squares model, as weighting each row by how many times it
was drawn, so a resample is carried as a count vector ``counts[b, i]`` (no gathered copies of
the data) and the rows model ``b`` never saw are ``counts[b, i] == 0`` (its out-of-bag rows).

:func:`block_bootstrap` draws non-overlapping blocks the way MAPIE 1.6.0's
``mapie.subsample.BlockBootstrap(length=l, overlapping=False)`` does: the ``n // l`` full blocks
``[0, l), [l, 2l), ...`` (the trailing ``n % l`` rows belong to no block, so they are out of bag
for every model), ``n // l + 1`` blocks drawn uniformly with replacement per model. The random
numbers are JAX's, so the draws differ from MAPIE's; :func:`counts_from_indices` turns any
sampler's index arrays (MAPIE's included) into counts, which is how the parity tests feed both
implementations the same resamples.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["block_bootstrap", "block_counts", "counts_from_indices", "expand_block_counts"]


@partial(jax.jit, static_argnames=("n", "n_models", "block_length"))
def block_counts(key, n: int, *, n_models: int, block_length: int) -> jax.Array:
    """How many times each of the ``n // l`` full blocks is drawn, per model.

    Returns:
      [B, n // l] int32; row sums ``n // l + 1``.
    """
    if not 1 <= block_length <= n:
        raise ValueError(f"block_length must lie in [1, n={n}], got {block_length}")
    if n_models < 1:
        raise ValueError(f"n_models must be >= 1, got {n_models}")
    n_full = n // block_length
    draws = jax.random.randint(key, (n_models, n_full + 1), 0, n_full)
    rows = jnp.arange(n_models)[:, None]
    return jnp.zeros((n_models, n_full), jnp.int32).at[rows, draws].add(1)


def expand_block_counts(per_block, n: int, block_length: int) -> jax.Array:
    """Row counts [B, n] from block counts [B, n // l] (trailing rows: 0)."""
    n_full = per_block.shape[1]
    block = jnp.arange(n) // block_length
    return jnp.where(block[None, :] < n_full, per_block[:, jnp.minimum(block, n_full - 1)], 0)


@partial(jax.jit, static_argnames=("n", "n_models", "block_length"))
def block_bootstrap(key, n: int, *, n_models: int, block_length: int) -> jax.Array:
    """Bootstrap counts of ``n_models`` block resamples of ``n`` rows.

    Args:
      key: PRNG key.
      n: number of training rows.
      n_models: ``B``.
      block_length: rows per block ``l`` (``1 <= l <= n``).

    Returns:
      [B, n] int32 counts; each row sums to ``(n // l + 1) * l``.
    """
    per_block = block_counts(key, n, n_models=n_models, block_length=block_length)
    return expand_block_counts(per_block, n, block_length)


def counts_from_indices(indices, n: int) -> np.ndarray:
    """Counts from a sampler's training index arrays.

    Args:
      indices: sequence of ``B`` integer arrays of row indices (with repeats).
      n: number of rows.

    Returns:
      [B, n] int32 NumPy counts.
    """
    return np.stack([np.bincount(np.asarray(i), minlength=n) for i in indices]).astype(np.int32)
