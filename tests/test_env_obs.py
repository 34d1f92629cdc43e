"""The observation: layout, shapes, normalisation and values against the series by hand."""

import types

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from tolerances import FLOAT32_RTOL, FLOAT64_EXACT

from jaxvvo.data import synthetic_series
from jaxvvo.env import make_env, make_params, split_rows
from jaxvvo.env.core import observation, reset_state
from jaxvvo.env.obs import time_features
from jaxvvo.grid.opendss import OpenDSSCase


@pytest.fixture(scope="module")
def engine():
    return OpenDSSCase("builtin:ieee13")


@pytest.fixture(scope="module")
def data(engine):
    return synthetic_series(engine)


def test_layout_of_ieee13(engine):
    env = make_env(engine, physics=None)
    buses = env.layout.buses
    assert set(buses) == set(engine.load_buses) | {"634", "680", "684"}
    assert len(buses) == 11  # 9 load buses plus PV-only 680 and 684
    assert env.obs_dim == 4 * 11 + 1 + 2 + 4 == 51
    robust = make_env(engine, physics=None, robust=True)
    assert robust.obs_dim == 51 + 4 * 11
    sl = robust.layout.slices()
    assert list(sl) == [
        "p_prev",
        "p_hat",
        "q_prev",
        "q_hat",
        "taps",
        "caps",
        "time",
        "p_lo",
        "p_hi",
        "q_lo",
        "q_hi",
    ]
    assert sl["q_hi"].stop == robust.obs_dim


def test_time_features_at_known_times():
    t = np.array(
        ["2016-01-04T00:00", "2016-01-04T06:00", "2016-01-07T12:00"], dtype="datetime64[m]"
    )
    f = time_features(t)  # 2016-01-04 is a Monday
    np.testing.assert_allclose(f[0], [0, 1, 0, 1], atol=FLOAT64_EXACT)
    np.testing.assert_allclose(f[1, :2], [1, 0], atol=FLOAT64_EXACT)
    week = (3.5) / 7 * 2 * np.pi  # Thursday noon
    np.testing.assert_allclose(f[2], [0, -1, np.sin(week), np.cos(week)], atol=FLOAT64_EXACT)
    local = pd.DatetimeIndex(t).tz_localize("Europe/Berlin")  # wall-clock time counts
    np.testing.assert_allclose(time_features(local), f, atol=FLOAT64_EXACT)


def test_observation_values_by_hand(engine, data):
    env = make_env(engine, physics=None, robust=True, obs_dtype=jnp.float64)
    params = make_params(env, engine, data, split="train", observe="forecast")
    a, _ = split_rows(data, "train")
    s = params.series
    assert s.load_kw.shape[0] == split_rows(data, "train")[1] - a + 1  # the row before the split
    starts = np.asarray(s.starts)[: int(s.n_starts)]
    assert np.all((starts - 1 + a) % 48 == 0) and starts.min() >= 1
    state = reset_state(env, None, params, start=starts[0])
    pv_kvar = np.array([10.0, -20.0, 30.0])
    state = state._replace(
        taps=jnp.array([20]), caps=jnp.array([0, 1]), pv_kvar=jnp.asarray(pv_kvar)
    )
    obs = np.asarray(observation(env, params, state))
    assert obs.shape == (env.obs_dim,) and np.all(np.isfinite(obs))
    row = a - 1 + int(starts[0])  # row of the full series
    buses = env.layout.buses
    kva = {"634": 550.0, "680": 550.0, "684": 550.0}
    scale = {b: kva.get(b, 0.0) for b in buses}
    for bus, p, q in zip(engine.load_buses, engine.load_kw0, engine.load_kvar0):
        scale[bus] += np.hypot(p, q)
    p_prev, p_hat, q_prev, q_hat = ({b: 0.0 for b in buses} for _ in range(4))
    lo = {k: {b: 0.0 for b in buses} for k in ("p_lo", "p_hi", "q_lo", "q_hi")}
    for i, bus in enumerate(engine.load_buses):
        p_prev[bus] -= data.load_kw[row - 1, i]
        q_prev[bus] -= data.load_kvar[row - 1, i]
        p_hat[bus] -= data.load_kw_hat[row, i]
        q_hat[bus] -= data.load_kvar_hat[row, i]
        lo["p_lo"][bus] -= data.load_kw_hi[row, i]
        lo["p_hi"][bus] -= data.load_kw_lo[row, i]
        lo["q_lo"][bus] -= data.load_kvar_hi[row, i]
        lo["q_hi"][bus] -= data.load_kvar_lo[row, i]
    for g, pv in enumerate(engine.case.pvs):
        p_prev[pv.bus] += data.pv_kw[row - 1, g]
        q_prev[pv.bus] += pv_kvar[g]
        p_hat[pv.bus] += data.pv_kw_hat[row, g]
        lo["p_lo"][pv.bus] += data.pv_kw_lo[row, g]
        lo["p_hi"][pv.bus] += data.pv_kw_hi[row, g]
    sl = env.layout.slices()
    for block, ref in [
        ("p_prev", p_prev),
        ("p_hat", p_hat),
        ("q_prev", q_prev),
        ("q_hat", q_hat),
        *lo.items(),
    ]:
        np.testing.assert_allclose(
            obs[sl[block]], [ref[b] / scale[b] for b in buses], rtol=FLOAT64_EXACT, err_msg=block
        )
    np.testing.assert_allclose(obs[sl["taps"]], [(20 - 16) / 16])
    np.testing.assert_array_equal(obs[sl["caps"]], [-1, 1])
    np.testing.assert_allclose(
        obs[sl["time"]], [0, 1, *time_features(data.time[row : row + 1])[0, 2:]], atol=FLOAT64_EXACT
    )
    assert np.all(obs[sl["p_lo"]] <= obs[sl["p_hat"]] + FLOAT64_EXACT) and np.all(
        obs[sl["p_hat"]] <= obs[sl["p_hi"]] + FLOAT64_EXACT
    )


