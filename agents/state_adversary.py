"""The state-adversarial regulariser of SA-DDPG (Zhang et al., NeurIPS 2020), on the conformal box.

The paper's robust agent works in a state-adversarial MDP: an adversary may move the observed
forecasts anywhere inside their EnbPI intervals, and the policy should not change its decision
for that. SA-DDPG makes the actor smooth over that set by adding to its loss

    R(theta) = mean_s  max_{s' in B(s)} || mu_theta(s') - mu_theta(s) ||^2

where ``B(s)`` holds the observations equal to ``s`` except that every forecast entry (the
robust state's ``p_hat``, ``q_hat``) lies anywhere between its own lower and upper bound (the
state's ``p_lo..q_hi``, :meth:`jaxvvo.env.obs.ObsLayout.forecast_box`); where an observed value
lies outside its bounds (actual values observed in training), the interval is widened to hold
it, so ``s`` itself is always in ``B(s)``. The inner maximum is found as SA-DDPG's
projected-gradient variant does: ``steps`` signed-gradient ascent steps of ``(hi - lo) / steps``
per entry from a uniform random point of the box, each projected back onto it. The maximiser
is then held fixed and ``R`` differentiated with respect to the actor's parameters through both
``mu(s')`` and ``mu(s)``. Where every interval has zero width ``B(s) = {s}`` and ``R = 0``.

:func:`box_bounds` gives the box of a batch of observations, :func:`worst_observation` the inner
maximiser and :func:`state_adversarial_penalty` the regulariser; all act on ``[B, obs_dim]`` (or
unbatched ``[obs_dim]``) observations.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxvvo.env.obs import ForecastBox

__all__ = ["box_bounds", "state_adversarial_penalty", "worst_observation"]

#: ``policy(params, obs[..., obs_dim]) -> out[..., A]``: the actor's heads, concatenated.
Policy = Callable[[dict, jax.Array], jax.Array]


def box_bounds(box: ForecastBox, obs: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(x, lo, hi)``, each ``[..., 2B]``: the observed forecasts and the box around them
    (the conformal bounds, widened to hold ``x``)."""
    x = obs[..., box.value]
    lo = jnp.minimum(obs[..., box.lo], x)
    hi = jnp.maximum(obs[..., box.hi], x)
    return x, lo, hi


def _with(box: ForecastBox, obs: jax.Array, x: jax.Array) -> jax.Array:
    return obs.at[..., box.value].set(x.astype(obs.dtype))


def _distance(policy: Policy, params, box: ForecastBox, obs, x, ref):
    """``[...]`` squared distance of the policy at ``obs`` with forecasts ``x`` from ``ref``."""
    return jnp.sum(jnp.square(policy(params, _with(box, obs, x)) - ref), axis=-1)


def worst_observation(
    policy: Policy, params, box: ForecastBox, obs: jax.Array, key: jax.Array, *, steps: int
) -> jax.Array:
    """``[..., 2B]`` forecasts inside the box that move the policy furthest from ``mu(obs)``
    (projected signed-gradient ascent; no gradient flows out of it)."""
    params = jax.lax.stop_gradient(params)
    obs = jax.lax.stop_gradient(obs)
    x, lo, hi = box_bounds(box, obs)
    ref = policy(params, obs)
    width = hi - lo
    start = lo + width * jax.random.uniform(key, x.shape, x.dtype)
    grad = jax.grad(lambda z: jnp.sum(_distance(policy, params, box, obs, z, ref)))

    def ascend(z, _):
        z = jnp.clip(z + (width / steps) * jnp.sign(grad(z)), lo, hi)
        return z, None

    z, _ = jax.lax.scan(ascend, start, None, length=steps)
    return jax.lax.stop_gradient(z)


def state_adversarial_penalty(
    policy: Policy, params, box: ForecastBox, obs: jax.Array, key: jax.Array, *, steps: int
) -> jax.Array:
    """SA-DDPG's regulariser ``mean ||mu(s') - mu(s)||^2`` at the worst ``s'`` of the box
    (a scalar, differentiable in ``params``)."""
    z = worst_observation(policy, params, box, obs, key, steps=steps)
    return jnp.mean(_distance(policy, params, box, obs, z, policy(params, obs)))
