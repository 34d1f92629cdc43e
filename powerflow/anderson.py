"""Anderson acceleration of a fixed point ``x = g(x)``, batch-last and per scenario.

Type-II Anderson mixing (Walker & Ni, SIAM J. Numer. Anal. 49, 2011) with memory ``m``: keep
the last ``m`` differences of residuals ``f = g(x) - x`` and of images ``g``; the next iterate is
``x' = g_k - dG gamma`` with ``gamma = argmin ||W (f_k - dF gamma)||``, a weighted least
squares per scenario solved through its regularised ``m x m`` normal equations, with *real*
coefficients (the sweep is real-linear, not complex-linear, in the voltages). The history is
a ring buffer and the Gram matrix is updated one row and column per iteration, so an iteration
costs ``2m`` inner products over the state.

Plain sweeps contract by about 0.64 per iteration on the 8500-node feeder and diverge with every
load x1.4; mixing converges there in 20-30 iterations. Shapes: state ``[K, B]`` complex,
weights ``[K, 1]`` real.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

__all__ = ["AndersonState", "anderson_init", "anderson_step"]


class AndersonState(NamedTuple):
    """History of the mixing.

    Attributes:
      df, dg: [m, K, B] complex ring buffers of residual and image differences.
      gram: [m, m, B] complex ``dF^H W^2 dF``.
      f_prev, g_prev: [K, B] last residual and image.
      count: number of steps taken (scalar int).
    """

    df: jnp.ndarray
    dg: jnp.ndarray
    gram: jnp.ndarray
    f_prev: jnp.ndarray
    g_prev: jnp.ndarray
    count: jnp.ndarray


def anderson_init(x, memory: int) -> AndersonState:
    """Empty history for a state shaped like ``x`` [K, B]."""
    m = max(memory, 1)
    z = jnp.zeros((m, *x.shape), x.dtype)
    return AndersonState(
        df=z,
        dg=z,
        gram=jnp.zeros((m, m, x.shape[-1]), x.dtype),
        f_prev=jnp.zeros_like(x),
        g_prev=jnp.zeros_like(x),
        count=jnp.zeros((), jnp.int32),
    )


def anderson_step(state: AndersonState, x, g, weight, memory: int, *, reg: float = 1e-10):
    """Next iterate from ``x`` and its image ``g = G(x)`` ([K, B]); returns ``(x', state')``.

    ``memory = 0`` gives the plain iteration ``x' = g``.
    """
    if memory == 0:
        return g, state
    m = memory
    f = g - x
    k = state.count
    slot = (k - 1) % m
    w2 = weight * weight
    # At k = 0 the slot written is not yet valid (n_valid = 0), so no branch is needed.
    df = state.df.at[slot].set(f - state.f_prev)
    dg = state.dg.at[slot].set(g - state.g_prev)
    # one new row/column of the Gram matrix: <dF_i, dF_slot>
    col = jnp.sum(jnp.conj(df) * (w2 * df[slot])[None], axis=1)  # [m, B]
    gram = state.gram.at[:, slot].set(col).at[slot, :].set(jnp.conj(col))
    n_valid = jnp.minimum(k, m)
    valid = jnp.arange(m) < n_valid  # ring slots filled so far
    rhs = jnp.sum(jnp.conj(df) * (w2 * f)[None], axis=1)  # [m, B]
    # Real coefficients: the sweep is only real-linear in complex voltages (conj, |v|), so a
    # complex combination of past residuals would not predict the residual of the combination.
    eye = jnp.eye(m, dtype=x.real.dtype)
    mask = (valid[:, None] & valid[None, :]).astype(x.real.dtype)
    diag = jnp.real(jnp.diagonal(gram, axis1=0, axis2=1)) * valid  # [B, m]
    scale = jnp.max(diag, axis=-1)  # [B]
    a = jnp.real(gram) * mask[:, :, None] + (eye * (1 - mask) + reg * eye)[:, :, None] * (
        scale + 1e-300
    )
    gamma = jnp.linalg.solve(
        jnp.moveaxis(a, -1, 0),
        jnp.moveaxis(jnp.where(valid[:, None], jnp.real(rhs), 0.0), -1, 0)[..., None],
    )[..., 0]
    gamma = jnp.moveaxis(gamma, 0, -1)  # [m, B] real
    # gamma = 0 while the history is empty, so this is g on the first step
    x_next = g - jnp.sum(dg * gamma[:, None, :], axis=0)
    return x_next, AndersonState(df=df, dg=dg, gram=gram, f_prev=f, g_prev=g, count=k + 1)
