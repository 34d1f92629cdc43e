"""One backward/forward sweep over the network's plan, batch-last.

State arrays are ``[NR, B]`` complex (row per node, see :mod:`powerflow.network`), the batch
``B`` contiguous in memory, so every operation of a step is an elementwise loop over the batch
with the (shared) two-port coefficients broadcast along it. The sweep itself is linear:

* backward (height 0 up): ``J`` holds each bus's current sources; each step reads its buses'
  ``J_d`` and adds ``C J_d`` into the parents' ``J``. The subtrees' admittances ``D`` are
  folded into the parents' two-ports (:func:`powerflow.network.from_arrays`), so the linear
  network is solved exactly and the backward sweep needs no voltages;
* root: ``V_r = E - Z J_r`` (source Thevenin equivalent);
* forward (top down): ``V_d = A V_u + B J_d``.

Regulator stages scale by the tap ratio per node: ``V_d = t V_m`` and ``J_m += t J_d``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from powerflow.network import Block, IdealStage, Network, Run

__all__ = ["backward", "forward", "tap_scales"]


def _mv(mat, vecs, n_out):
    """``out[i] = sum_j mat[i, j] * vecs[j]`` with ``mat`` [n_out, n_in, W] and vecs [W, B]."""
    return [sum(mat[i, j][:, None] * v for j, v in enumerate(vecs)) for i in range(n_out)]


def _rows(x, start, width, count, np_):
    return [jax.lax.dynamic_slice_in_dim(x, c * np_ + start, width, 0) for c in range(count)]


def tap_scales(stage: IdealStage, ratio):
    """[n, B] per-entry scale of an ideal stage from the groups' tap ratios ``ratio`` [R, B]."""
    t = ratio[stage.group]
    return jnp.where(jnp.asarray(stage.inverse)[:, None], 1.0 / t, t)


def backward(net: Network, j, ratio):
    """Accumulate current sources from the leaves up. ``j``: [NR, B]."""
    np_ = net.plan.np_
    for stage, params in zip(net.plan.stages, net.stage_params, strict=True):
        if isinstance(stage, Block):
            c = params[2]
            jd = _rows(j, stage.start, stage.width, stage.pd, np_)
            up = stage.up_rows.reshape(-1)
            j = j.at[up].add(jnp.concatenate(_mv(c, jd, stage.pu), axis=0))
        elif isinstance(stage, IdealStage):
            s = tap_scales(stage, ratio)
            j = j.at[stage.parent].add(s * j[stage.child])
        else:
            j = _run_backward(stage, params, j, np_)
    return j


def _run_backward(stage: Run, params, j, np_):
    (_a1, _b1, c1), (_a3, _b3, c3) = params
    w1, w3 = stage.w1, stage.w3

    def step(j, xs):
        k, up1, up3, c1k, c3k = xs
        if w1:
            i1 = c1k[:, None] * jax.lax.dynamic_slice_in_dim(j, stage.start1 + k * w1, w1, 0)
        if w3:
            i3 = _mv(c3k, _rows(j, stage.start3 + k * w3, w3, 3, np_), 3)
        if w1:
            j = j.at[up1].add(i1)
        if w3:
            j = j.at[up3.reshape(-1)].add(jnp.concatenate(i3, axis=0))
        return j, None

    xs = (jnp.arange(stage.steps), jnp.asarray(stage.up1), jnp.asarray(stage.up3), c1, c3)
    j, _ = jax.lax.scan(step, j, xs)
    return j


def forward(net: Network, j, v, ratio):
    """Set every bus voltage from the root down. ``v`` holds the root already; [NR, B]."""
    np_ = net.plan.np_
    for stage, params in zip(net.plan.stages[::-1], net.stage_params[::-1], strict=True):
        if isinstance(stage, Block):
            a, b, _c = params
            jd = _rows(j, stage.start, stage.width, stage.pd, np_)
            vu = v[stage.up_rows.reshape(-1)].reshape(stage.pu, stage.width, -1)
            vd = [
                x + y for x, y in zip(_mv(a, list(vu), stage.pd), _mv(b, jd, stage.pd), strict=True)
            ]
            for c, x in enumerate(vd):
                v = jax.lax.dynamic_update_slice_in_dim(v, x, c * np_ + stage.start, 0)
        elif isinstance(stage, IdealStage):
            s = tap_scales(stage, ratio)
            v = v.at[stage.child].set(s * v[stage.parent])
        else:
            v = _run_forward(stage, params, j, v, np_)
    return v


def _run_forward(stage: Run, params, j, v, np_):
    (a1, b1, _c1), (a3, b3, _c3) = params
    w1, w3 = stage.w1, stage.w3

    def step(v, xs):
        k, up1, up3, a1k, b1k, a3k, b3k = xs
        if w1:
            s1 = stage.start1 + k * w1
            jd = jax.lax.dynamic_slice_in_dim(j, s1, w1, 0)
            v1 = a1k[:, None] * v[up1] + b1k[:, None] * jd
        if w3:
            s3 = stage.start3 + k * w3
            jd3 = _rows(j, s3, w3, 3, np_)
            vu = v[up3.reshape(-1)].reshape(3, w3, -1)
            v3 = [x + y for x, y in zip(_mv(a3k, list(vu), 3), _mv(b3k, jd3, 3), strict=True)]
        if w1:
            v = jax.lax.dynamic_update_slice_in_dim(v, v1, s1, 0)
        if w3:
            for c, x in enumerate(v3):
                v = jax.lax.dynamic_update_slice_in_dim(v, x, c * np_ + s3, 0)
        return v, None

    xs = (jnp.arange(stage.steps), jnp.asarray(stage.up1), jnp.asarray(stage.up3), a1, b1, a3, b3)
    v, _ = jax.lax.scan(step, v, xs, reverse=True)
    return v
