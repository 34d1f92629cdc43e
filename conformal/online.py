"""EnbPI online: intervals from residual windows and the online update of the windows.

After the ensemble is fitted, :func:`_init` fills each residual window with the last ``T``
training scores of its slot; :func:`_interval` bounds a row from the current windows (MAPIE's
finite-sample quantile levels, see :mod:`conformal.window`); :func:`_observe` records a revealed
value and, every ``s`` rows, replaces the oldest scores by the newest; :func:`_run` does both
over a whole stream in one ``lax.scan``, and :func:`_loo_intervals` bounds the training rows
around their LOO predictions. These are the kernels behind :func:`conformal.make_enbpi`'s
``init``, ``interval``, ``observe``, ``step``, ``run`` and ``loo_intervals``; call them through
the factory. All of it is unbatched over series: vmap at the call site, or pass states with
leading batch axes built by the host-side functions here.

Shapes: ``H`` horizons, ``S`` slots, ``T`` window length, ``s`` update period.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from conformal.config import EnbPIConfig
from conformal.ensemble import EnbPIFit
from conformal.window import (
    Window,
    insert,
    order_statistic,
    order_table,
    slot_positions,
    window_from_history,
)

__all__ = ["OnlineState"]


class OnlineState(NamedTuple):
    """State of the online intervals of one series.

    Attributes:
      window: residual windows with a leading horizon axis (``ring`` [H, S, T], ...).
      recent: [H, H] centres of the last ``H`` rows, ``recent[j]`` issued ``j`` steps ago.
      issued: int32 rows issued so far.
      pending: [H, s] scores waiting for the next update; ``pending_slot`` [H, s] their slots.
      n_pending: [H] int32 pending scores per horizon.

    The quantile order tables and the ``beta`` grid depend only on ``alpha`` and ``T`` and are
    built as constants when a function is traced (:func:`_tables`).
    """

    window: Window
    recent: jax.Array
    issued: jax.Array
    pending: jax.Array
    pending_slot: jax.Array
    n_pending: jax.Array


# ---------------------------------------------------------------------------- intervals
def _levels(config: EnbPIConfig) -> tuple[float, float]:
    """MAPIE's reference levels of the lower and upper order statistics, float64 as MAPIE."""
    if config.score == "absolute":
        level = 1 - config.alpha
        return level, level
    beta = config.alpha / 2 if config.beta is None else config.beta
    return (1 - 2 * beta) * True + beta, 1 - config.alpha + beta


def _tables(config: EnbPIConfig, length: int):
    """Order tables ``k_lo``, ``k_hi`` [T + 1] of the fixed levels and the ``beta`` grid
    (MAPIE's ``linspace(1 - T / (T + 1), alpha, n_betas)``), host float64, trace-time constants."""
    lo_level, hi_level = _levels(config)
    grid = np.linspace(1 - (length / (length + 1)), config.alpha, num=config.n_betas)
    return order_table(lo_level, length), order_table(hi_level, length), grid


def _quantiles_fixed(config, srt, count, k_lo, k_hi):
    """Offsets ``(q_lo, q_hi)`` added to the centre, fixed levels."""
    if config.score == "absolute":
        q = order_statistic(srt, count, k_hi[count])
        return -q, q
    q_lo = order_statistic(srt, count, k_lo[count], largest=True)
    q_hi = order_statistic(srt, count, k_hi[count])
    return q_lo, q_hi


def _quantiles_beta(config, srt, count, betas):
    """Offsets with ``beta`` chosen per step as MAPIE's ``_beta_optimize`` (in-jit levels: the
    indices equal NumPy's when JAX runs in float64). Unlike MAPIE, which raises when the
    chosen ``beta``'s corrected levels need more scores than the window has, such ``beta``
    are left out of the search (short windows); where MAPIE succeeds, nothing changes."""
    dtype = srt.dtype
    n = count.astype(dtype)
    alpha = jnp.asarray(config.alpha, dtype)
    b = betas.astype(dtype)
    length = srt.shape[0]
    i_hi = jnp.ceil((n - 1) * ((1 - alpha) + b)).astype(jnp.int32)
    i_lo = jnp.floor((n - 1) * b).astype(jnp.int32)
    width = srt[jnp.clip(i_hi, 0, length - 1)] - srt[jnp.clip(i_lo, 0, length - 1)]
    k_lo = jnp.ceil(((1 - 2 * b) + b) * (n + 1)).astype(jnp.int32)
    k_hi = jnp.ceil((1 - alpha + b) * (n + 1)).astype(jnp.int32)
    reachable = (k_lo <= count) & (k_hi <= count)
    pick = jnp.argmin(jnp.where(reachable, width, jnp.inf))
    q_lo = order_statistic(srt, count, k_lo[pick], largest=True)
    q_hi = order_statistic(srt, count, k_hi[pick])
    return q_lo, q_hi


