"""Losses, the optimiser step and target-network updates shared by the agents.

Shapes: ``B`` batch. Target updates are thin names over optax's own (``incremental_update``,
``periodic_update``) so that every agent reads the same way and the conventions are in one place.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

__all__ = [
    "gradient_step",
    "hard_update",
    "huber",
    "mse",
    "soft_update",
    "squashed_gaussian",
    "td_target",
]


def td_target(reward: jax.Array, done: jax.Array, gamma: float, next_value: jax.Array):
    """``r + gamma (1 - done) V(s')`` with the gradient stopped: Eq. (17). All ``[B]``."""
    mask = 1.0 - done.astype(next_value.dtype)
    return jax.lax.stop_gradient(reward + gamma * mask * next_value)


def mse(prediction: jax.Array, target: jax.Array) -> jax.Array:
    """Mean squared error, Eq. (16)."""
    return jnp.mean(jnp.square(prediction - target))


def huber(prediction: jax.Array, target: jax.Array, delta: float = 1.0) -> jax.Array:
    """Mean Huber loss (the error clipping of Mnih et al. 2015's DQN)."""
    return jnp.mean(optax.huber_loss(prediction, target, delta=delta))


def gradient_step(tx: optax.GradientTransformation, loss_fn, params, opt_state):
    """One optimiser step of ``tx`` on ``loss_fn(params) -> (loss, aux)``.

    Returns ``((loss, aux), new_params, new_opt_state)``, the loss and ``aux`` at ``params``.
    """
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
    updates, opt_state = tx.update(grads, opt_state, params)
    return (loss, aux), optax.apply_updates(params, updates), opt_state


def soft_update(target, online, tau: float):
    """Eq. (21): ``target <- tau online + (1 - tau) target`` on every leaf."""
    return optax.incremental_update(online, target, tau)


def hard_update(target, online, step: jax.Array, period: int):
    """DQN's copy: ``target <- online`` where ``step`` is a multiple of ``period``."""
    return optax.periodic_update(online, target, step, period)


def squashed_gaussian(key: jax.Array, mean: jax.Array, log_std: jax.Array):
    """A reparameterised ``tanh(N(mean, std))`` sample and its log-density (summed, last axis).

    Returns ``(sample[..., G] in (-1, 1), log_prob[...])``; the tanh Jacobian uses the stable form
    ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2 u))`` (Haarnoja et al. 2018, App. C).
    """
    std = jnp.exp(log_std)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    u = mean + std * eps
    log_normal = -0.5 * jnp.square(eps) - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    log_jac = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(log_normal - log_jac, axis=-1)
