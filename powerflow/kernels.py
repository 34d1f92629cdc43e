"""Batch-last kernels of the power flow: the fixed-point iteration for a batch of scenarios.

Arrays carry the batch as their last axis (``[R, B]`` per injection row, ``[NR, B]`` per
state row in the sweep kernel; ``[2, n_y, B]``, real and imaginary parts, in the dense kernel,
whose products are ``[2n, 2m] @ [2m, B]``). :func:`kernel` picks one per network
(``SolverOptions.method``); both run Anderson mixing around one step, with per-scenario
convergence, optionally after plain sweeps (:func:`_plain_then_mixed`), and return the node
voltages and the current drawn from the source.
:func:`iteration_map` is one plain sweep for one scenario, the map whose fixed point the
solution is (implicit differentiation uses it).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from powerflow import sweep
from powerflow.anderson import anderson_init, anderson_step
from powerflow.loads import row_current_parts, row_currents
from powerflow.network import Network
from powerflow.types import Controls, Injections, SolverOptions

__all__ = ["iteration_map", "kernel", "root_current"]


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
    (every node row is set; the buffer is reused so no iteration clears a state array), and
    the current the network draws from the source [3, B] (root rows)."""
    plan = net.plan
    j = sweep.backward(net, j, ratio)
    jr = j[plan.root_rows]
    vr = net.root_e[:, None] - sum(net.root_z[:, k, None] * jr[k][None, :] for k in range(3))
    v = v.at[plan.root_rows].set(vr)  # padded entries point at ground and set it to zero
    return sweep.forward(net, j, v, ratio), jr


