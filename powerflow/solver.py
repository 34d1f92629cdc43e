"""The power-flow solve: inputs, the fixed-point iteration, results.

:func:`solve` is written for one scenario and meant to be :func:`jax.vmap`-ed at the call site;
under ``vmap`` (over injections and controls) it switches to a kernel that carries the batch as
the last, contiguous axis of every array (``custom_vmap``), which is what makes large batches
fast on a CPU. :func:`solve_batch` is that, for leading-batch inputs. Gradients come from
implicit differentiation of the converged fixed point (:mod:`powerflow.implicit`).

Iteration: load and generator currents from the voltages ``x`` of the nodes they connect to
(:mod:`powerflow.loads`); lagged shunt currents (switched capacitors, and the admittance of the
subtree behind each regulator, which scales with the tap) from the previous voltages; the
linear network solved exactly, by a backward/forward sweep (:mod:`powerflow.sweep`) or, on
small feeders, by dense region matrices (:mod:`powerflow.dense`); then Anderson mixing of ``x``
(:mod:`powerflow.anderson`). Starting from zero voltages, the first iteration is the no-load
solution. A scenario has converged when ``max |dV| / Vbase <= tol`` between two iterations
(OpenDSS's test) at the nodes the iteration depends on, which fixes all others; it goes on
iterating with the rest of the batch (each further step moves it by less than ``tol``).
Non-convergence is reported in ``converged`` and ``residual``, never raised.
"""

from __future__ import annotations

from functools import cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from powerflow import sweep
from powerflow.anderson import anderson_init, anderson_step
from powerflow.loads import row_currents
from powerflow.network import Network

__all__ = [
    "Controls",
    "Injections",
    "PowerFlowResult",
    "SolverOptions",
    "default_controls",
    "from_scenario",
    "iteration_map",
    "solve",
    "solve_batch",
]


class Injections(NamedTuple):
    """Power injections of one scenario.

    Attributes:
      load_kw, load_kvar: [L] per load element (kW, kvar consumed), ``network.plan`` order.
      pv_kw, pv_kvar: [G] per PV unit (kW, kvar produced; kvar > 0 injects).
    """

    load_kw: jnp.ndarray
    load_kvar: jnp.ndarray
    pv_kw: jnp.ndarray
    pv_kvar: jnp.ndarray


class Controls(NamedTuple):
    """Volt-VAR controls of one scenario.

    Attributes:
      tap_ratio: [R] turns ratio per regulator group (``1 + (tap - 16) * 0.00625``); a group's
        ratio applies to all its transformers at the group's winding.
      cap_on: [C] per capacitor unit, 1 on, 0 off (fractions interpolate the admittance).
    """

    tap_ratio: jnp.ndarray
    cap_on: jnp.ndarray


class PowerFlowResult(NamedTuple):
    """Solution of one scenario (leading batch axes under vmap / :func:`solve_batch`).

    Attributes:
      voltages: [N] complex node voltages (V, line-to-neutral), ``engine.nodes`` order.
      vpu: [N] magnitudes in per unit of each bus's line-to-neutral base.
      p_loss_kw, q_loss_kvar: total losses of the series power-delivery elements (lines,
        transformers, regulators), shunt capacitors and reactors left out as in OpenDSS's
        ``Circuit.Losses``.
      source_kw, source_kvar: power the source delivers into the circuit.
      converged: ``max |dV|/Vbase <= tol`` was reached.
      iterations: sweeps done.
      residual: last ``max |dV|/Vbase`` (pu).
    """

    voltages: jnp.ndarray
    vpu: jnp.ndarray
    p_loss_kw: jnp.ndarray
    q_loss_kvar: jnp.ndarray
    source_kw: jnp.ndarray
    source_kvar: jnp.ndarray
    converged: jnp.ndarray
    iterations: jnp.ndarray
    residual: jnp.ndarray


class SolverOptions(NamedTuple):
    """Iteration settings (hashable; static under jit).

    Attributes:
      tol: convergence tolerance on ``max |dV| / Vbase`` per iteration (pu).
      max_iter: iteration limit.
      memory: Anderson memory (0: plain sweeps).
      method: ``"auto"`` (the dense kernel where the network has one, else the sweep),
        ``"dense"`` or ``"sweep"``.
    """

    tol: float = 1e-10
    max_iter: int = 100
    memory: int = 3
    method: str = "auto"


def default_controls(net: Network) -> Controls:
    """The compiled taps and capacitor states."""
    return Controls(tap_ratio=net.tap_ratio0, cap_on=net.cap_on0)


