"""Batch-last kernels of the power flow: the fixed-point iteration for a batch of scenarios.

Arrays carry the batch as their last axis (``[R, B]`` per injection row, ``[NR, B]`` per
state row) in the sweep kernel, and as their first in the dense kernel, whose products are
``[B, n] @ [n, n]``. :func:`kernel` picks one per network (``SolverOptions.method``); both run
:func:`iterate`, Anderson mixing around one step, with per-scenario convergence.
:func:`iteration_map` is one plain sweep for one scenario, the map whose fixed point the
solution is (implicit differentiation uses it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from powerflow import sweep
from powerflow.anderson import anderson_init, anderson_step
from powerflow.loads import row_currents
from powerflow.network import Network
from powerflow.types import Controls, Injections, SolverOptions

__all__ = ["iteration_map", "kernel"]


def _row_powers(net: Network, inj: Injections):
    """[R, B] per-row active and reactive power (W, var) from batch-last injections."""
    b = inj.load_kw.shape[-1]
    fixed_kw = jnp.broadcast_to(net.gen_fixed_kw[:, None], (net.gen_fixed_kw.shape[0], b))
    fixed_kvar = jnp.broadcast_to(net.gen_fixed_kvar[:, None], (net.gen_fixed_kvar.shape[0], b))
    p = jnp.concatenate([inj.load_kw, inj.pv_kw, fixed_kw], axis=0)
    q = jnp.concatenate([inj.load_kvar, inj.pv_kvar, fixed_kvar], axis=0)
    share = 1000.0 * net.row_share[:, None]
    return p[net.row_element] * share, q[net.row_element] * share


def _row_voltages(net: Network, x):
    """[R, B] voltage across each injection row from the injection-node voltages ``x``
    [K + 1, B] (last row ground)."""
    return x[net.plan.row_a] - x[net.plan.row_b]


def _row_currents(net: Network, v_rows, p, q):
    c = lambda a: a[:, None]  # noqa: E731
    return row_currents(
        v_rows,
        p,
        q,
        c(net.row_vbase),
        c(net.row_vmin),
        c(net.row_vmax),
        c(net.row_vlow),
        c(net.row_model),
        c(net.row_sign),
    )


def _injected(net: Network, i_rows, lag_v, cap_on):
    """[NR, B] current sources at every node before the sweep: the loads and generators'
    draw, and the lagged shunts' currents from their voltages ``lag_v`` [n, 3, B]."""
    plan = net.plan
    b = i_rows.shape[-1]
    j = jnp.zeros((plan.n_rows, b), i_rows.dtype)
    j = j.at[plan.inj_a].add(i_rows).at[plan.inj_b].add(-i_rows)
    il = sum(net.lag_y[:, :, k, None] * lag_v[:, k][:, None, :] for k in range(3))  # [n, 3, B]
    unit = np.maximum(plan.lag_unit, 0)
    scale = jnp.where(jnp.asarray(plan.lag_unit >= 0)[:, None], cap_on[unit], 1.0)
    return j.at[plan.lag_rows.reshape(-1)].add((il * scale[:, None, :]).reshape(-1, b))


def _sweep(net: Network, j, v, ratio):
    """Backward sweep, root, forward sweep: the new voltages [NR, B], written over ``v``
    (every node row is set; the buffer is reused so no iteration clears a state array)."""
    plan = net.plan
    j = sweep.backward(net, j, ratio)
    vr = net.root_e[:, None] - sum(
        net.root_z[:, k, None] * j[plan.root_rows[k]][None, :] for k in range(3)
    )
    v = v.at[plan.root_rows].set(vr)  # padded entries point at ground and set it to zero
    return sweep.forward(net, j, v, ratio)


def iterate(step, x0, wk, tol, opts: SolverOptions, *, batch_first: bool = False):
    """Fixed point ``x = step(x)`` with Anderson mixing, per scenario."""
    b = x0.shape[0] if batch_first else x0.shape[-1]
    bdim = (slice(None), None) if batch_first else (None, slice(None))
    state = (
        jnp.zeros((), jnp.int32),
        x0,
        anderson_init(x0, opts.memory, batch_first=batch_first),
        jnp.zeros((b,), bool),
        jnp.zeros((b,), jnp.int32),
        jnp.full((b,), jnp.inf, wk.dtype),
    )

    def cond(s):
        it, _x, _a, conv, _n, _r = s
        return (it < opts.max_iter) & ~jnp.all(conv)

    def body(s):
        it, x, astate, conv, iters, res = s
        g, err = step(x)
        x_next, astate = anderson_step(astate, x, g, wk, opts.memory, batch_first=batch_first)
        done = conv | (err <= tol)
        # A converged scenario keeps its input, so later iterations of the batch give it the
        # same voltages again (and mixing of its vanishing residuals cannot upset it).
        x_next = jnp.where(done[bdim], g, x_next)
        x_next = jnp.where(conv[bdim], x, x_next)
        iters = jnp.where(conv, iters, it + 1)
        res = jnp.where(conv, res, err)
        return it + 1, x_next, astate, done, iters, res

    _it, x, _a, conv, iters, res = jax.lax.while_loop(cond, body, state)
    return x, iters, conv, res


