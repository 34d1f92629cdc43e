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
(:mod:`powerflow.anderson`), after plain sweeps first on the dense kernel by default. Starting
from zero voltages, the first iteration is the no-load solution; ``v0`` (a warm start) starts
from given node voltages instead (zeros per scenario: from no load). The outputs (node voltages,
losses, source power) are computed batch-last beside the kernel and carry the derivative of the
same formulas on the implicitly differentiated fixed point (:func:`_results_fast`). A
scenario has converged when ``max |dV| / Vbase <= tol`` between two iterations (OpenDSS's
test) at the nodes the iteration depends on, which fixes all others; it then keeps its inputs
while the rest of the batch goes on. Non-convergence is reported in ``converged`` and
``residual``, never raised.
"""

from __future__ import annotations

import functools
from functools import cache

import chex
import jax
import jax.numpy as jnp
import numpy as np

from powerflow.implicit import attach_vjp
from powerflow.kernels import kernel, root_current
from powerflow.network import IdealStage, Network
from powerflow.sources import (
    batch_controls,
    injection_currents,
    injection_powers,
    injection_voltages,
)
from powerflow.sweep import tap_scales
from powerflow.types import Controls, Injections, PowerFlowResult, SolverOptions

__all__ = [
    "DEFAULT_TOL",
    "PLAIN_FIRST",
    "Controls",
    "Injections",
    "PowerFlowResult",
    "SolverOptions",
    "default_controls",
    "solve",
    "solve_batch",
]

#: :func:`solve`'s default convergence tolerance (``max |dV| / Vbase`` between iterations, pu)
#: per float dtype of the network, also the crosscheck's against OpenDSS: 1e-10 in float64
#: (OpenDSS's own test at Tolerance=1e-10), 1e-6 in float32 (1e-10 is below float32's
#: resolution: such a solve would never report convergence).
DEFAULT_TOL = {"float64": 1e-10, "float32": 1e-6}

#: Plain sweeps tried before Anderson mixing where plain-first is on (:func:`solve`'s
#: ``plain_first``; its default on the dense kernel). On small feeders plain sweeps converge in
#: a few iterations (13-node: 6.7 on average at 1e-5 pu, against 6.0 mixed) and a mixed
#: iteration costs 2-3x a plain one, so plain-first is about 2x faster; scenarios they do not
#: converge still get the mixed iteration, from scratch.
PLAIN_FIRST = 25


def default_controls(net: Network) -> Controls:
    """The compiled taps and capacitor states."""
    return Controls(tap_ratio=net.tap_ratio0, cap_on=net.cap_on0)


# --------------------------------------------------------------------------- results
def _sum0(x):
    """``x.sum(axis=0)``; over a short leading axis as a chain of adds (XLA's CPU reductions
    cost more than the elementwise loop they fuse into), over a long one as XLA's reduction
    (pairwise: a float32 chain over the 8500-node feeder's rows loses 5x in the losses)."""
    if x.shape[0] > 32:
        return jnp.sum(x, axis=0)
    return functools.reduce(jnp.add, [x[i] for i in range(x.shape[0])]) if x.shape[0] else 0.0


def _outputs(net: Network, inj: Injections, ctrl: Controls, v, jr):
    """Outputs from the converged row voltages ``v`` [NR, B] and the current ``jr`` [3, B]
    the network draws from the source, batch-last: ``(voltages [N, B], vpu [N, B], p_loss_kw,
    q_loss_kvar, source_kw, source_kvar [B])``."""
    plan = net.plan
    volts = v[plan.out_rows]
    for pos, rows, coef in plan.recovery:
        c = jnp.asarray(coef, dtype=v.dtype)[:, None]
        volts = volts.at[pos].set(_sum0(c * v[rows]))
    vpu = jnp.abs(volts) / net.out_base[:, None]
    p, q = injection_powers(net, inj)
    v_rows = injection_voltages(net, v[np.r_[plan.k_rows, plan.ground]])
    i_rows = injection_currents(net, v_rows, p, q)
    s_rows = _sum0(v_rows * jnp.conj(i_rows))
    # The source's power from the currents the network draws at the root (what the last
    # sweep summed), not from E - V across its stiff impedance, which cancels in float32.
    vr = v[plan.root_rows]
    yv = [_sum0(net.root_yf[i][:, None] * vr) for i in range(3)]
    s_src = _sum0(vr * jnp.conj(jnp.stack(yv) + jr))
    vs = v[plan.shunt_rows]  # [s, 3, B]
    on = jnp.where(
        jnp.asarray(plan.shunt_unit >= 0)[:, None],
        ctrl.cap_on[np.maximum(plan.shunt_unit, 0)] if plan.n_caps else 1.0,
        1.0,
    )
    ys = [_sum0(jnp.moveaxis(net.shunt_y[:, i][..., None] * vs, 1, 0)) for i in range(3)]
    s_shunt = _sum0(on * _sum0(jnp.moveaxis(vs * jnp.conj(jnp.stack(ys, axis=1)), 1, 0)))
    # OpenDSS's circuit losses leave shunt elements (capacitors, shunt reactors) out
    s_loss = s_src - s_rows - s_shunt
    return (
        volts,
        vpu,
        jnp.real(s_loss) / 1e3,
        jnp.imag(s_loss) / 1e3,
        jnp.real(s_src) / 1e3,
        jnp.imag(s_src) / 1e3,
    )


def _outputs_of(net: Network, inj: Injections, ctrl: Controls, v):
    """:func:`_outputs` of one scenario from ``v`` [NR] alone (the source current from one
    more backward sweep): the function whose derivative the outputs have."""
    add = lambda a: a[..., None]  # noqa: E731
    inj, ctrl, v = jax.tree_util.tree_map(add, (inj, ctrl, v))
    out = _outputs(net, inj, ctrl, v, root_current(net, inj, ctrl, v))
    return tuple(o[..., 0] for o in out)


@jax.custom_jvp
def _results_fast(net: Network, inj: Injections, ctrl: Controls, v, outs):
    """The outputs the kernel computed batch-last, ``outs``, with the derivative of
    :func:`_outputs_of`: under vmap they cost no generic batching of gathers and sweeps, and
    gradients still flow through ``v`` (implicitly differentiated) and the inputs."""
    return outs


@_results_fast.defjvp
def _results_fast_jvp(primals, tangents):
    net, inj, ctrl, v, outs = primals
    dnet, dinj, dctrl, dv, _ = tangents
    _, t = jax.jvp(lambda *a: _outputs_of(*a), (net, inj, ctrl, v), (dnet, dinj, dctrl, dv))
    return outs, t


def _solve_chunk(net: Network, inj: Injections, ctrl: Controls, tol, opts: SolverOptions, v0=None):
    """The batch-last kernel and its outputs: ``(V [NR, B], outputs, iterations, converged,
    residual)``; ``v0`` ``None`` or the [N, B] node voltages to start from."""
    if v0 is not None:
        v0 = _start_rows(net, ctrl, v0)
    v, jr, it, conv, res = kernel(net, inj, ctrl, tol, opts, v0)
    return v, _outputs(net, inj, ctrl, v, jr), it, conv, res


# --------------------------------------------------------------------------- public API
@cache
def _fixed_point(opts: SolverOptions):
    """``(net, inj, ctrl, tol, v0) -> (V* [NR], outputs, (iterations, converged,
    residual))`` for one scenario, batch-last under vmap; ``v0`` ``None`` or the [N] node
    voltages to start from; ``V*`` implicitly differentiated (the outputs carry no gradient
    here: :func:`_results_fast` gives their derivative; the start gets none)."""

    @jax.custom_batching.custom_vmap
    def core(net, inj, ctrl, tol, v0):
        return _single(net, inj, ctrl, tol, opts, v0)

    @core.def_vmap
    def _core_vmap(axis_size, in_batched, net, inj, ctrl, tol, v0):
        net_b, inj_b, ctrl_b, tol_b, v0_b = in_batched
        if any(jax.tree_util.tree_leaves(net_b)):
            # Perturbed feeders: per-scenario two-ports under generic batching (slower, but
            # general); the dense matrices derive from the two-ports, so this takes the sweep.
            sweep_opts = opts._replace(method="sweep")
            pairs = ((net, net_b), (inj, inj_b), (ctrl, ctrl_b), (tol, tol_b), (v0, v0_b))
            out = jax.vmap(lambda n, i, c, t, w: _single(n, i, c, t, sweep_opts, w))(
                *[_bcast(t, flag, axis_size) for t, flag in pairs]
            )
            return out, jax.tree_util.tree_map(lambda _: True, out)
        last = lambda a, flag: (  # noqa: E731
            jnp.moveaxis(a, 0, -1)
            if flag
            else jnp.broadcast_to(a[..., None], (*a.shape, axis_size))
        )
        inj_l = jax.tree_util.tree_map(last, inj, inj_b)
        ctrl_l = jax.tree_util.tree_map(last, ctrl, ctrl_b)
        tol_l = tol if tol_b else jnp.broadcast_to(tol, (axis_size,))
        v0_l = jax.tree_util.tree_map(last, v0, v0_b)
        v, outs, it, conv, res = _chunked(net, inj_l, ctrl_l, tol_l, opts, axis_size, v0_l)
        first = lambda a: jnp.moveaxis(a, -1, 0)  # noqa: E731
        out = (first(v), tuple(first(o) for o in outs), (it, conv, res))
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return attach_vjp(core, opts)


#: Per-chunk state budget (bytes) of the sweep kernel's default chunk. Measured on the 123-node
#: feeder (float32, plain sweeps first, one core): batch 256 in chunks of 54 (a 1 MB budget)
#: took 97 us per solve, in one chunk of 256 55 us, and batch 64 in chunks of 32 64 us; each
#: chunk pays its own loop and plain-first retry, so larger chunks win until the state leaves
#: the (shared) L2/L3 cache.
SWEEP_CHUNK_BYTES = 4 << 20


def chunk_size(net: Network, opts: SolverOptions) -> int:
    """Scenarios per kernel call: ``opts.chunk``, or as many as keep the per-chunk state in
    cache (about 1 MB on the dense kernel, :data:`SWEEP_CHUNK_BYTES` on the sweep)."""
    if opts.chunk:
        return int(opts.chunk)
    plan = net.plan
    itemsize = jnp.dtype(net.root_e.dtype).itemsize
    if plan.dense is not None and opts.method != "sweep":
        # sized for the plain iteration where it runs first (the mixed one is the fallback):
        # 13-node, batch 4096, float64: chunks of 221 take 4.9 us per solve, of 126 5.4 us
        memory = 0 if opts.plain_first else opts.memory
        per = plan.dense.n_y * itemsize * (2 * memory + 8)
    else:
        per = plan.n_rows * itemsize * 3 + plan.k_rows.size * itemsize * (2 * opts.memory + 6)
        return max(1, min(1024, SWEEP_CHUNK_BYTES // max(per, 1)))
    return max(1, min(1024, (1 << 20) // max(per, 1)))


def _chunked(net, inj, ctrl, tol, opts, b, v0=None):
    """The batch-last kernel over a batch of ``b``, one cache-sized chunk after another."""
    c = chunk_size(net, opts)
    if b <= c:
        return _solve_chunk(net, inj, ctrl, tol, opts, v0)
    n = -(-b // c)
    c = -(-b // n)  # balanced chunks: at most n - 1 padded scenarios, not up to c - 1
    pad = n * c - b

    def split(a):  # [..., b] -> [n, ..., c], padding with the last scenario
        a = jnp.concatenate([a, jnp.repeat(a[..., -1:], pad, axis=-1)], axis=-1) if pad else a
        return jnp.moveaxis(a.reshape(*a.shape[:-1], n, c), -2, 0)

    def merge(a):  # [n, ..., c] -> [..., b]
        a = jnp.moveaxis(a, 0, -2)
        return a.reshape(*a.shape[:-2], n * c)[..., :b]

    xs = jax.tree_util.tree_map(split, (inj, ctrl, tol, v0))
    out = jax.lax.map(lambda x: _solve_chunk(net, *x[:3], opts, x[3]), xs)
    return jax.tree_util.tree_map(merge, out)


def _single(net, inj, ctrl, tol, opts, v0=None):
    add = lambda a: a[..., None]  # noqa: E731
    inj, ctrl, v0 = jax.tree_util.tree_map(add, (inj, ctrl, v0))
    v, outs, it, conv, res = _solve_chunk(net, inj, ctrl, tol, opts, v0)
    return v[:, 0], tuple(o[..., 0] for o in outs), (it[0], conv[0], res[0])


def _bcast(tree, flags, n):
    return jax.tree_util.tree_map(
        lambda a, f: a if f else jnp.broadcast_to(a, (n, *jnp.shape(a))), tree, flags
    )


def _check_shapes(network: Network, inj: Injections, ctrl: Controls) -> None:
    """Each input's per-scenario shape, at trace time; a ``ValueError`` names the field."""
    plan = network.plan
    want = {
        "load_kw": plan.n_loads,
        "load_kvar": plan.n_loads,
        "pv_kw": plan.n_pvs,
        "pv_kvar": plan.n_pvs,
        "tap_ratio": plan.n_groups,
        "cap_on": plan.n_caps,
    }
    got = {**inj._asdict(), **ctrl._asdict()}
    for name, n in want.items():
        chex.assert_shape(
            got[name],
            (n,),
            custom_message=(
                f"network {plan.name!r}: {name} has shape {jnp.shape(got[name])} per "
                f"scenario, expected ({n},)"
            ),
            exception_type=ValueError,
        )


def solve(
    network: Network,
    injections: Injections,
    controls: Controls | None = None,
    *,
    tol: float | None = None,
    max_iter: int = 100,
    memory: int = 3,
    method: str = "auto",
    chunk: int = 0,
    plain_first: int | None = None,
    v0=None,
) -> PowerFlowResult:
    """Solve one scenario (vmap it for a batch).

    Args:
      network: from :func:`powerflow_network`.
      injections: :class:`Injections` of the scenario.
      controls: :class:`Controls`; the compiled taps and capacitors when ``None``.
      tol: ``max |dV| / Vbase`` between iterations at which a scenario has converged (pu);
        an input, not a compile-time constant. ``None``: :data:`DEFAULT_TOL` of the
        network's dtype.
      max_iter: iteration limit; scenarios still above ``tol`` report ``converged=False``.
      memory: Anderson memory (0: plain backward/forward sweeps).
      method: ``"auto"``, ``"dense"`` or ``"sweep"`` (see :class:`SolverOptions`); both give
        the same iterates.
      chunk: scenarios per kernel call under vmap (0: sized to the cache; see
        :class:`SolverOptions`).
      plain_first: try this many plain sweeps before mixing (see :class:`SolverOptions`):
        on feeders where plain sweeps converge (13-, 123-node at normal load) this is faster.
        ``None``: :data:`PLAIN_FIRST` on the dense kernel (small feeders), 0 on the sweep.
      v0: [N] complex node voltages to start from (V, line-to-neutral, the order of
        ``PowerFlowResult.voltages``, i.e. ``OpenDSSCase.nodes``), e.g. the previous
        half-hour's solution: a warm start. ``None`` (or all zeros): from no load. It changes
        the iterates, not the fixed point nor its gradient (``v0`` gets none).

    Returns:
      :class:`PowerFlowResult`; differentiable in ``injections``, ``controls`` and the
      network's numeric leaves (implicit differentiation of the fixed point).
    """
    if method not in ("auto", "dense", "sweep"):
        raise ValueError(f"method must be 'auto', 'dense' or 'sweep', not {method!r}")
    # jitted here so that a plain call does not pay op-by-op dispatch (about 2 s per call on
    # the 13-node feeder, against 1 ms); under an outer jit, vmap or grad this is inlined
    return _solve_jit(
        network,
        injections,
        controls,
        tol=tol,
        max_iter=int(max_iter),
        memory=int(memory),
        method=method,
        chunk=int(chunk),
        plain_first=int(_plain_first(network, method, plain_first)),
        v0=v0,
    )


def _plain_first(network: Network, method: str, plain_first: int | None) -> int:
    if plain_first is not None:
        return plain_first
    dense = network.plan.dense is not None and method != "sweep"
    return PLAIN_FIRST if dense else 0


@functools.partial(
    jax.jit, static_argnames=("max_iter", "memory", "method", "chunk", "plain_first")
)
def _solve_jit(
    network, injections, controls, *, tol, max_iter, memory, method, chunk, plain_first, v0
):
    if controls is None:
        controls = default_controls(network)
    _check_shapes(network, injections, controls)
    opts = SolverOptions(max_iter, memory, method, chunk, plain_first)
    if tol is None:
        tol = DEFAULT_TOL["float64" if network.dtype == jnp.float64 else "float32"]
    tol = jnp.asarray(tol, dtype=network.dtype)
    if v0 is not None:
        _check_start(network, v0)
        v0 = jax.lax.stop_gradient(jnp.asarray(v0).astype(network.root_e.dtype))
    v, outs, (iters, conv, res) = _fixed_point(opts)(network, injections, controls, tol, v0)
    outs = _results_fast(network, injections, controls, v, jax.lax.stop_gradient(outs))
    return PowerFlowResult(*outs, converged=conv, iterations=iters, residual=res)


def _check_start(network: Network, v0) -> None:
    """``v0``'s per-scenario shape, at trace time; a ``ValueError`` names it."""
    n = network.plan.out_rows.size
    chex.assert_shape(
        v0,
        (n,),
        custom_message=(
            f"network {network.plan.name!r}: v0 has shape {jnp.shape(v0)} per scenario, "
            f"expected ({n},), one voltage per node"
        ),
        exception_type=ValueError,
    )


def _start_rows(net: Network, ctrl: Controls, v0):
    """[NR, B] row voltages of the node voltages ``v0`` [N, B], batch-last (a node eliminated
    from the rows is left out; ground stays zero); a regulator's internal primary rows, which
    are no node, from its secondary through the tap (the dense kernel's state holds them)."""
    plan = net.plan
    n = plan.out_rows.size
    keep = plan.out_rows != plan.ground
    src = np.full(plan.n_rows, n)  # the appended zero
    src[plan.out_rows[keep]] = np.flatnonzero(keep)
    v0 = v0.astype(net.root_e.dtype)
    rows = jnp.concatenate([v0, jnp.zeros_like(v0[:1])])[src]
    covered = src < n
    b = v0.shape[-1]
    ratio = None
    for stage in plan.stages:
        if isinstance(stage, IdealStage):
            fill = ~covered[stage.parent] & covered[stage.child] & (stage.parent != plan.ground)
            if fill.any():
                if ratio is None:
                    ratio = batch_controls(net, ctrl, b)[0]
                scale = tap_scales(stage, ratio)[fill]
                scale = scale.astype(rows.real.dtype)
                prim = rows[stage.child[fill]] / scale
                if stage.ref_child is not None:  # V_m = T^-1 V_d, against the reference
                    prim = prim + (1.0 - 1.0 / scale) * rows[stage.ref_child[fill]]
                rows = rows.at[stage.parent[fill]].set(prim)
    return rows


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