def iterate(step, x0, wk, tol, opts: SolverOptions, *, batch_first: bool = False, it0: int = 0):
    """Fixed point ``x = step(x)`` with Anderson mixing, per scenario; ``it0`` iterations
    already done (they count towards ``max_iter`` and the reported iterations)."""
    b = x0.shape[0] if batch_first else x0.shape[-1]
    bdim = (slice(None), None) if batch_first else (None, slice(None))
    state = (
        jnp.asarray(it0, jnp.int32),
        x0,
        anderson_init(x0, opts.memory, batch_first=batch_first),
        jnp.zeros((b,), bool),
        jnp.full((b,), it0, jnp.int32),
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


def _dense_kernel(net: Network, inj: Injections, ctrl: Controls, tol, opts: SolverOptions):
    """Solve with the dense row-space region matrices (small feeders, :mod:`.dense`).

    Batch-last like the sweep kernel, in real arithmetic (XLA's real matrix products are
    about 2.7x faster here than its complex ones): the state is ``[2, n_y, B]`` (real and
    imaginary parts), each region's product ``[2n, 2m] @ [2m, B]``. Every local entry of a
    region is a load-model row: a lagged shunt's entry is a constant-Z row whose "power" is
    its capacitor's state, with its admittance folded into the matrices. The first
    iteration, the no-load solution, takes no product; the convergence test is a chain of
    elementwise maxima over the entries (XLA's reductions over them cost more than the
    iteration's product); the converged state gives every node voltage through the readout
    matrices (no sweep).
    """
    plan, dp = net.plan, net.plan.dense
    b = inj.load_kw.shape[-1]
    fdt = net.dtype
    ratio = ctrl.tap_ratio if plan.n_groups else jnp.ones((1, b), fdt)  # [R, B]
    cap_on = ctrl.cap_on if plan.n_caps else jnp.ones((1, b), fdt)
    p, q = _row_powers(net, inj)
    unit = np.maximum(plan.lag_unit, 0)
    lag_scale = jnp.where(jnp.asarray(plan.lag_unit >= 0)[:, None], cap_on[unit], 1.0)
    row_consts = (
        net.row_vbase,
        net.row_vmin,
        net.row_vmax,
        net.row_vlow,
        net.row_model,
        net.row_sign,
    )
    lag_consts = (1.0, 0.95, 1.05, 0.5, 2, 1.0)  # constant Z with z = 1 / vbase^2 = 1
    regions = []
    for reg, (zt, ht, kt, w, zrt, hrt, wr) in zip(dp.regions, net.dense_params, strict=True):
        nr, nl = reg.rows.size, reg.lags.size
        if nl:
            ly = net.lag_y[reg.lags]  # [nl, 3, 3]
            zt, kt, zrt = (_fold_lags(x, ly, nr, nl) for x in (zt, kt, zrt))
        ls = jnp.repeat(lag_scale[reg.lags], 3, axis=0)  # [3 nl, B]
        has_edge = reg.edge >= 0
        mz = _real_block(zt)
        if has_edge:  # outputs [Re y, Im y, Re draw, Im draw]
            mz = jnp.concatenate([mz, _real_block(kt)], axis=1)
        regions.append(
            dict(
                m=reg.y_size,
                n_loc=nr + 3 * nl,
                p=jnp.concatenate([p[reg.rows], ls]),
                q=jnp.concatenate([q[reg.rows], jnp.zeros_like(ls)]),
                c=tuple(
                    jnp.concatenate([c[reg.rows], jnp.full((3 * nl,), lc, c.dtype)])[:, None]
                    for c, lc in zip(row_consts, lag_consts, strict=True)
                ),
                mz=mz.T,
                h=_real_block(ht).T,
                w=jnp.concatenate([jnp.real(w), jnp.imag(w)])[:, None],
                mr=_real_block(zrt).T,
                mj=None if has_edge else _real_block(kt).T,
                hr=_real_block(hrt).T,
                wr=jnp.concatenate([jnp.real(wr), jnp.imag(wr)])[:, None],
            )
        )
    # per edge: tap scale per slot [1, 3, B] (1/t when the tap is on the parent side)
    sigma = []
    for _parent, _off, group, inverse, valid in dp.edges:
        t = ratio[group]
        s_ = jnp.where(jnp.asarray(inverse)[:, None], 1.0 / t, t)
        sigma.append(jnp.where(jnp.asarray(valid)[:, None], s_, 0.0)[None])
    parent_of = {int(e): k for k, reg in enumerate(dp.regions) for e in reg.edges}
    order = np.argsort([reg.y_start for reg in dp.regions], kind="stable")  # state order
    wy = jnp.asarray(1.0 / dp.y_base, fdt)[None, :, None]

    def sources(y, k, draws):
        """[2m, B] real sources of region ``k`` from the state ``y`` [2, n_y, B]."""
        r, reg = regions[k], dp.regions[k]
        re, im = [], []
        if r["n_loc"]:
            blk = y[:, reg.y_start : reg.y_start + r["n_loc"]]
            ir, ii = row_current_parts(blk[0], blk[1], r["p"], r["q"], *r["c"])
            re.append(ir)
            im.append(ii)
        for e in reg.edges:
            re.append(draws[int(e)][0])
            im.append(draws[int(e)][1])
        if not re:
            return jnp.zeros((0, b), y.dtype)
        return jnp.concatenate(re + im, axis=0)

    def bottom_up(y):
        """Per region its sources and ``Z @ sources`` [2m, B] (None for the no-load state);
        a region's draw on its regulator goes, times the tap, into its parent's sources."""
        draws, srcs, partial = {}, {}, {}
        for k, reg in enumerate(dp.regions):
            if y is None:
                srcs[k] = partial[k] = None
                continue
            m = regions[k]["m"]
            srcs[k] = sources(y, k, draws)
            o = regions[k]["mz"] @ srcs[k] if m else jnp.zeros((regions[k]["mz"].shape[0], b), fdt)
            if reg.edge >= 0:
                draws[reg.edge] = sigma[reg.edge] * o[2 * m :].reshape(2, 3, b)
                o = o[: 2 * m]
            partial[k] = o
        return srcs, partial

    def top_in(out, k, h):
        """Region ``k``'s top voltages (its parent's, times the tap) through ``h``."""
        reg = dp.regions[k]
        off = dp.edges[reg.edge][1]
        vp = out[parent_of[reg.edge]][:, off : off + 3] * sigma[reg.edge]
        return h @ vp.reshape(6, b)

    def new_state(partial):
        """The state [2, n_y, B] from each region's ``Z @ sources``, top-down: the region's
        top voltages or, at the root, its no-load voltages added. Also its blocks."""
        out = {}
        for k in reversed(range(len(dp.regions))):
            r = regions[k]
            add = top_in(out, k, r["h"]) if dp.regions[k].edge >= 0 else r["w"]
            o = partial[k]
            o = jnp.broadcast_to(add, (add.shape[0], b)) if o is None else o + add
            out[k] = o.reshape(2, r["m"], b)
        return jnp.concatenate([out[k] for k in order], axis=1), out

    def step(x):
        y = x.reshape(2, dp.n_y, b)
        y_new, _ = new_state(bottom_up(y)[1])
        d = (y_new - y) * wy
        d2 = d[0] * d[0] + d[1] * d[1]
        # OpenDSS's test, max |dV| / Vbase, on complex entries
        err = jnp.sqrt(functools.reduce(jnp.maximum, [d2[i] for i in range(dp.n_y)]))
        return y_new.reshape(2 * dp.n_y, b), err

    # the no-load solution (zero voltages draw nothing): the first iteration, without products
    y1, _ = new_state(bottom_up(None)[1])
    w_flat = jnp.broadcast_to(wy, (2, dp.n_y, 1)).reshape(2 * dp.n_y, 1)
    x1 = y1.reshape(2 * dp.n_y, b)

    def run(o):
        x, iters, conv, res = iterate(step, x1, w_flat, tol, o, it0=1)
        return (x,), iters, conv, res

    if opts.plain_first and opts.memory:
        # the branch on the compact state, before the readout
        (x,), iters, conv, res = _plain_then_mixed(run, opts)
    else:
        (x,), iters, conv, res = run(opts)
    # every node voltage from the converged state's sources: readout products, and the tops
    # from the state these sources give (so the voltages solve the linear network exactly)
    srcs, partial = bottom_up(x.reshape(2, dp.n_y, b))
    _, state = new_state(partial)
    v_rows = jnp.zeros((plan.n_rows, b), net.root_e.dtype)
    jr = None
    for k, reg in enumerate(dp.regions):
        r, n_out = regions[k], reg.out_rows.size
        o = r["mr"] @ srcs[k] if srcs[k].shape[0] else 0.0
        if reg.edge >= 0:
            o = o + top_in(state, k, r["hr"])
        else:
            o = o + r["wr"]
            jr = r["mj"] @ srcs[k] if srcs[k].shape[0] else jnp.zeros((6, b), fdt)
        o = jnp.broadcast_to(o, (2 * n_out, b))
        v_rows = v_rows.at[reg.out_rows].set(jax.lax.complex(o[:n_out], o[n_out:]))
    return v_rows, jax.lax.complex(jr[:3], jr[3:]), iters, conv, res


def _plain_then_mixed(run, opts: SolverOptions):
    """``opts.plain_first`` plain iterations of ``run(opts) -> (states, iterations,
    converged, residual)`` (batch-last states); the mixed iteration (from scratch, with the
    iterations left of ``max_iter``) only if some scenario has not converged. The predicate
    is over the whole batch, so under the batch-last kernels this is a real branch, not a
    select; the states should be small (the branch copies them)."""
    n_plain = min(opts.plain_first, opts.max_iter)
    plain = opts._replace(memory=0, max_iter=n_plain, plain_first=0)
    mixed = opts._replace(plain_first=0, max_iter=opts.max_iter - n_plain)
    first = run(plain)
    if mixed.max_iter <= 0:
        return first

    def retry(_):
        s2, it2, conv2, res2 = run(mixed)
        s1, it1, conv1, res1 = first  # converged scenarios keep their plain result
        return (
            tuple(jnp.where(conv1, a, c) for a, c in zip(s1, s2, strict=True)),
            jnp.where(conv1, it1, it2 + n_plain),
            conv1 | conv2,
            jnp.where(conv1, res1, res2),
        )

    return jax.lax.cond(jnp.all(first[2]), lambda _: first, retry, None)


def kernel(net: Network, inj: Injections, ctrl: Controls, tol, opts: SolverOptions):
    """Batch-last solve. ``inj``/``ctrl`` leaves [*, B], ``tol`` scalar or [B]; returns
    V [NR, B], the current drawn from the source [3, B] (root rows) and stats [B]
    (iterations, converged, residual)."""
    if opts.method != "sweep" and net.plan.dense is not None:
        return _dense_kernel(net, inj, ctrl, tol, opts)
    if opts.method == "dense":
        raise ValueError(f"network {net.plan.name!r} has no dense kernel (dense_max too small)")
    if opts.plain_first and opts.memory:

        def run(o):
            v, jr, it, conv, res = _sweep_kernel(net, inj, ctrl, tol, o)
            return (v, jr), it, conv, res

        (v, jr), it, conv, res = _plain_then_mixed(run, opts)
        return v, jr, it, conv, res
    return _sweep_kernel(net, inj, ctrl, tol, opts)


def _sweep_kernel(net: Network, inj: Injections, ctrl: Controls, tol, opts: SolverOptions):
    """The backward/forward sweep kernel (:func:`kernel` without plain-first)."""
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
        jnp.zeros((3, b), cdt),
        x0,
        anderson_init(x0, opts.memory),
        jnp.zeros((b,), bool),
        jnp.zeros((b,), jnp.int32),
        jnp.full((b,), jnp.inf, net.dtype),
    )

    def cond(s):
        it, _v, _j, _x, _a, conv, _n, _r = s
        return (it < opts.max_iter) & ~jnp.all(conv)

    def body(s):
        it, v, _j, x, astate, conv, iters, res = s
        lag_v = v[lag_rows]
        i_rows = _row_currents(net, _row_voltages(net, x), p, q)
        j = _injected(net, i_rows, lag_v.reshape(-1, 3, b), cap_on)
        v, jr = _sweep(net, j, v, ratio)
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
        return it + 1, v, jr, x_next, astate, done, iters, res

    # the source current of the last sweep (the same sources as v), so no extra sweep
    _it, v, jr, _x, _a, conv, iters, res = jax.lax.while_loop(cond, body, state)
    return v, jr, iters, conv, res


