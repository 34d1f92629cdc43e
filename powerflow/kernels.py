"""Batch-last kernels of the power flow: the fixed-point iteration for a batch of scenarios.

Arrays carry the batch as their last axis (``[R, B]`` per injection row, ``[NR, B]`` per
state row in the sweep kernel; ``[2, n_y, B]``, real and imaginary parts, in the dense kernel
of :mod:`powerflow.dense_kernel`). :func:`kernel` picks one per network
(``SolverOptions.method``); both run the loop of :mod:`powerflow.fixed_point` (Anderson mixing
around one step, per-scenario convergence, optionally after plain sweeps) and return the node
voltages and the current drawn from the source. :func:`iteration_map` is one plain sweep for
one scenario, the map whose fixed point the solution is (implicit differentiation uses it);
:func:`root_current` the current one more backward sweep draws from the source.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from powerflow import sweep
from powerflow.dense_kernel import dense_kernel
from powerflow.fixed_point import FixedPoint, iterate, with_plain_first
from powerflow.network import Network
from powerflow.sources import (
    batch_controls,
    injection_currents,
    injection_powers,
    injection_voltages,
    node_sources,
    sweep_sources,
)
from powerflow.types import Controls, Injections, SolverOptions

__all__ = ["iteration_map", "kernel", "root_current"]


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


def kernel(net: Network, inj: Injections, ctrl: Controls, tol, opts: SolverOptions, v0=None):
    """Batch-last solve. ``inj``/``ctrl`` leaves [*, B], ``tol`` scalar or [B], ``v0``
    ``None`` (start from no load) or [NR, B] row voltages to start from (a scenario whose
    rows are all zero starts from no load); returns V [NR, B], the current drawn from the
    source [3, B] (root rows) and stats [B] (iterations, converged, residual)."""
    if opts.method != "sweep" and net.plan.dense is not None:
        return dense_kernel(net, inj, ctrl, tol, opts, v0)
    if opts.method == "dense":
        raise ValueError(f"network {net.plan.name!r} has no dense kernel (dense_max too small)")
    fp = with_plain_first(lambda o: _sweep_iteration(net, inj, ctrl, tol, o, v0), opts)
    v, jr = fp.aux
    return v, jr, fp.iterations, fp.converged, fp.residual


def _sweep_iteration(
    net: Network, inj: Injections, ctrl: Controls, tol, opts: SolverOptions, v0=None
) -> FixedPoint:
    """The backward/forward sweep kernel's iteration: Anderson mixing of the injection-node
    voltages; its ``aux`` the node voltages [NR, B] and the source current [3, B] of the last
    sweep (the same sources as the voltages, so no extra sweep)."""
    plan = net.plan
    cdt = net.root_e.dtype
    b = inj.load_kw.shape[-1]
    ratio, cap_on = batch_controls(net, ctrl, b)
    p, q = injection_powers(net, inj)
    k_rows = np.r_[plan.k_rows, plan.ground]
    weight = (1.0 / net.base[k_rows])[:, None]
    lag_rows = plan.lag_rows.reshape(-1)
    lag_weight = (1.0 / net.base[lag_rows])[:, None]

    def step(x, aux):
        v, _jr = aux
        lag_v = v[lag_rows]
        i_rows = injection_currents(net, injection_voltages(net, x), p, q)
        j = node_sources(net, i_rows, lag_v.reshape(-1, 3, b), cap_on)
        v, jr = _sweep(net, j, v, ratio)
        g = v[k_rows]
        # The sweep solves the linear network exactly, so every voltage is a linear function
        # of the injection-node voltages and the lagged ones: when those stop moving
        # (OpenDSS's max |dV|/Vbase test), all do.
        err = jnp.maximum(
            jnp.max(jnp.abs(g - x) * weight, axis=0),
            jnp.max(jnp.abs(v[lag_rows] - lag_v) * lag_weight, axis=0),
        )
        return g, err, (v, jr)

    # Zero voltages draw no load current, so the first iteration is the no-load sweep; a
    # warm start reads the injection nodes' and the lagged shunts' voltages off ``v0``.
    v_start = jnp.zeros((plan.n_rows, b), cdt) if v0 is None else v0.astype(cdt)
    aux0 = (v_start, jnp.zeros((3, b), cdt))
    fp = iterate(step, v_start[k_rows], weight, tol, opts, aux0=aux0)
    # the node voltages hold the injection nodes' too: a plain-first retry selects only them
    return fp._replace(state=())


def root_current(net: Network, inj: Injections, ctrl: Controls, v):
    """[3, B] current the network's sources draw from the source (root rows), from the row
    voltages ``v`` [NR, B]: one backward sweep."""
    j, ratio = sweep_sources(net, inj, ctrl, v)
    return sweep.backward(net, j, ratio)[net.plan.root_rows]


def iteration_map(net: Network, inj: Injections, ctrl: Controls, v):
    """One plain sweep ``V -> Phi(V)`` for one scenario (``v`` [NR]); its fixed point is the
    solution. Used for implicit differentiation."""
    add = lambda a: a[..., None]  # noqa: E731
    vb = v[:, None]
    j, ratio = sweep_sources(net, *jax.tree_util.tree_map(add, (inj, ctrl)), vb)
    return _sweep(net, j, jnp.zeros_like(vb), ratio)[0][:, 0]
