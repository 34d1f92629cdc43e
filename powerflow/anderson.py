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

__all__ = ["AndersonState", "anderson_init", "anderson_step", "spd_solve"]


def spd_solve(a, b):
    """Solve ``a x = b`` for symmetric positive definite ``a`` [m, m, B], ``b`` [m, B].

    Unrolled Cholesky over the small leading axes, vectorised over the batch: a LAPACK call
    per scenario would cost more than the whole mixing step.
    """
    m = a.shape[0]
    low = [[None] * m for _ in range(m)]
    for i in range(m):
        for k in range(i + 1):
            acc = a[i, k] - sum(low[i][p] * low[k][p] for p in range(k))
            low[i][k] = jnp.sqrt(acc) if i == k else acc / low[k][k]
    y = []
    for i in range(m):
        y.append((b[i] - sum(low[i][p] * y[p] for p in range(i))) / low[i][i])
    x = [None] * m
    for i in reversed(range(m)):
        x[i] = (y[i] - sum(low[p][i] * x[p] for p in range(i + 1, m))) / low[i][i]
    return jnp.stack(x)


class AndersonState(NamedTuple):
    """History of the mixing.

    Attributes:
      df, dg: [m, K, B] complex ring buffers of residual and image differences.
      gram: [m, m, B] real ``Re(dF^H W^2 dF)``.
      f_prev, g_prev: [K, B] last residual and image.
      count: number of steps taken (scalar int).
    """

    df: jnp.ndarray
    dg: jnp.ndarray
    gram: jnp.ndarray
    f_prev: jnp.ndarray
    g_prev: jnp.ndarray
    count: jnp.ndarray


def anderson_init(x, memory: int, *, batch_first: bool = False) -> AndersonState:
    """Empty history for a state shaped like ``x`` ([K, B], or [B, K] with ``batch_first``)."""
    m = max(memory, 1)
    z = jnp.zeros((m, *x.shape), x.dtype)
    b = x.shape[0] if batch_first else x.shape[-1]
    return AndersonState(
        df=z,
        dg=z,
        gram=jnp.zeros((m, m, b), jnp.real(x).dtype),
        f_prev=jnp.zeros_like(x),
        g_prev=jnp.zeros_like(x),
        count=jnp.zeros((), jnp.int32),
    )


def _dot(a, b, w2, axis):
    """Re <a, b>_W over the state axis -> [B] (real part only: the mixing coefficients are
    real)."""
    if not jnp.iscomplexobj(a):
        return jnp.sum(a * b * w2, axis=axis)
    return jnp.sum((jnp.real(a) * jnp.real(b) + jnp.imag(a) * jnp.imag(b)) * w2, axis=axis)


def anderson_step(
    state: AndersonState,
    x,
    g,
    weight,
    memory: int,
    *,
    reg: float | None = None,
    batch_first: bool = False,
):
    """Next iterate from ``x`` and its image ``g = G(x)``; returns ``(x', state')``.

    Arrays are [K, B] (``weight`` [K, 1]), or [B, K] (``weight`` [1, K]) with
    ``batch_first``. ``memory = 0`` gives the plain iteration ``x' = g``. ``reg`` is the
    Tikhonov term relative to the largest residual difference (default 1e-10 in float64,
    1e-5 in float32).
    """
    if memory == 0:
        return g, state
    m = memory
    if reg is None:
        reg = 1e-10 if jnp.real(x).dtype == jnp.float64 else 1e-5
    f = g - x
    k = state.count
    slot = (k - 1) % m
    w2 = weight * weight
    ax = -1 if batch_first else 0
    df_new = f - state.f_prev
    # Inner products against the *old* ring (plus the new column itself), so no reduction
    # reads the ring after its update. At k = 0 the slot written is not yet valid.
    old_col = jnp.stack([_dot(state.df[i], df_new, w2, ax) for i in range(m)])  # [m, B]
    old_rhs = jnp.stack([_dot(state.df[i], f, w2, ax) for i in range(m)])
    is_slot = (jnp.arange(m) == slot)[:, None]
    col = jnp.where(is_slot, _dot(df_new, df_new, w2, ax)[None], old_col)
    rhs = jnp.where(is_slot, _dot(df_new, f, w2, ax)[None], old_rhs)
    df = state.df.at[slot].set(df_new)
    dg = state.dg.at[slot].set(g - state.g_prev)
    gram = state.gram.at[:, slot].set(col).at[slot, :].set(col)
    n_valid = jnp.minimum(k, m)
    valid = jnp.arange(m) < n_valid  # ring slots filled so far
    eye = jnp.eye(m, dtype=gram.dtype)
    mask = (valid[:, None] & valid[None, :]).astype(gram.dtype)
    diag = jnp.diagonal(gram, axis1=0, axis2=1) * valid[None, :]  # [B, m]
    scale = jnp.max(diag, axis=-1)  # [B]
    a = gram * mask[:, :, None] + (eye * (1 - mask) + reg * eye)[:, :, None] * (
        scale[None, None, :] + 1e-30
    )
    gamma = spd_solve(a, jnp.where(valid[:, None], rhs, 0.0))  # [m, B] real
    # gamma = 0 while the history is empty, so this is g on the first step
    coef = (lambda i: gamma[i][:, None]) if batch_first else (lambda i: gamma[i][None, :])
    x_next = g - sum(coef(i) * dg[i] for i in range(m))
    return x_next, AndersonState(df=df, dg=dg, gram=gram, f_prev=f, g_prev=g, count=k + 1)