def from_scenario(scenario, case, dtype=jnp.float64) -> tuple[Injections, Controls]:
    """Turn a :class:`jaxvvo.opendss.Scenario` (tap positions) into ``(Injections, Controls)``.

    Works on leading batch axes too. ``case`` is the :class:`jaxvvo.cases.VVOCase` (its tap
    range maps positions to ratios).
    """
    f = lambda x: jnp.asarray(np.asarray(x, dtype=float), dtype=dtype)  # noqa: E731
    inj = Injections(
        f(scenario.load_kw), f(scenario.load_kvar), f(scenario.pv_kw), f(scenario.pv_kvar)
    )
    ctrl = Controls(f(case.taps.ratio(np.asarray(scenario.taps))), f(scenario.caps))
    return inj, ctrl


# --------------------------------------------------------------------------- kernel pieces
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


def _iterate(step, x0, wk, opts: SolverOptions, *, batch_first: bool = False):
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
        done = conv | (err <= opts.tol)
        # A converged scenario keeps its input, so later iterations of the batch give it the
        # same voltages again (and mixing of its vanishing residuals cannot upset it).
        x_next = jnp.where(done[bdim], g, x_next)
        x_next = jnp.where(conv[bdim], x, x_next)
        iters = jnp.where(conv, iters, it + 1)
        res = jnp.where(conv, res, err)
        return it + 1, x_next, astate, done, iters, res

    _it, x, _a, conv, iters, res = jax.lax.while_loop(cond, body, state)
    return x, iters, conv, res


def _dense_kernel(net: Network, inj: Injections, ctrl: Controls, opts: SolverOptions):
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
    y, iters, conv, res = _iterate(step, y0, wy, opts, batch_first=True)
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


def _kernel(net: Network, inj: Injections, ctrl: Controls, opts: SolverOptions):
    """Batch-last solve. ``inj``/``ctrl`` leaves [*, B]; returns V [NR, B] and stats [B]."""
    if opts.method != "sweep" and net.plan.dense is not None:
        return _dense_kernel(net, inj, ctrl, opts)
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
        done = conv | (err <= opts.tol)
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


# --------------------------------------------------------------------------- results
def _results(net: Network, inj: Injections, ctrl: Controls, v, stats) -> PowerFlowResult:
    """Outputs of one scenario from its converged row voltages ``v`` [NR]."""
    plan = net.plan
    iters, conv, res = stats
    volts = v[plan.out_rows]
    for pos, rows, coef in plan.recovery:
        volts = volts.at[pos].set(jnp.sum(jnp.asarray(coef, dtype=v.dtype) * v[rows]))
    vpu = jnp.abs(volts) / net.out_base
    add = lambda a: a[..., None]  # noqa: E731
    p, q = _row_powers(net, jax.tree_util.tree_map(add, inj))
    v_rows = _row_voltages(net, v[np.r_[plan.k_rows, plan.ground]][:, None])
    i_rows = _row_currents(net, v_rows, p, q)
    s_rows = jnp.sum(v_rows * jnp.conj(i_rows))
    # The source's power from the currents the network draws at the root (summed by one
    # backward sweep), not from E - V across its stiff impedance, which cancels in float32.
    ratio = add(ctrl.tap_ratio) if plan.n_groups else jnp.ones((1, 1), net.dtype)
    cap_on = add(ctrl.cap_on) if plan.n_caps else jnp.ones((1, 1), net.dtype)
    vb = v[:, None]
    j = _injected(net, i_rows, vb[plan.lag_rows.reshape(-1)].reshape(-1, 3, 1), cap_on)
    jr = sweep.backward(net, j, ratio)[plan.root_rows, 0]
    vr = v[plan.root_rows]
    s_src = jnp.sum(vr * jnp.conj(net.root_yf @ vr + jr))
    vs = v[plan.shunt_rows]  # [s, 3]
    on = jnp.where(
        jnp.asarray(plan.shunt_unit >= 0),
        ctrl.cap_on[np.maximum(plan.shunt_unit, 0)] if plan.n_caps else 1.0,
        1.0,
    )
    s_shunt = jnp.sum(
        on * jnp.sum(vs * jnp.conj(jnp.einsum("sij,sj->si", net.shunt_y, vs)), axis=1)
    )
    # OpenDSS's circuit losses leave shunt elements (capacitors, shunt reactors) out
    s_loss = s_src - s_rows - s_shunt
    return PowerFlowResult(
        voltages=volts,
        vpu=vpu,
        p_loss_kw=jnp.real(s_loss) / 1e3,
        q_loss_kvar=jnp.imag(s_loss) / 1e3,
        source_kw=jnp.real(s_src) / 1e3,
        source_kvar=jnp.imag(s_src) / 1e3,
        converged=conv,
        iterations=iters,
        residual=res,
    )


