"""The OpenDSS twin of the VVO environment: a ``gymnasium.Env`` with OpenDSS as the physics.

It runs the same pure functions as the JAX environment (:mod:`jaxvvo.env.core`: the action to a
scenario, Eq. 5 clipping, Eq. 11 reward, ``info``, the next observation), jitted, and only swaps the
power flow for :meth:`jaxvvo.grid.opendss.OpenDSSCase.solve` (OpenDSS, controls off). So any policy
can be checked against the real engine, and Stable-Baselines3 (or any Gymnasium user) can plug in:

    >>> twin = OpenDSSVVOEnv("ieee13", case_series, split="test")
    >>> obs, info = twin.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = twin.step(twin.action_space.sample())

Spaces:

* ``observation_space``: ``Box(-inf, inf, (obs_dim,), obs_dtype)``, the observation of
  :mod:`jaxvvo.env.obs` (normalised there).
* ``action_space``: ``Box(-1, 1, (R + C + G,), float32)``, the flat box form of
  :func:`jaxvvo.env.spaces.action_from_box`: regulator taps ``round(32 (x + 1) / 2)``,
  capacitors on where ``x > 0``, inverter Q fractions ``x``. ``step`` also takes a
  :class:`~jaxvvo.env.spaces.VVOAction` directly.

Gymnasium semantics: no auto-reset (wrap it in a vector env for that); ``truncated`` at the end of
the episode's day; ``info`` as in :mod:`jaxvvo.env` plus ``vpu`` (all node voltages) and
``scenario`` (what OpenDSS solved). ``reset(options={"start": row})`` starts at a given row of the
split's series (a valid day start or not), for replaying the surrogate's episodes.
"""

from __future__ import annotations

from functools import partial

import gymnasium
import jax
import numpy as np

from jaxvvo.env import make_env, make_params
from jaxvvo.env.core import PhysicsResult, observation, pre_physics, reset_state, transition
from jaxvvo.env.spaces import VVOAction, action_from_box
from jaxvvo.grid.opendss import OpenDSSCase, Scenario

__all__ = ["OpenDSSVVOEnv"]


class OpenDSSVVOEnv(gymnasium.Env):
    """The VVO environment of a case with OpenDSS as the physics.

    Args:
      engine: an :class:`~jaxvvo.grid.opendss.OpenDSSCase` or a case spec (compiled here).
      data: the case series (needed unless ``params`` is given).
      params: ready :class:`~jaxvvo.env.core.EnvParams` (its ``network`` is ignored).
      split, observe, costs, taps_prev, caps_prev: as :func:`jaxvvo.env.make_params`.
      robust, episode_length, terminate_on_failure, obs_dtype: as :func:`jaxvvo.env.make_env`.
      tolerance: OpenDSS's convergence tolerance (``max |dV| / Vbase``, pu) for the twin's
        solves, set on ``engine`` (which keeps it); ``None``: the engine's own (1e-10 for a
        case compiled here).
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's class attribute)

    def __init__(
        self,
        engine,
        data=None,
        *,
        params=None,
        split="train",
        observe: str = "forecast",
        costs=None,
        taps_prev=None,
        caps_prev=None,
        robust: bool = False,
        episode_length: int = 48,
        terminate_on_failure: bool = False,
        obs_dtype=np.float32,
        tolerance: float | None = None,
        tap_step: int = 0,
        cap_commands: bool = False,
        observe_voltages: bool = False,
    ):
        self.engine = engine if isinstance(engine, OpenDSSCase) else OpenDSSCase(engine)
        if tolerance is not None:
            self.engine.dss.Text.Command(f"Set Tolerance={tolerance:g}")
            self.engine.tolerance = float(tolerance)
        self.env = make_env(
            self.engine,
            robust=robust,
            episode_length=episode_length,
            physics=None,
            terminate_on_failure=terminate_on_failure,
            obs_dtype=obs_dtype,
            tap_step=tap_step,
            cap_commands=cap_commands,
            observe_voltages=observe_voltages,
        )
        if params is None:
            if data is None:
                raise ValueError("OpenDSSVVOEnv needs the case series (data) or params")
            params = make_params(
                self.env,
                self.engine,
                data,
                split=split,
                observe=observe,
                costs=costs,
                taps_prev=taps_prev,
                caps_prev=caps_prev,
            )
        self.params = params._replace(network=None)
        spec = self.env.spec
        self.observation_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (self.env.obs_dim,), dtype=obs_dtype
        )
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (spec.n_devices,), dtype=np.float32)
        self._from_box = jax.jit(partial(action_from_box, spec))
        self._pre = jax.jit(partial(pre_physics, self.env))
        self._transition = jax.jit(partial(transition, self.env))
        self._reset = jax.jit(partial(reset_state, self.env))
        self._reset_at = jax.jit(lambda params, start: reset_state(self.env, None, params, start))
        self._observe = jax.jit(partial(observation, self.env))
        self.state = None

    @property
    def action_spec(self):
        return self.env.spec

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        if "start" in options:
            self.state = self._reset_at(self.params, int(options["start"]))
        else:
            key = jax.random.key(int(self.np_random.integers(2**31)))
            self.state = self._reset(key, self.params)
        obs = np.asarray(self._observe(self.params, self.state))
        return obs, {"t": int(self.state.t)}

    def step(self, action):
        if self.state is None:
            raise RuntimeError("OpenDSSVVOEnv.step called before reset")
        if not isinstance(action, VVOAction):
            action = self._from_box(np.asarray(action, dtype=np.float32))
        scenario = self._pre(self.params, self.state, action)
        solved = Scenario(*(np.asarray(x) for x in scenario))
        r = self.engine.solve(solved)
        physics = PhysicsResult(
            vpu=r.vpu,
            p_loss_kw=np.float64(r.p_loss_kw),
            converged=np.bool_(r.converged),
            iterations=np.int32(r.iterations),
            residual=np.float64(0.0),
        )
        out = self._transition(self.params, self.state, scenario, physics)
        self.state = out[1]
        # One transfer for everything (the arrays are tiny; per-array copies cost more).
        final_obs, _, reward, terminated, truncated, info = jax.device_get(out)
        info["vpu"] = r.vpu
        info["scenario"] = solved
        info["message"] = r.message
        return np.asarray(final_obs), float(reward), bool(terminated), bool(truncated), info