def _sources_at(net: Network, inj: Injections, ctrl: Controls, v):
    """The current sources [NR, B] the row voltages ``v`` [NR, B] give (loads, generators,
    lagged shunts), and the tap ratios [R, B]: the input of one sweep."""
    plan = net.plan
    b = v.shape[-1]
    p, q = _row_powers(net, inj)
    i_rows = _row_currents(net, _row_voltages(net, v[np.r_[plan.k_rows, plan.ground]]), p, q)
    ratio = ctrl.tap_ratio if plan.n_groups else jnp.ones((1, b), net.dtype)
    cap_on = ctrl.cap_on if plan.n_caps else jnp.ones((1, b), net.dtype)
    return _injected(net, i_rows, v[plan.lag_rows.reshape(-1)].reshape(-1, 3, b), cap_on), ratio


def root_current(net: Network, inj: Injections, ctrl: Controls, v):
    """[3, B] current the network's sources draw from the source (root rows), from the row
    voltages ``v`` [NR, B]: one backward sweep."""
    j, ratio = _sources_at(net, inj, ctrl, v)
    return sweep.backward(net, j, ratio)[net.plan.root_rows]


def iteration_map(net: Network, inj: Injections, ctrl: Controls, v):
    """One plain sweep ``V -> Phi(V)`` for one scenario (``v`` [NR]); its fixed point is the
    solution. Used for implicit differentiation."""
    add = lambda a: a[..., None]  # noqa: E731
    vb = v[:, None]
    j, ratio = _sources_at(net, *jax.tree_util.tree_map(add, (inj, ctrl)), vb)
    return _sweep(net, j, jnp.zeros_like(vb), ratio)[0][:, 0]