def _interval(config: EnbPIConfig, state: OnlineState, center, phase):
    """Bounds of one row from the current windows.

    Args:
      center: [H] ensemble centres of the row.
      phase: int time-of-day phase of the row's first target (horizon ``h`` is at
        ``phase + h``).

    Returns:
      ``(lower, upper)``, each [H]; ``-inf/+inf`` where a window is too short for ``alpha``.
    """
    horizon = center.shape[0]
    slots = config.slot_of(phase + jnp.arange(horizon))
    k_lo, k_hi, betas = _tables(config, state.window.sorted.shape[-1])

    def one(w_sorted, w_count, s):
        srt, count = w_sorted[s], w_count[s]
        if config.optimize_beta:
            return _quantiles_beta(config, srt, count, jnp.asarray(betas))
        return _quantiles_fixed(config, srt, count, jnp.asarray(k_lo), jnp.asarray(k_hi))

    q_lo, q_hi = jax.vmap(one)(state.window.sorted, state.window.count, slots)
    return center + q_lo, center + q_hi


# ---------------------------------------------------------------------------- online
def _window_length(config: EnbPIConfig, n_train: int) -> int:
    """The window length ``T`` used after fitting on ``n_train`` rows (per slot)."""
    per_slot = -(-n_train // config.n_slots)
    return per_slot if config.window is None else min(config.window, per_slot)


def _init(config: EnbPIConfig, fitted: EnbPIFit, phases_train, *, length: int | None = None):
    """The online state after fitting: each window holds its slot's last ``T`` training scores.

    Host-side (needs concrete scores). Leading axes of ``fitted.scores`` beyond [n, H] are batch
    axes (many series on one time axis): the state then carries them on every field, ready for
    ``jax.vmap``.

    Args:
      fitted: the fitted ensemble (``scores`` [..., n, H]).
      phases_train: [n] int time-of-day phase of each training row's first target (ignored
        with one slot).
      length: window length ``T``; default :func:`_window_length`.

    Returns:
      An :class:`OnlineState` of NumPy arrays.
    """
    scores = np.asarray(fitted.scores, dtype=float)
    n, horizon = scores.shape[-2:]
    length = _window_length(config, n) if length is None else int(length)
    window = _horizon_windows(config, scores, phases_train, length, last=True)
    return _fresh_state(config, window, horizon, scores.shape[:-2])


def _horizon_windows(config, scores, phases_train, length, *, last):
    """Windows [..., H, S, T] of each horizon's scores; horizon ``h`` of a row targets the
    phase ``phase + h``. With a set window length the windows take the last (first) ``T``
    *valid* scores of each slot; with ``window=None`` (MAPIE's) missing scores keep their
    places among all training rows."""
    phases_train = np.asarray(phases_train)
    skip = config.window is not None
    batch = scores.shape[:-2]
    flat = scores.reshape((-1, *scores.shape[-2:])) if skip else scores

    def one_horizon(sc, h):
        kw = dict(n_slots=config.n_slots, length=length, last=last)
        slots = config.slot_of(phases_train + h)
        if not skip:
            return window_from_history(sc[..., h], slots, **kw)
        per = [window_from_history(x[:, h], slots, skip_missing=True, **kw) for x in sc]
        return Window(*(np.stack(f).reshape((*batch, *f[0].shape)) for f in zip(*per, strict=True)))

    parts = [one_horizon(flat, h) for h in range(scores.shape[-1])]
    return Window(
        ring=np.stack([w.ring for w in parts], axis=-3),
        sorted=np.stack([w.sorted for w in parts], axis=-3),
        head=np.stack([w.head for w in parts], axis=-2),
        count=np.stack([w.count for w in parts], axis=-2),
    )


def _fresh_state(config, window, horizon, batch=()):
    s = config.update_every

    def full(shape, value, dtype):
        return np.full((*batch, *shape), value, dtype=dtype)

    return OnlineState(
        window=window,
        recent=full((horizon, horizon), 0.0, float),
        issued=full((), 0, np.int32),
        pending=full((horizon, s), 0.0, float),
        pending_slot=full((horizon, s), 0, np.int32),
        n_pending=full((horizon,), 0, np.int32),
    )


def _flush(window, values, slots, n_valid):
    """Insert ``values[:n_valid]`` (one horizon) in order."""

    def body(k, w):
        return insert(w, values[k], slots[k], k < n_valid)

    if values.shape[0] == 1:  # s = 1: no loop
        return body(0, window)
    return jax.lax.fori_loop(0, values.shape[0], body, window)


def _observe(config: EnbPIConfig, state: OnlineState, center, y, phase) -> OnlineState:
    """Record a row's centres and the value ``y`` just revealed at its first target.

    The row's own centre goes to ``recent``; ``y`` closes the horizon-``h`` forecast issued
    ``h`` rows ago, whose score joins the pending scores; every ``s`` rows the pending scores
    replace the oldest ones of their windows.
    """
    horizon = center.shape[0]
    recent = jnp.roll(state.recent, 1, axis=0).at[0].set(center)
    h = jnp.arange(horizon)
    made = recent[h, h]  # horizon-h centre of the row issued h steps ago
    resid = y - made
    score = jnp.abs(resid) if config.score == "absolute" else resid
    valid = h <= state.issued
    score_slot = jnp.full((horizon,), config.slot_of(phase), dtype=jnp.int32)
    pos = state.n_pending
    pending = state.pending.at[h, jnp.clip(pos, 0, config.update_every - 1)].set(
        jnp.where(valid, score, state.pending[h, jnp.clip(pos, 0, config.update_every - 1)])
    )
    pending_slot = state.pending_slot.at[h, jnp.clip(pos, 0, config.update_every - 1)].set(
        score_slot
    )
    n_pending = pos + valid.astype(jnp.int32)
    issued = state.issued + 1
    due = (issued % config.update_every) == 0
    flush = jax.vmap(_flush)
    if config.update_every == 1:
        window = flush(state.window, pending, pending_slot, n_pending)
    else:
        window = jax.lax.cond(
            due, lambda w: flush(w, pending, pending_slot, n_pending), lambda w: w, state.window
        )
    n_pending = jnp.where(due, 0, n_pending)
    return state._replace(
        window=window,
        recent=recent,
        issued=issued,
        pending=pending,
        pending_slot=pending_slot,
        n_pending=n_pending,
    )


def _run(config: EnbPIConfig, state: OnlineState, centers, ys, phases):
    """Online intervals over a stream of rows with precomputed centres (one ``lax.scan``).

    Args:
      centers: [m, H] ensemble centres; ys: [m] first-target values; phases: [m] their
        time-of-day phases.

    Returns:
      ``(state, (lower, upper))``, each [m, H].
    """

    def body(st, inp):
        c, y, s = inp
        lo, hi = _interval(config, st, c, s)
        return _observe(config, st, c, y, s), (lo, hi)

    return jax.lax.scan(body, state, (centers, ys, phases))


def _loo_intervals(
    config: EnbPIConfig,
    fitted: EnbPIFit,
    phases_train,
    *,
    centers=None,
    length: int | None = None,
):
    """Intervals of the training rows around their LOO predictions.

    Row ``i`` uses the window of the last ``T`` valid scores of its slot before ``i``
    (Eq. 13); rows that come before their slot has ``T`` scores use the slot's first ``T``
    scores (which then include their own: the price of giving every training row an interval).
    Rows without a LOO prediction add no score. ``centers``
    defaults to the LOO predictions (NaN, and so NaN bounds, where a row has none); pass
    them with a fallback filled in to bound every row. Leading axes of ``fitted.loo`` and
    ``fitted.scores`` beyond [n, H] are batch axes.

    Returns:
      ``(lower, upper)``, each [..., n, H].
    """
    scores = np.asarray(fitted.scores, dtype=float)
    n, horizon = scores.shape[-2:]
    batch = scores.shape[:-2]
    length = _window_length(config, n) if length is None else int(length)
    phases_train = np.asarray(phases_train)
    seed = _horizon_windows(config, scores, phases_train, length, last=False)
    state = _fresh_state(config, seed, horizon, batch)
    slot_h = np.stack([config.slot_of(phases_train + h) for h in range(horizon)], axis=1)
    # Push every later valid score; the seeding rows (a slot's first T valid ones, or its
    # first T rows with window=None) are in the window already; missing scores never enter.
    flat = scores.reshape(-1, n, horizon)
    push = np.isfinite(flat)
    for b, sc in enumerate(flat):
        for h in range(horizon):
            valid = np.isfinite(sc[:, h]) if config.window is not None else None
            first = slot_positions(
                slot_h[:, h], n_slots=config.n_slots, length=length, last=False, valid=valid
            )
            push[b, first[first >= 0], h] = False
    push = push.reshape(scores.shape)
    scan = partial(_loo_scan, config)
    for _ in batch:
        scan = jax.vmap(scan, in_axes=(0, 0, 0, None, None, 0))
    centers = fitted.loo if centers is None else centers
    return scan(state, jnp.asarray(centers), jnp.asarray(scores), phases_train, slot_h, push)


@partial(jax.jit, static_argnums=0)
def _loo_scan(config, state, centers, scores, phases, slots, push):
    """Scan over training rows: bound each row, then push its scores where ``push``."""

    def body(st, inp):
        c, r, ph, s, p = inp
        lo, hi = _interval(config, st, c, ph)
        window = jax.vmap(insert)(st.window, r, s, p)
        return st._replace(window=window), (lo, hi)

    _, (lo, hi) = jax.lax.scan(body, state, (centers, scores, phases, slots, push))
    return lo, hi