# --------------------------------------------------------------------------- public API
@cache
def _fixed_point(opts: SolverOptions):
    """``(net, inj, ctrl) -> (V* [NR], (iterations, converged, residual))`` for one scenario,
    batch-last under vmap, implicitly differentiated."""
    from powerflow.implicit import attach_vjp

    @jax.custom_batching.custom_vmap
    def core(net, inj, ctrl):
        add = lambda a: a[..., None]  # noqa: E731
        v, it, conv, res = _kernel(
            net, jax.tree_util.tree_map(add, inj), jax.tree_util.tree_map(add, ctrl), opts
        )
        return v[:, 0], (it[0], conv[0], res[0])

    @core.def_vmap
    def _core_vmap(axis_size, in_batched, net, inj, ctrl):
        net_b, inj_b, ctrl_b = in_batched
        if any(jax.tree_util.tree_leaves(net_b)):
            # perturbed feeders: per-scenario two-ports, generic batching (slower, general)
            # the dense matrices derive from the two-ports: perturbed leaves need the sweep
            sweep_opts = opts._replace(method="sweep")
            out = jax.vmap(lambda n, i, c: _single(n, i, c, sweep_opts))(
                *[
                    _bcast(t, flag, axis_size)
                    for t, flag in ((net, net_b), (inj, inj_b), (ctrl, ctrl_b))
                ]
            )
            return out, jax.tree_util.tree_map(lambda _: True, out)
        last = lambda a, flag: (  # noqa: E731
            jnp.moveaxis(a, 0, -1)
            if flag
            else jnp.broadcast_to(a[..., None], (*a.shape, axis_size))
        )
        inj_l = jax.tree_util.tree_map(last, inj, inj_b)
        ctrl_l = jax.tree_util.tree_map(last, ctrl, ctrl_b)
        v, it, conv, res = _kernel(net, inj_l, ctrl_l, opts)
        out = (jnp.moveaxis(v, -1, 0), (it, conv, res))
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return attach_vjp(core, opts)


def _single(net, inj, ctrl, opts):
    add = lambda a: a[..., None]  # noqa: E731
    v, it, conv, res = _kernel(
        net, jax.tree_util.tree_map(add, inj), jax.tree_util.tree_map(add, ctrl), opts
    )
    return v[:, 0], (it[0], conv[0], res[0])


def _bcast(tree, flags, n):
    return jax.tree_util.tree_map(
        lambda a, f: a if f else jnp.broadcast_to(a, (n, *jnp.shape(a))), tree, flags
    )


def solve(
    network: Network,
    injections: Injections,
    controls: Controls | None = None,
    *,
    tol: float = 1e-10,
    max_iter: int = 100,
    memory: int = 3,
    method: str = "auto",
) -> PowerFlowResult:
    """Solve one scenario (vmap it for a batch).

    Args:
      network: from :func:`powerflow.from_opendss`.
      injections: :class:`Injections` of the scenario.
      controls: :class:`Controls`; the compiled taps and capacitors when ``None``.
      tol: ``max |dV| / Vbase`` between iterations at which a scenario has converged (pu).
      max_iter: iteration limit; scenarios still above ``tol`` report ``converged=False``.
      memory: Anderson memory (0: plain backward/forward sweeps).
      method: ``"auto"``, ``"dense"`` or ``"sweep"`` (see :class:`SolverOptions`); both give
        the same iterates.

    Returns:
      :class:`PowerFlowResult`; differentiable in ``injections``, ``controls`` and the
      network's numeric leaves (implicit differentiation of the fixed point).
    """
    if controls is None:
        controls = default_controls(network)
    if method not in ("auto", "dense", "sweep"):
        raise ValueError(f"method must be 'auto', 'dense' or 'sweep', not {method!r}")
    opts = SolverOptions(float(tol), int(max_iter), int(memory), method)
    v, stats = _fixed_point(opts)(network, injections, controls)
    return _results(network, injections, controls, v, stats)


def solve_batch(
    network: Network,
    injections: Injections,
    controls: Controls | None = None,
    **options,
) -> PowerFlowResult:
    """:func:`solve` over leading batch axes of ``injections``/``controls`` (same as vmap)."""
    if controls is None:
        b = injections.load_kw.shape[0]
        controls = jax.tree_util.tree_map(
            lambda a: jnp.broadcast_to(a, (b, *a.shape)), default_controls(network)
        )
    return jax.vmap(lambda i, c: solve(network, i, c, **options))(injections, controls)
