"""The functional environment: reset, auto-reset, jit and vmap, failed power flows.

These tests check the environment's mechanics with a small linear stand-in for the physics (the
JAX power flow is checked against OpenDSS in test_env_surrogate.py); the reward and observation
code they run is the one checked by hand in test_env_reward.py and test_env_obs.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import FLOAT64_EXACT

from jaxvvo.data import synthetic_series
from jaxvvo.env import EnvParams, PhysicsResult, VVOAction, make_costs, make_env, make_params
from jaxvvo.env.core import observation, reset_state
from jaxvvo.grid.opendss import OpenDSSCase


def linear_physics(net, sc):
    """Voltages linear in the injections and the tap, loss quadratic in the net load; 'fails'
    (NaN, not converged) where the net load exceeds ``net['fail_kw']``."""
    ratio = 1.0 + (sc.taps[0] - 16) * 0.00625
    inj = jnp.concatenate([sc.load_kw, sc.load_kvar, sc.pv_kw, sc.pv_kvar])
    vpu = ratio * (1.0 + net["k"] @ inj) + net["kc"] @ sc.caps.astype(inj.dtype)
    net_kw = jnp.sum(sc.load_kw) - jnp.sum(sc.pv_kw)
    ok = net_kw < net["fail_kw"]
    return PhysicsResult(
        vpu=jnp.where(ok, vpu, jnp.nan),
        p_loss_kw=jnp.where(ok, 1e-5 * net_kw**2, jnp.nan),
        converged=ok,
        iterations=jnp.int32(3),
        residual=jnp.where(ok, 1e-12, jnp.nan),
    )


@pytest.fixture(scope="module")
def setup():
    engine = OpenDSSCase("builtin:ieee13")
    data = synthetic_series(engine)
    n, L, G = len(engine.nodes), len(engine.loads), len(engine.pvs)
    rng = np.random.default_rng(0)
    net = {
        "k": jnp.asarray(rng.uniform(-1, 1, (n, 2 * L + 2 * G)) * 2e-5),
        "kc": jnp.asarray(rng.uniform(0, 0.01, (n, 2))),
        "fail_kw": jnp.asarray(1e9),
    }
    env = make_env(engine, physics=linear_physics, episode_length=6, obs_dtype=jnp.float64)
    params = make_params(env, engine, data, split="train", observe="actual", network=net)
    return engine, env, params


@pytest.fixture(scope="module")
def jitted(setup):
    """One compiled function per use (compiles dominate these tests on a busy 2-core machine)."""
    _, env, _ = setup
    return {
        "reset": jax.jit(env.reset),
        "step": jax.jit(env.step),
        "vreset": jax.jit(jax.vmap(env.reset, in_axes=(0, None))),
        "vstep": jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None))),
    }


def _keys(seed, n):
    return jax.random.split(jax.random.key(seed), n)


def _actions(seed, n, spec):
    rng = np.random.default_rng(seed)
    return VVOAction(
        taps=rng.integers(0, 33, (n, spec.n_regulators)).astype(np.int32),
        caps=rng.integers(0, 2, (n, spec.n_capacitors)).astype(np.int32),
        q=rng.uniform(-1, 1, (n, spec.n_inverters)),
    )


def _at(tree, *i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def test_reset_shapes_and_start_days(setup, jitted):
    _, env, params = setup
    obs, state = jitted["reset"](jax.random.key(0), params)
    assert obs.shape == (env.obs_dim,) and obs.dtype == jnp.float64
    assert np.all(np.isfinite(obs))
    starts = np.asarray(params.series.starts)[: int(params.series.n_starts)]
    ts = jitted["vreset"](_keys(1, 64), params)[1].t
    assert set(np.asarray(ts).tolist()) == set(starts.tolist())  # every day of the split, no other
    np.testing.assert_array_equal(state.taps, params.series.taps_prev[state.t])
    assert int(state.step) == 0 and np.all(np.asarray(state.pv_kvar) == 0)


def test_auto_reset_at_the_end_of_an_episode(setup, jitted):
    _, env, params = setup
    obs, state = jitted["reset"](jax.random.key(2), params)
    t0 = int(state.t)
    actions = _actions(3, 6, env.spec)
    keys = _keys(10, 6)
    for i in range(6):
        a = _at(actions, i)
        obs, state, _reward, terminated, truncated, info = jitted["step"](keys[i], state, a, params)
        assert not bool(terminated) and bool(truncated) == (i == 5)
        assert int(info["t"]) == t0 + i
    # The observation the last step reached (before the reset) is in info; obs is the new episode's.
    fresh = reset_state(env, None, params, start=state.t)
    assert int(state.step) == 0 and int(state.t) in np.asarray(params.series.starts).tolist()
    np.testing.assert_array_equal(state.taps, fresh.taps)
    np.testing.assert_allclose(
        obs, jax.jit(observation, static_argnums=0)(env, params, fresh), rtol=0, atol=0
    )
    sl = env.layout.slices()
    np.testing.assert_allclose(info["final_obs"][sl["taps"]], (np.asarray(a.taps) - 16) / 16)
    assert float(info["final_obs"][sl["time"]][1]) == pytest.approx(np.cos(2 * np.pi * 6 / 48))


def test_vmapped_environments_are_independent(setup, jitted):
    _, env, params = setup
    n, steps = 6, 8  # crosses an episode end (length 6)
    keys, step_keys = _keys(4, n), _keys(5, n)
    actions = _actions(5, n * steps, env.spec)
    actions = jax.tree_util.tree_map(lambda x: x.reshape(n, steps, *x.shape[1:]), actions)
    obs_b, state_b = jitted["vreset"](keys, params)
    out_b = []
    for i in range(steps):
        a = jax.tree_util.tree_map(lambda x, i=i: x[:, i], actions)
        obs_b, state_b, r, _term, _trunc, _info = jitted["vstep"](step_keys, state_b, a, params)
        out_b.append((obs_b, r))
    for e in range(n):
        obs, state = jitted["reset"](keys[e], params)
        for i in range(steps):
            obs, state, r, *_ = jitted["step"](step_keys[e], state, _at(actions, e, i), params)
            np.testing.assert_allclose(out_b[i][0][e], obs, rtol=FLOAT64_EXACT, atol=FLOAT64_EXACT)
            np.testing.assert_allclose(out_b[i][1][e], r, rtol=FLOAT64_EXACT, atol=FLOAT64_EXACT)


def test_vmap_over_params_and_lax_scan_rollout(setup):
    _, env, params = setup
    doubled = params._replace(
        costs=params.costs._replace(
            c_v=2.0 * params.costs.c_v, c_p=2.0 * params.costs.c_p, c_u=2.0 * params.costs.c_u
        )
    )
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), params, doubled)
    actions = _actions(6, 20, env.spec)

    def rollout(p):
        _obs, state = env.reset(jax.random.key(7), p)

        def body(carry, xs):
            state = carry
            key, a = xs
            _obs, state, r, _term, trunc, info = env.step(key, state, a, p)
            return state, (r, info["n_violations"], trunc)

        keys = _keys(8, 20)
        return jax.lax.scan(body, state, (keys, actions))[1]

    r, n_viol, trunc = jax.jit(jax.vmap(rollout))(both)
    np.testing.assert_allclose(r[1], 2.0 * r[0], rtol=FLOAT64_EXACT)
    np.testing.assert_array_equal(n_viol[0], n_viol[1])
    assert np.asarray(trunc[0]).tolist() == ([False] * 5 + [True]) * 3 + [False] * 2


def test_failed_power_flow_is_flagged_and_penalised(setup, jitted):
    engine, env, params = setup
    failing = params._replace(network={**params.network, "fail_kw": jnp.asarray(-1e9)})
    obs, state = jitted["reset"](jax.random.key(9), failing)
    a = _at(_actions(1, 1, env.spec), 0)._replace(taps=state.taps, caps=state.caps)  # no switching
    obs, _state2, r, term, _trunc, info = jitted["step"](jax.random.key(0), state, a, failing)
    assert not bool(info["converged"]) and not bool(term)
    n_mon = int(np.sum(engine.monitored))
    assert int(info["n_violations"]) == n_mon and float(r) == pytest.approx(-5.0 * n_mon)
    scalars = {k: v for k, v in info.items() if k != "final_obs"}
    assert all(
        np.all(np.isfinite(np.asarray(v, float))) for k, v in scalars.items() if k != "pf_residual"
    )
    assert np.all(np.isfinite(obs))
    ending = make_env(engine, physics=linear_physics, episode_length=6, terminate_on_failure=True)
    out = jax.jit(ending.step)(jax.random.key(0), state, a, failing)
    assert bool(out[3]) and int(out[1].step) == 0  # terminated, and reset


def test_the_network_is_given_explicitly(setup):
    engine, env, params = setup
    data = synthetic_series(engine)
    with pytest.raises(ValueError, match="network=net"):
        make_params(env, engine, data, split="train")
    plain = make_env(engine, physics=None)
    assert make_params(plain, engine, data, split="train").network is None
    with pytest.raises(ValueError, match="network=net"):
        env.step(jax.random.key(0), env.reset(jax.random.key(0), params)[1], None,
                 params._replace(network=None))  # fmt: skip


def test_custom_costs_reach_the_reward(setup, jitted):
    _engine, _env, params = setup
    free = params._replace(costs=make_costs(c_p=0.0, c_v=0.0, c_u=1.0, scale=1.0))
    _obs, state = jitted["reset"](jax.random.key(11), free)
    a = VVOAction(taps=state.taps + 3, caps=1 - state.caps, q=jnp.zeros(3))
    r = jitted["step"](jax.random.key(0), state, a, free)[2]
    assert float(r) == pytest.approx(-(3 + 2))
    assert isinstance(params, EnvParams)


def test_tap_commands_move_the_taps_in_force(setup):
    engine, env, params = setup
    moving = make_env(
        engine, physics=linear_physics, episode_length=6, obs_dtype=jnp.float64, tap_step=2
    )
    assert moving.action_spec.tap_choices == 5
    step = jax.jit(moving.step)
    _, state = moving.reset(jax.random.key(3), params)
    taps = [int(state.taps[0])]
    for command in (4, 4, 0, 2, 3):
        a = VVOAction(jnp.array([command], jnp.int32), state.caps, jnp.zeros(3))
        _, state, *_ = step(jax.random.key(0), state, a, params)
        taps.append(int(state.taps[0]))
    by_hand = [taps[0]]
    for command in (4, 4, 0, 2, 3):
        by_hand.append(min(max(by_hand[-1] + command - 2, 0), 32))
    assert taps == by_hand
    # the same half-hour and settings give the same reward as the absolute action would
    _, s0 = moving.reset(jax.random.key(3), params)
    rel = step(jax.random.key(0), s0, VVOAction(jnp.array([4], jnp.int32), s0.caps, jnp.zeros(3)),
               params)  # fmt: skip
    absolute = VVOAction(s0.taps + 2, s0.caps, jnp.zeros(3))
    ref = jax.jit(env.step)(jax.random.key(0), s0, absolute, params)
    assert float(rel[2]) == pytest.approx(float(ref[2]), rel=FLOAT64_EXACT)


def test_the_next_observation_holds_the_steps_voltages(setup):
    engine, _, params = setup
    seeing = make_env(
        engine, physics=linear_physics, episode_length=6, obs_dtype=jnp.float64,
        observe_voltages=True,
    )  # fmt: skip
    obs, state = seeing.reset(jax.random.key(1), params)
    np.testing.assert_array_equal(obs[-3:], 0.0)
    a = VVOAction(jnp.array([30], jnp.int32), jnp.array([1, 1], jnp.int32), jnp.zeros(3))
    obs, state, _, _, _, info = jax.jit(seeing.step)(jax.random.key(0), state, a, params)
    n_mon = int(np.sum(engine.monitored))
    by_hand = [(info["v_min"] - 1) / 0.05, (info["v_max"] - 1) / 0.05, info["n_violations"] / n_mon]
    np.testing.assert_allclose(obs[-3:], by_hand, rtol=FLOAT64_EXACT)
    assert float(info["v_max"]) > 1.0  # tap 30 raises the voltages: the block is not all zeros


def test_capacitor_commands_keep_or_set_the_states(setup):
    engine, _, params = setup
    env = make_env(engine, physics=linear_physics, episode_length=6, obs_dtype=jnp.float64,
                   cap_commands=True)  # fmt: skip
    assert env.action_spec.discrete_sizes == (33, 3, 3)
    step = jax.jit(env.step)
    _, state = env.reset(jax.random.key(2), params)
    seen = [state.caps.tolist()]
    for c in ([0, 2], [1, 1], [2, 0], [1, 2]):
        a = VVOAction(state.taps, jnp.array(c, jnp.int32), jnp.zeros(3))
        _, state, *_ = step(jax.random.key(0), state, a, params)
        seen.append(state.caps.tolist())
    assert seen[1:] == [[0, 1], [0, 1], [1, 0], [1, 1]]
