"""The current sources of one iteration, batch-last: what loads, generators and lagged shunts
draw at the present voltages.

Every kernel starts an iteration here: the injection rows' powers (:func:`injection_powers`,
[R, B], W and var) and the voltages across them (:func:`injection_voltages`) give the rows'
currents through OpenDSS's load models (:func:`injection_currents`, :mod:`powerflow.loads`);
the lagged shunts (switched capacitors, regulators' Norton admittances) draw from the
previous voltages, scaled by their capacitor's state (:func:`lag_scale`). :func:`node_sources`
places both on the state rows for a sweep; the dense kernel takes the rows' parts directly.
The solver's outputs read the same rows for the power the loads draw.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from powerflow.load_models import lag_table
from powerflow.loads import row_currents
from powerflow.network import Network
from powerflow.types import Controls, Injections

__all__ = [
    "batch_controls",
    "injection_currents",
    "injection_powers",
    "injection_voltages",
    "lag_scale",
    "local_constants",
    "node_sources",
    "row_constants",
    "sweep_sources",
]


def batch_controls(net: Network, ctrl: Controls, b: int):
    """``(tap ratios [R, B], capacitor states [C, B])``; a one-row stand-in of ones where the
    network has no regulator group or no capacitor unit (the index tables still point there)."""
    plan = net.plan
    ratio = ctrl.tap_ratio if plan.n_groups else jnp.ones((1, b), net.dtype)
    cap_on = ctrl.cap_on if plan.n_caps else jnp.ones((1, b), net.dtype)
    return ratio, cap_on


def injection_powers(net: Network, inj: Injections):
    """[R, B] per-row active and reactive power (W, var) from batch-last injections."""
    b = inj.load_kw.shape[-1]
    fixed_kw = jnp.broadcast_to(net.gen_fixed_kw[:, None], (net.gen_fixed_kw.shape[0], b))
    fixed_kvar = jnp.broadcast_to(net.gen_fixed_kvar[:, None], (net.gen_fixed_kvar.shape[0], b))
    p = jnp.concatenate([inj.load_kw, inj.pv_kw, fixed_kw], axis=0)
    q = jnp.concatenate([inj.load_kvar, inj.pv_kvar, fixed_kvar], axis=0)
    share = 1000.0 * net.row_share[:, None]
    return p[net.row_element] * share, q[net.row_element] * share


def injection_voltages(net: Network, x):
    """[R, B] voltage across each injection row from the injection-node voltages ``x``
    [K + 1, B] (last row ground)."""
    return x[net.plan.row_a] - x[net.plan.row_b]


def row_constants(net: Network) -> tuple:
    """The load model's row constants ``(table [R, K], features)``, as
    :func:`powerflow.loads.row_currents` takes them after the powers."""
    return net.row_table, net.load_features


def local_constants(net: Network, rows, n_lag: int) -> tuple:
    """:func:`row_constants` of the injection rows ``rows`` followed by ``n_lag`` constant-Z
    entries with ``z = 1`` (the dense kernel's lagged shunts, whose admittance is in its
    matrices)."""
    lag = jnp.asarray(lag_table(n_lag), net.row_table.dtype)
    return jnp.concatenate([net.row_table[rows], lag]), net.load_features


def injection_currents(net: Network, v_rows, p, q):
    """[R, B] complex current drawn through each injection row at the row voltages
    ``v_rows`` [R, B] and nominal powers ``p``, ``q`` [R, B] (W, var)."""
    return row_currents(v_rows, p, q, *row_constants(net))


def lag_scale(net: Network, cap_on):
    """[n, B] each lagged shunt's factor: its capacitor unit's state ``cap_on`` [C, B], 1 for
    the fixed ones."""
    unit = np.maximum(net.plan.lag_unit, 0)
    return jnp.where(jnp.asarray(net.plan.lag_unit >= 0)[:, None], cap_on[unit], 1.0)


def node_sources(net: Network, i_rows, lag_v, cap_on):
    """[NR, B] current sources at every node before the sweep: the loads and generators'
    draw ``i_rows`` [R, B], and the lagged shunts' currents from their voltages ``lag_v``
    [n, 3, B]."""
    plan = net.plan
    b = i_rows.shape[-1]
    j = jnp.zeros((plan.n_rows, b), i_rows.dtype)
    j = j.at[plan.inj_a].add(i_rows).at[plan.inj_b].add(-i_rows)
    il = sum(net.lag_y[:, :, k, None] * lag_v[:, k][:, None, :] for k in range(3))  # [n, 3, B]
    scale = lag_scale(net, cap_on)
    return j.at[plan.lag_rows.reshape(-1)].add((il * scale[:, None, :]).reshape(-1, b))


def sweep_sources(net: Network, inj: Injections, ctrl: Controls, v):
    """The current sources [NR, B] the row voltages ``v`` [NR, B] give (loads, generators,
    lagged shunts), and the tap ratios [R, B]: the input of one sweep."""
    plan = net.plan
    b = v.shape[-1]
    p, q = injection_powers(net, inj)
    k_rows = np.r_[plan.k_rows, plan.ground]
    i_rows = injection_currents(net, injection_voltages(net, v[k_rows]), p, q)
    ratio, cap_on = batch_controls(net, ctrl, b)
    lag_v = v[plan.lag_rows.reshape(-1)].reshape(-1, 3, b)
    return node_sources(net, i_rows, lag_v, cap_on), ratio
