"""One backward/forward sweep over the network's plan, batch-last.

State arrays are ``[NR, B]`` complex (a row per node, see :mod:`powerflow.network`), the batch
``B`` contiguous in memory, so every operation of a step is an elementwise loop over the batch
with the (shared) two-port coefficients broadcast along it. The sweep is linear:

* backward (height 0 up): ``J`` holds each bus's current sources; each step reads its buses'
  ``J_d`` and adds ``C J_d`` into the parents' ``J``. The subtrees' admittances are folded
  into the parents' two-ports (:func:`powerflow.network.from_arrays`), so the linear network
  is solved exactly and the backward sweep needs no voltages;
* root: ``V_r = E - Z J_r`` (source Thevenin equivalent);
* forward (top down): ``V_d = A V_u + B J_d``.

Regulator stages scale by the tap ratio per node: ``V_d = t V_m`` and ``J_m += t J_d``; a
line-to-line unit scales the voltage against its reference node, ``V_d = t V_m + (1 - t)
V_m[ref]``, and hands ``(1 - t) J_d`` to the reference.

Each step reads its own rows with one slice and writes them with one update (forward) or
one scatter-add into its parents (backward): a step that wrote twice into a state array it
also read would make XLA copy the whole array.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from powerflow.network import Block, IdealStage, Network, Run

__all__ = ["backward", "forward", "tap_scales"]


def _mv(mat, vecs, n_out):
    """``out[i] = sum_j mat[i, j] * vecs[j]`` with ``mat`` [n_out, n_in, W] and vecs [W, B]."""
    return [sum(mat[i, j][:, None] * v for j, v in enumerate(vecs)) for i in range(n_out)]


def tap_scales(stage: IdealStage, ratio):
    """[n, B] per-entry scale of an ideal stage from the groups' tap ratios ``ratio`` [R, B]."""
    t = ratio[stage.group]
    return jnp.where(jnp.asarray(stage.inverse)[:, None], 1.0 / t, t)


def backward(net: Network, j, ratio):
    """Accumulate current sources from the leaves up. ``j``: [NR, B]."""
    for stage, params in zip(net.plan.stages, net.stage_params, strict=True):
        if isinstance(stage, Block):
            c = params[2]
            w = stage.width
            jd = jax.lax.slice_in_dim(j, stage.start, stage.start + stage.pd * w)
            jd = [jd[k * w : (k + 1) * w] for k in range(stage.pd)]
            j = j.at[stage.up_rows.reshape(-1)].add(jnp.concatenate(_mv(c, jd, stage.pu)))
        elif isinstance(stage, IdealStage):
            s = tap_scales(stage, ratio)
            jc = j[stage.child]
            if stage.ref is None:
                j = j.at[stage.parent].add(s * jc)
            else:  # I_m = T^T I_d: the reference node takes the rest
                rest = jnp.where(jnp.asarray(stage.ref != net.plan.ground)[:, None], 1.0 - s, 0.0)
                rows = np.concatenate([stage.parent, stage.ref])
                j = j.at[rows].add(jnp.concatenate([s * jc, rest * jc]))
        else:
            j = _run_backward(stage, params, j)
    return j


def _run_backward(stage: Run, params, j):
    (_a1, _b1, c1), (_a3, _b3, c3) = params
    w1, w3, unit = stage.w1, stage.w3, stage.unit

    def step(j, xs):
        k, up, c1k, c3k = xs
        blk = jax.lax.dynamic_slice_in_dim(j, stage.start + k * unit, unit, 0)
        out = []
        if w1:
            out.append(c1k[:, None] * blk[:w1])
        if w3:
            jd = [blk[w1 + c * w3 : w1 + (c + 1) * w3] for c in range(3)]
            out.extend(_mv(c3k, jd, 3))
        return j.at[up].add(jnp.concatenate(out)), None

    xs = (jnp.arange(stage.steps), jnp.asarray(stage.up), c1, c3)
    j, _ = jax.lax.scan(step, j, xs)
    return j


def forward(net: Network, j, v, ratio):
    """Set every bus voltage from the root down. ``v`` holds the root already; [NR, B]."""
    for stage, params in zip(net.plan.stages[::-1], net.stage_params[::-1], strict=True):
        if isinstance(stage, Block):
            a, b, _c = params
            w = stage.width
            jd = jax.lax.slice_in_dim(j, stage.start, stage.start + stage.pd * w)
            jd = [jd[k * w : (k + 1) * w] for k in range(stage.pd)]
            vu = v[stage.up_rows.reshape(-1)]
            vu = [vu[k * w : (k + 1) * w] for k in range(stage.pu)]
            vd = [x + y for x, y in zip(_mv(a, vu, stage.pd), _mv(b, jd, stage.pd), strict=True)]
            v = jax.lax.dynamic_update_slice_in_dim(v, jnp.concatenate(vd), stage.start, 0)
        elif isinstance(stage, IdealStage):
            s = tap_scales(stage, ratio)
            vd = s * v[stage.parent]
            if stage.ref is not None:  # V_d = T V_m (the ground row holds zero)
                vd = vd + (1.0 - s) * v[stage.ref]
            v = v.at[stage.child].set(vd)
        else:
            v = _run_forward(stage, params, j, v)
    return v


def _run_forward(stage: Run, params, j, v):
    (a1, b1, _c1), (a3, b3, _c3) = params
    w1, w3, unit = stage.w1, stage.w3, stage.unit

    def step(v, xs):
        k, up, a1k, b1k, a3k, b3k = xs
        start = stage.start + k * unit
        blk = jax.lax.dynamic_slice_in_dim(j, start, unit, 0)
        vu = v[up]
        out = []
        if w1:
            out.append(a1k[:, None] * vu[:w1] + b1k[:, None] * blk[:w1])
        if w3:
            u3 = [vu[w1 + c * w3 : w1 + (c + 1) * w3] for c in range(3)]
            j3 = [blk[w1 + c * w3 : w1 + (c + 1) * w3] for c in range(3)]
            out.extend(x + y for x, y in zip(_mv(a3k, u3, 3), _mv(b3k, j3, 3), strict=True))
        return jax.lax.dynamic_update_slice_in_dim(v, jnp.concatenate(out), start, 0), None

    xs = (jnp.arange(stage.steps), jnp.asarray(stage.up), a1, b1, a3, b3)
    v, _ = jax.lax.scan(step, v, xs, reverse=True)
    return v