def _dense_kernel(net: Network, inj: Injections, ctrl: Controls, tol, opts: SolverOptions):
    """Solve with the dense row-space region matrices (small feeders, :mod:`.dense`).

    Inputs batch-last like :func:`_kernel`; the iteration runs batch-major (its products are
    ``[B, n] @ [n, n]``) and the result returns batch-last.
    """
    plan, dp = net.plan, net.plan.dense
    cdt = net.root_e.dtype
    b = inj.load_kw.shape[-1]
    ratio = (ctrl.tap_ratio if plan.n_groups else jnp.ones((1, b), net.dtype)).T  # [B, R]
    cap_on = ctrl.cap_on if plan.n_caps else jnp.ones((1, b), net.dtype)
    p, q = _row_powers(net, inj)
    unit = np.maximum(plan.lag_unit, 0)
    lag_scale = jnp.where(jnp.asarray(plan.lag_unit >= 0)[:, None], cap_on[unit], 1.0).T
    consts = (net.row_vbase, net.row_vmin, net.row_vmax, net.row_vlow, net.row_model, net.row_sign)
    per_region = []
    for reg in dp.regions:
        rows = reg.rows
        per_region.append(
            (
                p.T[:, rows],
                q.T[:, rows],
                tuple(c[rows][None, :] for c in consts),
                lag_scale[:, reg.lags],
                net.lag_y[reg.lags],
            )
        )
    # per edge: tap scale per slot [B, 3] (1/t when the tap is on the parent side)
    sigma = []
    for _parent, _off, group, inverse, valid in dp.edges:
        t = ratio[:, group]
        s_ = jnp.where(jnp.asarray(inverse)[None, :], 1.0 / t, t)
        sigma.append(jnp.where(jnp.asarray(valid)[None, :], s_, 0.0))
    wy = jnp.asarray(1.0 / dp.y_base, net.dtype)[None, :]  # per unit of each entry's bus

    def sources(y, k, draws):
        reg = dp.regions[k]
        pr, qr, cr, ls, ly = per_region[k]
        nr, nl = reg.rows.size, reg.lags.size
        blk = y[:, reg.y_start : reg.y_start + reg.y_size]
        parts = []
        if nr:
            parts.append(row_currents(blk[:, :nr], pr, qr, *cr))
        if nl:
            vl = blk[:, nr : nr + 3 * nl].reshape(b, nl, 3)
            il = sum(ly[None, :, :, i] * vl[:, :, i][:, :, None] for i in range(3))
            parts.append((il * ls[:, :, None]).reshape(b, 3 * nl))
        for e in reg.edges:
            parts.append(draws[int(e)])
        return jnp.concatenate(parts, axis=1) if parts else jnp.zeros((b, 0), cdt)

    def step(y):
        draws, srcs = {}, {}
        for k, (reg, (_zt, _ht, kt, _w)) in enumerate(
            zip(dp.regions, net.dense_params, strict=True)
        ):
            srcs[k] = sources(y, k, draws)
            if reg.edge >= 0:
                draws[reg.edge] = sigma[reg.edge] * (srcs[k] @ kt)
        out = {}
        for k in reversed(range(len(dp.regions))):
            reg = dp.regions[k]
            zt, ht, _kt, w = net.dense_params[k]
            o = srcs[k] @ zt + w[None, :]
            if reg.edge >= 0:
                parent_start, off, *_ = dp.edges[reg.edge]
                vp = out[parent_start][:, off : off + 3]
                o = o + (sigma[reg.edge] * vp) @ ht
            out[reg.y_start] = o
        y_new = jnp.concatenate([out[s_] for s_ in sorted(out)], axis=1)
        err = jnp.max(jnp.abs(y_new - y) * wy, axis=1)
        return y_new, err

    y0 = jnp.zeros((b, dp.n_y), cdt)
    y, iters, conv, res = iterate(step, y0, wy, tol, opts, batch_first=True)
    # voltages of every node: one sweep with the converged injections (batch-last)
    i_rows = []
    for k, reg in enumerate(dp.regions):
        if reg.rows.size:
            pr, qr, cr, _ls, _ly = per_region[k]
            blk = y[:, reg.y_start : reg.y_start + reg.rows.size]
            i_rows.append((reg.rows, row_currents(blk, pr, qr, *cr)))
    order = np.concatenate([r for r, _ in i_rows])
    cur = jnp.concatenate([c for _, c in i_rows], axis=1)[:, np.argsort(order)].T
    lag_v = y[:, dp.lag_pos.reshape(-1)].T.reshape(-1, 3, b)
    j = _injected(net, cur, lag_v, cap_on)
    v_full = _sweep(net, j, jnp.zeros((plan.n_rows, b), cdt), ratio.T)
    return v_full, iters, conv, res