def test_offline_observes_actual_values(engine, data):
    env = make_env(engine, physics=None)
    params = make_params(env, engine, data, split="train", observe="actual")
    s = params.series
    np.testing.assert_array_equal(s.p_obs, s.p_bus)
    state = reset_state(env, None, params, start=s.starts[0])
    obs = np.asarray(observation(env, params, state))
    assert obs.dtype == np.float32 and obs.shape == (51,) and s.bounds.shape[1] == 0
    sl = env.layout.slices()
    np.testing.assert_allclose(
        obs[sl["p_hat"]], np.asarray(s.p_bus[s.starts[0]] / s.scale), rtol=FLOAT32_RTOL
    )
    assert np.all(np.abs(obs) <= 2.0)  # normalised: |injection| within two bus ratings


def _contract(data, **replaced):
    """The series' contract arrays (and time and split) as a plain object, some replaced."""
    names = [
        f"{k}{s}" for k in ("load_kw", "load_kvar", "pv_kw") for s in ("", "_hat", "_lo", "_hi")
    ]
    fields = {name: getattr(data, name) for name in ("time", "split", *names)}
    return types.SimpleNamespace(**(fields | replaced))


def test_bad_series_are_named(engine, data):
    env = make_env(engine, physics=None, robust=True)
    with pytest.raises(ValueError, match="no field 'load_kw_lo'"):
        make_params(env, engine, _contract(data, load_kw_lo=None), split="train")
    with pytest.raises(ValueError, match="no full day"):
        make_params(env, engine, data, split=(100, 130))
    with pytest.raises(ValueError, match="no split 'valid'"):
        make_params(env, engine, data, split="valid")
    with pytest.raises(ValueError, match="'load_kw' has"):
        make_params(env, engine, _contract(data, load_kw=data.load_kw[:, :3]), split="train")


def test_the_last_solutions_voltages_are_observed(engine, data):
    env = make_env(engine, physics=None, robust=True, observe_voltages=True, obs_dtype=jnp.float64)
    assert env.obs_dim == 51 + 4 * 11 + 3
    sl = env.layout.slices()
    assert list(sl)[-1] == "v_prev" and sl["v_prev"] == slice(env.obs_dim - 3, env.obs_dim)
    params = make_params(env, engine, data, split="train", observe="forecast")
    state = reset_state(env, None, params, start=int(params.series.starts[0]))
    # an episode's first step has no last solution: every voltage nominal
    np.testing.assert_array_equal(np.asarray(observation(env, params, state))[sl["v_prev"]], 0.0)
    state = state._replace(v_prev=jnp.array([0.93, 1.06, 0.25]))
    got = np.asarray(observation(env, params, state))[sl["v_prev"]]
    np.testing.assert_allclose(got, [-1.4, 1.2, 0.25], rtol=0, atol=FLOAT64_EXACT)
    # the rest of the observation is the one without the block
    plain = make_env(engine, physics=None, robust=True, obs_dtype=jnp.float64)
    full = np.asarray(observation(env, params, state))
    np.testing.assert_array_equal(np.asarray(observation(plain, params, state)), full[:-3])
