"""The dense kernel: the fixed-point iteration on small feeders as a few matrix products.

Batch-last like the sweep kernel, in real arithmetic (XLA's real matrix products are about
2.7x faster here than its complex ones): the state is ``[2, n_y, B]`` (real and imaginary
parts of the row-space state of :mod:`powerflow.dense`), each region's product
``[2n, 2m] @ [2m, B]``. Every local entry of a region is a load-model row: a lagged shunt's
entry is a constant-Z row whose "power" is its capacitor's state, with its admittance folded
into the matrices. One iteration (:func:`_step`) is the regions' sources
(:func:`_region_sources`), bottom-up (:func:`_bottom_up`: each region's ``Z @ sources`` and
its draw, times the tap, into its parent) and top-down (:func:`_new_state`: the top voltages
through ``H``). The first iteration, the no-load solution, takes no product; the convergence
test is a chain of elementwise maxima over the entries (XLA's reductions over them cost more
than the iteration's product); the converged state gives every node voltage through the
readout matrices (:func:`_read_out`, no sweep).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from powerflow.dense import DensePlan, RegionMatrices
from powerflow.fixed_point import FixedPoint, iterate, with_plain_first
from powerflow.loads import row_current_parts
from powerflow.network import Network
from powerflow.sources import batch_controls, injection_powers, lag_scale, local_constants
from powerflow.types import Controls, Injections, SolverOptions

__all__ = ["dense_kernel"]


class RegionOperators(NamedTuple):
    """One region's real matrices and load constants for one batch (``m`` state entries,
    ``o`` node rows; each matrix ``[outputs, inputs]`` over real and imaginary parts).

    Attributes:
      size: ``m``, the region's state entries (and sources).
      n_local: its load rows plus 3 per lagged-shunt entry: the entries whose sources are
        currents drawn at their own voltage.
      p, q: [n_local, B] nominal powers (W, var) of those entries (a lag entry: its
        capacitor's state, and no reactive power).
      constants: the load model's row constants (``[n_local, K]`` table, features).
      sources_to_state: [2m (+ 6 below a regulator), 2m] the state's ``Z @ sources`` and,
        below a regulator, the region's draw on it.
      top_to_state: [2m, 6] the state from the top voltages.
      no_load: [2m, 1] the state without sources.
      sources_to_nodes, top_to_nodes: [2o, 2m], [2o, 6] the readout.
      no_load_nodes: [2o, 1].
      root_draw: [6, 2m] at the root, the current the sources draw from the source; else
        ``None``.
    """

    size: int
    n_local: int
    p: jnp.ndarray
    q: jnp.ndarray
    constants: tuple
    sources_to_state: jnp.ndarray
    top_to_state: jnp.ndarray
    no_load: jnp.ndarray
    sources_to_nodes: jnp.ndarray
    top_to_nodes: jnp.ndarray
    no_load_nodes: jnp.ndarray
    root_draw: jnp.ndarray | None


class DenseSystem(NamedTuple):
    """The dense kernel's operators for one batch.

    Attributes:
      plan: the network's :class:`powerflow.dense.DensePlan`.
      regions: per region (bottom-up) its :class:`RegionOperators`.
      tap_scales: per regulator edge [1, 3, B] the tap per slot (``1/t`` with the tap on the
        parent side; 0 on absent slots).
      parent_region: regulator edge -> the region above it.
      state_order: the regions in the order of their state blocks.
      weight: [1, n_y, 1] 1 / Vbase of each state entry.
      batch: ``B``.
      dtype: the network's float dtype.
    """

    plan: DensePlan
    regions: tuple
    tap_scales: tuple
    parent_region: dict
    state_order: np.ndarray
    weight: jnp.ndarray
    batch: int
    dtype: object


def _real_block(m):
    """Complex ``m`` [p, q] as the real [2p, 2q] matrix with ``[Re s, Im s] @ M = [Re(s m),
    Im(s m)]``."""
    re, im = jnp.real(m), jnp.imag(m)
    return jnp.concatenate(
        [jnp.concatenate([re, im], axis=1), jnp.concatenate([-im, re], axis=1)], axis=0
    )


def _fold_lags(mt, ly, nr, nl):
    """Rows ``nr:nr + 3 nl`` of a source matrix ``mt`` taken from lag *currents* to lag
    *voltages*: source ``(e, i)`` is ``sum_j ly[e, i, j] v[e, j]``."""
    blk = mt[nr : nr + 3 * nl].reshape(nl, 3, -1)
    return mt.at[nr : nr + 3 * nl].set(jnp.einsum("eij,eik->ejk", ly, blk).reshape(3 * nl, -1))


def _parts(w):
    """Complex ``w`` [n] as the real column [2n, 1]."""
    return jnp.concatenate([jnp.real(w), jnp.imag(w)])[:, None]


def _region_operators(net: Network, region, mats: RegionMatrices, p, q, scale):
    """A region's :class:`RegionOperators` from its matrices, the rows' powers ``p``, ``q``
    [R, B] and the lagged shunts' factors ``scale`` [n, B]."""
    nr, nl = region.rows.size, region.lags.size
    state_sources, draw_sources, nodes_sources = (
        mats.state_sources,
        mats.draw_sources,
        mats.nodes_sources,
    )
    if nl:
        ly = net.lag_y[region.lags]  # [nl, 3, 3]
        state_sources, draw_sources, nodes_sources = (
            _fold_lags(x, ly, nr, nl) for x in (state_sources, draw_sources, nodes_sources)
        )
    lag_p = jnp.repeat(scale[region.lags], 3, axis=0)  # [3 nl, B]
    below_regulator = region.edge >= 0
    to_state = _real_block(state_sources)
    if below_regulator:  # outputs [Re y, Im y, Re draw, Im draw]
        to_state = jnp.concatenate([to_state, _real_block(draw_sources)], axis=1)
    return RegionOperators(
        size=region.y_size,
        n_local=nr + 3 * nl,
        p=jnp.concatenate([p[region.rows], lag_p]),
        q=jnp.concatenate([q[region.rows], jnp.zeros_like(lag_p)]),
        constants=local_constants(net, region.rows, 3 * nl),
        sources_to_state=to_state.T,
        top_to_state=_real_block(mats.state_top).T,
        no_load=_parts(mats.state_no_load),
        sources_to_nodes=_real_block(nodes_sources).T,
        top_to_nodes=_real_block(mats.nodes_top).T,
        no_load_nodes=_parts(mats.nodes_no_load),
        root_draw=None if below_regulator else _real_block(draw_sources).T,
    )


def _dense_system(net: Network, inj: Injections, ctrl: Controls) -> DenseSystem:
    dp = net.plan.dense
    b = inj.load_kw.shape[-1]
    ratio, cap_on = batch_controls(net, ctrl, b)
    p, q = injection_powers(net, inj)
    scale = lag_scale(net, cap_on)
    regions = tuple(
        _region_operators(net, region, mats, p, q, scale)
        for region, mats in zip(dp.regions, net.dense_params, strict=True)
    )
    tap_scales = []
    for _parent, _off, group, inverse, valid, _ref in dp.edges:
        t = ratio[group]
        s = jnp.where(jnp.asarray(inverse)[:, None], 1.0 / t, t)
        tap_scales.append(jnp.where(jnp.asarray(valid)[:, None], s, 0.0)[None])
    return DenseSystem(
        plan=dp,
        regions=regions,
        tap_scales=tuple(tap_scales),
        parent_region={int(e): k for k, reg in enumerate(dp.regions) for e in reg.edges},
        state_order=np.argsort([reg.y_start for reg in dp.regions], kind="stable"),
        weight=jnp.asarray(1.0 / dp.y_base, net.dtype)[None, :, None],
        batch=b,
        dtype=net.dtype,
    )


def _region_sources(system: DenseSystem, y, k: int, draws):
    """[2m, B] real sources of region ``k`` from the state ``y`` [2, n_y, B] and the draws of
    the regions below it."""
    ops, region = system.regions[k], system.plan.regions[k]
    re, im = [], []
    if ops.n_local:
        blk = y[:, region.y_start : region.y_start + ops.n_local]
        ir, ii = row_current_parts(blk[0], blk[1], ops.p, ops.q, *ops.constants)
        re.append(ir)
        im.append(ii)
    for e in region.edges:
        re.append(draws[int(e)][0])
        im.append(draws[int(e)][1])
    if not re:
        return jnp.zeros((0, system.batch), y.dtype)
    return jnp.concatenate(re + im, axis=0)


def _bottom_up(system: DenseSystem, y):
    """Per region its sources and ``Z @ sources`` [2m, B] (``None`` for the no-load state
    ``y = None``); a region's draw on its regulator goes, times the tap, into its parent's
    sources."""
    b = system.batch
    draws, sources, partial = {}, {}, {}
    for k, region in enumerate(system.plan.regions):
        if y is None:
            sources[k] = partial[k] = None
            continue
        ops = system.regions[k]
        sources[k] = _region_sources(system, y, k, draws)
        if ops.size:
            out = ops.sources_to_state @ sources[k]
        else:
            out = jnp.zeros((ops.sources_to_state.shape[0], b), system.dtype)
        if region.edge >= 0:
            m = ops.size
            draws[region.edge] = _transpose_tap(system, region.edge, out[2 * m :].reshape(2, 3, b))
            out = out[: 2 * m]
        partial[k] = out
    return sources, partial


def _top_voltages(system: DenseSystem, blocks, k: int, matrix):
    """Region ``k``'s top voltages (its parent's block ``blocks``, times the tap) through
    ``matrix``."""
    region = system.plan.regions[k]
    offset = system.plan.edges[region.edge][1]
    parent = blocks[system.parent_region[region.edge]]
    top = _tap(system, region.edge, parent[:, offset : offset + 3])
    return matrix @ top.reshape(6, system.batch)


def _tap(system: DenseSystem, edge: int, v):
    """``T v`` of regulator edge ``edge`` on primary voltages ``v`` [2, 3, B]: the tap per slot,
    against the slot's reference node for a line-to-line unit (``t v + (1 - t) v[ref]``)."""
    s, ref = system.tap_scales[edge], system.plan.edges[edge][5]
    out = s * v
    if (ref < 0).all():
        return out
    rest = [(1.0 - s[:, a]) * v[:, int(r)] if r >= 0 else 0.0 for a, r in enumerate(ref)]
    return out + jnp.stack([jnp.broadcast_to(x, out[:, 0].shape) for x in rest], axis=1)


def _transpose_tap(system: DenseSystem, edge: int, e):
    """``T^T e`` of regulator edge ``edge`` on a region's draw ``e`` [2, 3, B] (see
    :func:`_tap`): the reference node takes ``(1 - t) e``."""
    s, ref = system.tap_scales[edge], system.plan.edges[edge][5]
    out = s * e
    if (ref < 0).all():
        return out
    parts = [out[:, a] for a in range(3)]
    for a, r in enumerate(ref):
        if r >= 0:
            parts[int(r)] = parts[int(r)] + (1.0 - s[:, a]) * e[:, a]
    return jnp.stack(parts, axis=1)


def _new_state(system: DenseSystem, partial):
    """The state [2, n_y, B] from each region's ``Z @ sources``, top-down: the region's top
    voltages or, at the root, its no-load voltages added; and the blocks [2, m, B] per
    region."""
    b = system.batch
    blocks = {}
    for k in reversed(range(len(system.plan.regions))):
        ops = system.regions[k]
        if system.plan.regions[k].edge >= 0:
            add = _top_voltages(system, blocks, k, ops.top_to_state)
        else:
            add = ops.no_load
        out = partial[k]
        out = jnp.broadcast_to(add, (add.shape[0], b)) if out is None else out + add
        blocks[k] = out.reshape(2, ops.size, b)
    return jnp.concatenate([blocks[k] for k in system.state_order], axis=1), blocks


def _step(system: DenseSystem, x, aux):
    """One iteration on the flat state ``x`` [2 n_y, B]: ``(image, max |dV| / Vbase [B],
    aux)``."""
    n_y, b = system.plan.n_y, system.batch
    y = x.reshape(2, n_y, b)
    y_new, _ = _new_state(system, _bottom_up(system, y)[1])
    d = (y_new - y) * system.weight
    d2 = d[0] * d[0] + d[1] * d[1]
    # OpenDSS's test, max |dV| / Vbase, on complex entries
    err = jnp.sqrt(functools.reduce(jnp.maximum, [d2[i] for i in range(n_y)]))
    return y_new.reshape(2 * n_y, b), err, aux


def _read_out(system: DenseSystem, net: Network, x):
    """Every node voltage [NR, B] and the current drawn from the source [3, B] from the
    converged state ``x``: readout products of its sources, and the tops from the state these
    sources give (so the voltages solve the linear network exactly)."""
    b, n_y = system.batch, system.plan.n_y
    sources, partial = _bottom_up(system, x.reshape(2, n_y, b))
    _, blocks = _new_state(system, partial)
    v_rows = jnp.zeros((net.plan.n_rows, b), net.root_e.dtype)
    jr = None
    for k, region in enumerate(system.plan.regions):
        ops, n_out = system.regions[k], region.out_rows.size
        has_sources = sources[k].shape[0]
        out = ops.sources_to_nodes @ sources[k] if has_sources else 0.0
        if region.edge >= 0:
            out = out + _top_voltages(system, blocks, k, ops.top_to_nodes)
        else:
            out = out + ops.no_load_nodes
            jr = ops.root_draw @ sources[k] if has_sources else jnp.zeros((6, b), system.dtype)
        out = jnp.broadcast_to(out, (2 * n_out, b))
        v_rows = v_rows.at[region.out_rows].set(jax.lax.complex(out[:n_out], out[n_out:]))
    return v_rows, jax.lax.complex(jr[:3], jr[3:])


def _warm_state(system: DenseSystem, v0, y1):
    """[2 n_y, B] the state of the row voltages ``v0`` [NR, B]; the no-load state ``y1``
    where a scenario's ``v0`` is all zero (what the first iteration from zero gives), and
    whether it was (``[B]`` bool)."""
    rows = system.plan.y_rows
    y = v0[rows[:, 0]] - v0[rows[:, 1]]  # ground rows are zero
    cold = ~jnp.any(v0 != 0, axis=0)
    y = jnp.concatenate([jnp.real(y), jnp.imag(y)], axis=0).astype(system.dtype)
    return jnp.where(cold[None, :], y1, y), cold


def dense_kernel(net: Network, inj: Injections, ctrl: Controls, tol, opts: SolverOptions, v0=None):
    """Solve with the dense row-space region matrices (small feeders, :mod:`.dense`);
    batch-last, as :func:`powerflow.kernels.kernel` returns: ``(V [NR, B], the current drawn
    from the source [3, B], iterations, converged, residual [B])``; ``v0`` as there.
    Plain-first runs on the compact state, before the readout."""
    system = _dense_system(net, inj, ctrl)
    n_y, b = system.plan.n_y, system.batch
    # the no-load solution (zero voltages draw nothing): the first iteration, without products
    y1, _ = _new_state(system, _bottom_up(system, None)[1])
    y1 = jnp.broadcast_to(y1, (2, n_y, b)).reshape(2 * n_y, b)
    weight = jnp.broadcast_to(system.weight, (2, n_y, 1)).reshape(2 * n_y, 1)
    step = functools.partial(_step, system)
    if v0 is None:
        x0, it0, extra = y1, 1, 0
    else:
        # a warm start's first iteration is a product; a cold scenario among them has had its
        # first (the no-load state) for free, and is counted so
        x0, cold = _warm_state(system, v0, y1)
        it0, extra = 0, cold.astype(jnp.int32)

    def run(o: SolverOptions) -> FixedPoint:
        return iterate(step, x0, weight, tol, o, it0=it0)

    fp = with_plain_first(run, opts)
    v_rows, jr = _read_out(system, net, fp.state)
    return v_rows, jr, fp.iterations + extra, fp.converged, fp.residual