def _plain_then_mixed(net, inj, ctrl, tol, opts: SolverOptions):
    """``opts.plain_first`` plain sweeps; the mixed iteration (from scratch) only if some
    scenario has not converged. The predicate is over the whole batch, so under the batch-last
    kernels this is a real branch, not a select."""
    n_plain = min(opts.plain_first, opts.max_iter)
    plain = opts._replace(memory=0, max_iter=n_plain, plain_first=0)
    mixed = opts._replace(plain_first=0)
    first = kernel(net, inj, ctrl, tol, plain)

    def retry(_):
        v2, it2, conv2, res2 = kernel(net, inj, ctrl, tol, mixed)
        v1, it1, conv1, res1 = first  # converged scenarios keep their plain result
        return (
            jnp.where(conv1[None, :], v1, v2),
            jnp.where(conv1, it1, it2 + n_plain),
            conv1 | conv2,
            jnp.where(conv1, res1, res2),
        )

    return jax.lax.cond(jnp.all(first[2]), lambda _: first, retry, None)


def kernel(net: Network, inj: Injections, ctrl: Controls, tol, opts: SolverOptions):
    """Batch-last solve. ``inj``/``ctrl`` leaves [*, B], ``tol`` scalar or [B]; returns
    V [NR, B] and stats [B]."""
    if opts.plain_first and opts.memory:
        return _plain_then_mixed(net, inj, ctrl, tol, opts)
    if opts.method != "sweep" and net.plan.dense is not None:
        return _dense_kernel(net, inj, ctrl, tol, opts)
    if opts.method == "dense":
        raise ValueError(f"network {net.plan.name!r} has no dense kernel (dense_max too small)")
    plan = net.plan
    cdt = net.root_e.dtype
    b = inj.load_kw.shape[-1]
    ratio = ctrl.tap_ratio if plan.n_groups else jnp.ones((1, b), net.dtype)
    cap_on = ctrl.cap_on if plan.n_caps else jnp.ones((1, b), net.dtype)
    p, q = _row_powers(net, inj)
    k_rows = np.r_[plan.k_rows, plan.ground]
    wk = (1.0 / net.base[k_rows])[:, None]
    lag_rows = plan.lag_rows.reshape(-1)
    wl = (1.0 / net.base[lag_rows])[:, None]

    # Zero voltages draw no load current, so the first iteration is the no-load sweep.
    v0 = jnp.zeros((plan.n_rows, b), cdt)
    x0 = jnp.zeros((k_rows.size, b), cdt)
    state = (
        jnp.zeros((), jnp.int32),
        v0,
        x0,
        anderson_init(x0, opts.memory),
        jnp.zeros((b,), bool),
        jnp.zeros((b,), jnp.int32),
        jnp.full((b,), jnp.inf, net.dtype),
    )

    def cond(s):
        it, _v, _x, _a, conv, _n, _r = s
        return (it < opts.max_iter) & ~jnp.all(conv)

    def body(s):
        it, v, x, astate, conv, iters, res = s
        lag_v = v[lag_rows]
        i_rows = _row_currents(net, _row_voltages(net, x), p, q)
        j = _injected(net, i_rows, lag_v.reshape(-1, 3, b), cap_on)
        v = _sweep(net, j, v, ratio)
        g = v[k_rows]
        # The sweep solves the linear network exactly, so every voltage is a linear function
        # of the injection-node voltages and the lagged ones: when those stop moving
        # (OpenDSS's max |dV|/Vbase test), all do.
        err = jnp.maximum(
            jnp.max(jnp.abs(g - x) * wk, axis=0),
            jnp.max(jnp.abs(v[lag_rows] - lag_v) * wl, axis=0),
        )
        x_next, astate = anderson_step(astate, x, g, wk, opts.memory)
        done = conv | (err <= tol)
        # A converged scenario keeps its injection voltages (the sweep then reproduces its
        # solution); freezing the whole state instead would cost a pass over it.
        x_next = jnp.where(done[None, :], g, x_next)
        x_next = jnp.where(conv[None, :], x, x_next)
        iters = jnp.where(conv, iters, it + 1)
        res = jnp.where(conv, res, err)
        return it + 1, v, x_next, astate, done, iters, res

    _it, v, _x, _a, conv, iters, res = jax.lax.while_loop(cond, body, state)
    return v, iters, conv, res


def iteration_map(net: Network, inj: Injections, ctrl: Controls, v):
    """One plain sweep ``V -> Phi(V)`` for one scenario (``v`` [NR]); its fixed point is the
    solution. Used for implicit differentiation."""
    plan = net.plan
    add = lambda a: a[..., None]  # noqa: E731
    inj_b = jax.tree_util.tree_map(add, inj)
    vb = v[:, None]
    ratio = add(ctrl.tap_ratio) if plan.n_groups else jnp.ones((1, 1), net.dtype)
    cap_on = add(ctrl.cap_on) if plan.n_caps else jnp.ones((1, 1), net.dtype)
    p, q = _row_powers(net, inj_b)
    x = vb[np.r_[plan.k_rows, plan.ground]]
    i_rows = _row_currents(net, _row_voltages(net, x), p, q)
    j = _injected(net, i_rows, vb[plan.lag_rows.reshape(-1)].reshape(-1, 3, 1), cap_on)
    return _sweep(net, j, jnp.zeros_like(vb), ratio)[:, 0]
