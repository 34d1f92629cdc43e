"""The power-flow solve: inputs, the fixed-point iteration, results.

:func:`solve` is written for one scenario and meant to be :func:`jax.vmap`-ed at the call site;
under ``vmap`` (over injections and controls) it switches to a kernel that carries the batch as
the last, contiguous axis of every array (``custom_vmap``), which is what makes large batches
fast on a CPU. :func:`solve_batch` calls that kernel directly on leading-batch inputs.
Gradients come from implicit differentiation of the converged fixed point (:mod:`.implicit`).

Iteration (one *sweep* per iteration): load and generator currents from the voltages ``x`` at
the nodes they connect to (:mod:`.loads`), lagged shunt currents (switched capacitors, and
the admittance of the subtree behind each regulator, which scales with the tap) from the
previous voltages, backward and forward sweep (:mod:`.sweep`), then Anderson mixing of ``x``
(:mod:`.anderson`). Starting from zero voltages, the first iteration is the no-load sweep. A scenario has converged when
``max |dV| / Vbase <= tol`` over every node between two iterations (OpenDSS's test); it is then
frozen while the rest of the batch goes on. Non-convergence is reported in
``converged``/``residual``, never raised.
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
    """

    tol: float = 1e-10
    max_iter: int = 100
    memory: int = 3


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
    """[R, B] voltage across each injection row from the injection-node voltages ``x`` [K, B]."""
    xg = jnp.concatenate([x, jnp.zeros_like(x[:1])], axis=0)
    return xg[net.plan.row_a] - xg[net.plan.row_b]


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


def _injected(net: Network, i_rows, v_prev, cap_on):
    """[NR, B] currents drawn at every node before the sweep: loads, generators, lag shunts."""
    plan = net.plan
    b = i_rows.shape[-1]
    k = plan.k_rows.size
    ik = jnp.zeros((k + 1, b), i_rows.dtype)
    ik = ik.at[plan.row_a].add(i_rows).at[plan.row_b].add(-i_rows)
    j = jnp.zeros((plan.n_rows, b), i_rows.dtype).at[plan.k_rows].add(ik[:k])
    rows = plan.lag_rows.reshape(-1)
    vl = v_prev[rows].reshape(-1, 3, b)
    il = jnp.sum(net.lag_y[:, :, :, None] * vl[:, None, :, :], axis=2)  # [n, 3, B]
    unit = jnp.asarray(np.maximum(plan.lag_unit, 0))
    scale = jnp.where(jnp.asarray(plan.lag_unit >= 0)[:, None], cap_on[unit], 1.0)
    return j.at[rows].add((il * scale[:, None, :]).reshape(-1, b))


def _sweep(net: Network, j, ratio):
    """Backward sweep, root, forward sweep: the new voltages [NR, B]."""
    plan = net.plan
    j = sweep.backward(net, j, ratio)
    vr = net.root_e[:, None] - jnp.einsum("ij,jb->ib", net.root_z, j[plan.root_rows])
    v = jnp.zeros_like(j).at[plan.root_rows].set(vr)
    return sweep.forward(net, j, v, ratio)


def _kernel(net: Network, inj: Injections, ctrl: Controls, opts: SolverOptions):
    """Batch-last solve. ``inj``/``ctrl`` leaves [*, B]; returns V [NR, B] and stats [B]."""
    plan = net.plan
    cdt = net.root_e.dtype
    b = inj.load_kw.shape[-1]
    ratio = ctrl.tap_ratio if plan.n_groups else jnp.ones((1, b), net.dtype)
    cap_on = ctrl.cap_on if plan.n_caps else jnp.ones((1, b), net.dtype)
    p, q = _row_powers(net, inj)
    wk = (1.0 / net.base[plan.k_rows])[:, None]
    inv_base = (1.0 / net.base[plan.real_rows])[:, None]
    real_rows = jnp.asarray(plan.real_rows)

    # Zero voltages draw no load current, so the first iteration is the no-load sweep.
    v0 = jnp.zeros((plan.n_rows, b), cdt)
    x0 = jnp.zeros((plan.k_rows.size, b), cdt)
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
        i_rows = _row_currents(net, _row_voltages(net, x), p, q)
        j = _injected(net, i_rows, v, cap_on)
        v_new = _sweep(net, j, ratio)
        g = v_new[plan.k_rows]
        err_k = jnp.max(jnp.abs(g - x) * wk, axis=0)
        err_v = jnp.max(jnp.abs(v_new[real_rows] - v[real_rows]) * inv_base, axis=0)
        err = jnp.maximum(err_k, err_v)
        x_next, astate = anderson_step(astate, x, g, wk, opts.memory)
        done = conv | (err <= opts.tol)
        keep = conv[None, :]
        v = jnp.where(keep, v, v_new)
        x = jnp.where(done[None, :], x, x_next)
        iters = jnp.where(conv, iters, it + 1)
        res = jnp.where(conv, res, err)
        return it + 1, v, x, astate, done, iters, res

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
    i_rows = _row_currents(net, _row_voltages(net, vb[plan.k_rows]), p, q)
    j = _injected(net, i_rows, vb, cap_on)
    return _sweep(net, j, ratio)[:, 0]


# --------------------------------------------------------------------------- results
def _results(net: Network, inj: Injections, ctrl: Controls, v, stats) -> PowerFlowResult:
    """Outputs of one scenario from its converged row voltages ``v`` [NR]."""
    plan = net.plan
    iters, conv, res = stats
    volts = v[plan.out_rows]
    for pos, rows, coef in plan.recovery:
        volts = volts.at[pos].set(jnp.sum(jnp.asarray(coef, dtype=v.dtype) * v[rows]))
    vpu = jnp.abs(volts) / net.out_base
    vr = v[plan.root_rows]
    s_src = jnp.sum(vr * jnp.conj(net.src_y @ (net.src_e - vr)))
    add = lambda a: a[..., None]  # noqa: E731
    p, q = _row_powers(net, jax.tree_util.tree_map(add, inj))
    v_rows = _row_voltages(net, v[plan.k_rows][:, None])
    i_rows = _row_currents(net, v_rows, p, q)
    s_rows = jnp.sum(v_rows * jnp.conj(i_rows))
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
            out = jax.vmap(core.fun)(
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
) -> PowerFlowResult:
    """Solve one scenario (vmap it for a batch).

    Args:
      network: from :func:`powerflow.from_opendss`.
      injections: :class:`Injections` of the scenario.
      controls: :class:`Controls`; the compiled taps and capacitors when ``None``.
      tol: ``max |dV| / Vbase`` between iterations at which a scenario has converged (pu).
      max_iter: iteration limit; scenarios still above ``tol`` report ``converged=False``.
      memory: Anderson memory (0: plain backward/forward sweeps).

    Returns:
      :class:`PowerFlowResult`; differentiable in ``injections``, ``controls`` and the
      network's numeric leaves (implicit differentiation of the fixed point).
    """
    if controls is None:
        controls = default_controls(network)
    opts = SolverOptions(float(tol), int(max_iter), int(memory))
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
