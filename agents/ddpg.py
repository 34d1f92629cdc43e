"""DDPG with the paper's hybrid action, and robust DDPG (the same learner on s_adv).

How the paper is read (Sections III.D, IV.C, Algorithm 1, Table II):

- **Actor** ``mu(s)``: one MLP (Table II hidden sizes, relu) with ``R + C + G`` outputs; the
  ``R + C`` discrete heads (regulator taps, capacitors) go through a sigmoid into [0, 1], the ``G``
  inverter heads through tanh into [-1, 1]. The environment rounds the discrete heads
  (:func:`~agents.spaces.action_from_unit`: ``tap = round(32 x)``, ``cap = x > 0.5``).
- **Critic** ``Q(s, a)``: an MLP of the same shape on ``[s, a]`` with ``a`` in that unit form. The
  replay buffer stores the *executed* action (rounded taps and capacitors), mapped back with
  :func:`~agents.spaces.action_to_unit`, so the critic learns the value of what the feeder saw.
- **Where the critic is queried** (the paper leaves it open; this project's reading): the
  critic only ever learns values on the executed grid (taps ``k / 32``, capacitors 0 or 1), so
  the actor's loss (Eq. 19) and the target (Eq. 17) query it there too: the actor's output is
  rounded the way the environment rounds it, with the identity gradient through the rounding
  (straight-through, Bengio et al. 2013; ``straight_through``), and the target action is
  rounded (``rounded_target``). Querying it at the unrounded output (the ``_paper`` names) asks
  the critic about capacitors at 0.5, a point it never saw, exactly at the switching threshold.
- **Exploration**: Gaussian noise of standard deviation ``noise`` (Table II {0.07, 0.05, 0.1})
  added to every head's output in its own range, then clipped to the range.
- **Update** (Algorithm 1 lines 13-17): critic on Eq. (16) with the target of Eq. (17) computed
  with the target actor and critic (the usual DDPG; Eq. 17 as printed omits the prime), then the
  actor by Eq. (19) through the just-updated critic, then both targets by Eq. (21), ``tau`` 0.005.
  Adam, learning rate 1e-3 for both. Output layers start uniform in +-3e-3 (Lillicrap et al.).
- **Bounded heads** (``head_penalty``, ``head_bound``; this project's reading): the actor's loss
  adds ``head_penalty * sum(max(|z| - head_bound, 0)^2)`` over its pre-activations ``z``, zero
  while every head is inside +-5 (sigmoid 0.0067 to 0.9933: taps 0 to 32 are all reachable).
  Against a critic that is nearly linear in the action (as it is after pre-training on the
  historical controllers' few settings), Eq. (19) pushes a sigmoid or tanh head towards its
  bound for ever; its pre-activation grows without limit, its gradient vanishes, and the
  policy is stuck at the bound whatever the state.
- **TD3** (Fujimoto et al. 2018; on by default, off under the ``_paper`` names):
  ``twin_critics`` (two critics, the smaller in the target, the actor through the first),
  ``policy_delay`` (actor and target updates every that many critic updates) and
  ``target_noise`` (clipped Gaussian noise on the target action, in each head's range).
- **Pre-training** (``actor_objective``): ``"bc"`` fits the actor to the historical actions
  (mean squared error in unit form) while the critic learns their values, so the first
  interaction starts from the controllers' behaviour; ``"none"`` updates the critic only.
- **Robust DDPG** is this learner on the adversarial state ``s_adv = [s, y_L, y_U]`` (Eq. 15):
  the environment appends the EnbPI bounds when built robust, so the agent only sees a wider
  ``obs_dim``. :func:`make_robust_ddpg` is that thin wrapper.
- **State-adversarial regulariser** (``sa_weight > 0``; beyond the paper's text, its ASMDP made
  explicit as in SA-DDPG): the actor's loss adds ``sa_weight`` times the squared change of the
  actor's heads between the observation and the worst one whose forecasts lie inside their
  conformal bounds (:mod:`agents.state_adversary`); the factory then needs the observation's
  ``obs_box`` (:meth:`jaxvvo.env.obs.ObsLayout.forecast_box`).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from agents.base import Agent, Transition, check_actor_objective, check_batch
from agents.config import DDPGConfig
from agents.losses import gradient_step, mse, soft_update, td_target
from agents.networks import MLP, apply_twin, critic_input, init_twin
from agents.spaces import ActionSpec, action_from_unit, action_to_unit
from agents.state_adversary import state_adversarial_penalty
from jaxvvo.env.obs import ForecastBox

__all__ = ["DDPGState", "make_ddpg", "make_robust_ddpg"]

_OUT_SCALE = 3e-3


@struct.dataclass
class DDPGState:
    """Online and target parameters of actor and critic, their Adam states, the update count."""

    actor: dict
    critic: dict
    actor_target: dict
    critic_target: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array


def make_ddpg(
    spec: ActionSpec, obs_dim: int, config: DDPGConfig, *, obs_box: ForecastBox | None = None
) -> Agent:
    """DDPG on observations of size ``obs_dim`` controlling the devices of ``spec``.

    ``obs_box``: where the forecasts and their bounds sit in the observation, for the
    state-adversarial regulariser (needed where ``config.sa_weight > 0``, ignored otherwise).
    """
    chex.assert_scalar_positive(obs_dim)
    if config.sa_weight > 0 and obs_box is None:
        raise ValueError(
            "DDPG with sa_weight > 0 needs the observation's obs_box "
            "(env.layout.forecast_box() of a robust environment)"
        )
    n_disc, n_reg, top = spec.n_discrete, spec.n_regulators, spec.tap_choices - 1
    top_c = spec.cap_choices - 1
    acts = config.hidden_activations
    actor = MLP(
        config.hidden, acts, spec.n_devices, out_scale=_OUT_SCALE, param_dtype=config.param_dtype
    )
    critic = MLP(config.hidden, acts, 1, out_scale=_OUT_SCALE, param_dtype=config.param_dtype)
    actor_tx = optax.adam(config.actor_lr)
    critic_tx = optax.adam(config.critic_lr)
    twin, delay = config.twin_critics, config.policy_delay

    def squash(z):
        """Pre-activations ``z[..., R + C + G]`` to the heads ``(discrete01, continuous)``."""
        return jax.nn.sigmoid(z[..., :n_disc]), jnp.tanh(z[..., n_disc:])

    def policy(params, obs):
        """``(discrete01[..., R + C], continuous[..., G])``: the actor's heads."""
        return squash(actor.apply(params, obs))

    def on_grid(discrete01):
        """The discrete heads where the environment executes them (taps on ``k / 32``, or on
        ``k / 2k`` for commands; capacitors 0/1, or 0, 1/2, 1 for commands), with the identity
        gradient (straight-through)."""
        taps = jnp.round(top * discrete01[..., :n_reg]) / top
        caps = jnp.round(top_c * discrete01[..., n_reg:]) / top_c
        hard = jnp.concatenate([taps, caps], axis=-1)
        return discrete01 + jax.lax.stop_gradient(hard - discrete01)

    def q_values(params, obs, discrete01, continuous):
        """``[n_critics, ...]``: every critic's value."""
        x = critic_input(obs, discrete01, continuous)
        if twin:
            return apply_twin(critic, params, x)[..., 0]
        return critic.apply(params, x)[None, ..., 0]

    def init(key: jax.Array) -> DDPGState:
        ka, kc = jax.random.split(key)
        obs = jnp.zeros((obs_dim,), jnp.float32)
        a_params = actor.init(ka, obs)
        x = critic_input(obs, jnp.zeros((spec.n_devices,)))
        c_params = init_twin(critic, kc, x) if twin else critic.init(kc, x)
        return DDPGState(
            actor=a_params,
            critic=c_params,
            actor_target=a_params,
            critic_target=c_params,
            actor_opt=actor_tx.init(a_params),
            critic_opt=critic_tx.init(c_params),
            step=jnp.int32(0),
        )

    def noisy(key, disc, cont, scale, clip=None):
        kd, kc = jax.random.split(key)
        eps_d = scale * jax.random.normal(kd, disc.shape, disc.dtype)
        eps_c = scale * jax.random.normal(kc, cont.shape, cont.dtype)
        if clip is not None:
            eps_d, eps_c = jnp.clip(eps_d, -clip, clip), jnp.clip(eps_c, -clip, clip)
        return jnp.clip(disc + eps_d, 0, 1), jnp.clip(cont + eps_c, -1, 1)

    def act(key, state: DDPGState, obs, *, step=0, explore: bool = True):
        del step
        chex.assert_axis_dimension(obs, -1, obs_dim)
        disc, cont = policy(state.actor, obs)
        if explore:
            disc, cont = noisy(key, disc, cont, config.noise)
        return action_from_unit(spec, disc, cont)

    def heads(params, obs):
        return jnp.concatenate(policy(params, obs), axis=-1)

    def update(key, state: DDPGState, batch: Transition, *, actor_objective: str = "q"):
        check_batch(batch, obs_dim)
        check_actor_objective(actor_objective)
        if config.sa_weight > 0:  # without it, the same draws as a learner without the option
            key, k_sa = jax.random.split(key)
        disc, cont = action_to_unit(spec, batch.action)
        next_disc, next_cont = policy(state.actor_target, batch.next_obs)
        if config.target_noise > 0:
            next_disc, next_cont = noisy(
                key, next_disc, next_cont, config.target_noise, config.target_noise_clip
            )
        if config.rounded_target:
            next_disc = on_grid(next_disc)
        next_q = jnp.min(q_values(state.critic_target, batch.next_obs, next_disc, next_cont), 0)
        target = td_target(batch.reward, batch.done, config.gamma, next_q)

        def critic_loss(params):
            qs = q_values(params, batch.obs, disc, cont)
            return sum(mse(qi, target) for qi in qs), qs

        (c_loss, qs), critic_params, critic_opt = gradient_step(
            critic_tx, critic_loss, state.critic, state.critic_opt
        )

        def actor_loss(params):
            z = actor.apply(params, batch.obs)
            d, c = squash(z)
            if actor_objective == "bc":
                bc = mse(d, disc) * n_disc + mse(c, cont) * (spec.n_devices - n_disc)
                return bc, jnp.zeros(())
            # zero while every head is inside +-head_bound, so it only stops saturation
            excess = jnp.maximum(jnp.abs(z) - config.head_bound, 0.0)
            bound = config.head_penalty * jnp.mean(jnp.sum(jnp.square(excess), axis=-1))
            if config.straight_through:
                d = on_grid(d)
            loss = -jnp.mean(q_values(critic_params, batch.obs, d, c)[0]) + bound
            if config.sa_weight > 0:
                sa = state_adversarial_penalty(
                    heads, params, obs_box, batch.obs, k_sa, steps=config.sa_steps
                )
                return loss + config.sa_weight * sa, sa
            return loss, jnp.zeros(())

        if actor_objective != "none":
            (a_loss, sa_loss), actor_params, actor_opt = gradient_step(
                actor_tx, actor_loss, state.actor, state.actor_opt
            )
        else:
            a_loss, sa_loss = actor_loss(state.actor)
            actor_params, actor_opt = state.actor, state.actor_opt
        actor_target = soft_update(state.actor_target, actor_params, config.tau)
        critic_target = soft_update(state.critic_target, critic_params, config.tau)
        if delay > 1:
            # TD3's delayed policy: the actor and both targets move on every delay-th update
            now = state.step % delay == 0

            def pick(new, old):
                return jax.tree_util.tree_map(lambda n, o: jnp.where(now, n, o), new, old)

            actor_params = pick(actor_params, state.actor)
            actor_opt = pick(actor_opt, state.actor_opt)
            actor_target = pick(actor_target, state.actor_target)
            critic_target = pick(critic_target, state.critic_target)

        new = DDPGState(
            actor=actor_params,
            critic=critic_params,
            actor_target=actor_target,
            critic_target=critic_target,
            actor_opt=actor_opt,
            critic_opt=critic_opt,
            step=state.step + 1,
        )
        metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(qs)}
        if config.sa_weight > 0:
            metrics["sa_penalty"] = sa_loss
        return new, metrics

    def q(state: DDPGState, obs, action):
        return jnp.min(q_values(state.critic, obs, *action_to_unit(spec, action)), axis=0)

    return Agent(init=init, act=act, update=update, q=q)


def make_robust_ddpg(
    spec: ActionSpec, obs_dim: int, config: DDPGConfig, *, obs_box: ForecastBox | None = None
) -> Agent:
    """Robust DDPG (Algorithm 1): :func:`make_ddpg` on the adversarial state of size ``obs_dim``.

    ``obs_dim`` must be that of the robust environment (state plus EnbPI bounds, Eq. 15);
    ``config.robust`` must be set, so a plain-DDPG config is not trained under the robust name.
    """
    if not config.robust:
        raise ValueError(
            "make_robust_ddpg needs a config with robust=True (get_config('robust_ddpg'))"
        )
    return make_ddpg(spec, obs_dim, config, obs_box=obs_box)
