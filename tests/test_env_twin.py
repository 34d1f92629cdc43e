"""The OpenDSS twin: Gymnasium's own checks, Eq. (11) by hand on real OpenDSS steps, Q clipping."""

import gymnasium
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from tolerances import FLOAT64_EXACT, OPENDSS_RESOLVE_LOSS_RTOL

from jaxvvo.data import synthetic_series
from jaxvvo.env.spaces import VVOAction
from jaxvvo.env.twin import OpenDSSVVOEnv
from jaxvvo.grid.opendss import OpenDSSCase


@pytest.fixture(scope="module")
def engine():
    return OpenDSSCase("builtin:ieee13")


@pytest.fixture(scope="module")
def twin(engine):
    return OpenDSSVVOEnv(engine, synthetic_series(engine), split="train", obs_dtype=np.float64)


class _NoIterationCount(gymnasium.Wrapper):
    """OpenDSS warm-starts from its previous solution: a repeated step agrees to the 1e-10 solve
    tolerance but may take a different number of iterations, which the checker's exact
    determinism test on ``info`` would flag."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return (
            obs,
            reward,
            terminated,
            truncated,
            {k: v for k, v in info.items() if k != "pf_iterations"},
        )


@pytest.mark.filterwarnings("ignore::UserWarning")  # the checker's notes on unbounded boxes
def test_gymnasium_checker_passes(engine):
    env = OpenDSSVVOEnv(engine, synthetic_series(engine), split="test", robust=True)
    check_env(_NoIterationCount(env), skip_render_check=True)
    assert isinstance(env.action_space, gymnasium.spaces.Box)
    assert env.action_space.shape == (6,) and env.observation_space.shape == (95,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)


def test_reward_terms_by_hand_on_opendss_steps(twin, engine):
    twin.reset(seed=3)
    taps, caps = int(twin.state.taps[0]), np.asarray(twin.state.caps)
    rng = np.random.default_rng(0)
    for _ in range(6):
        a = VVOAction(
            taps=jnp.array([rng.integers(0, 33)], jnp.int32),
            caps=jnp.asarray(rng.integers(0, 2, 2), jnp.int32),
            q=jnp.asarray(rng.uniform(-1, 1, 3)),
        )
        _obs, reward, terminated, _truncated, info = twin.step(a)
        vpu = info["vpu"][engine.monitored]
        assert info["converged"] and not terminated
        n_viol = int(np.sum((vpu < 0.95) | (vpu > 1.05)))
        switchings = abs(int(a.taps[0]) - taps) + int(np.sum(np.abs(np.asarray(a.caps) - caps)))
        loss = engine.solve(info["scenario"]).p_loss_kw
        by_hand = -5.0 * (20.0 * loss / 1000.0 + 1.0 * n_viol + 0.1 * switchings)
        assert int(info["n_violations"]) == n_viol and int(info["switchings"]) == switchings
        # the re-solve warm-starts elsewhere
        assert float(info["p_loss_kw"]) == pytest.approx(loss, rel=OPENDSS_RESOLVE_LOSS_RTOL)
        assert reward == pytest.approx(by_hand, rel=OPENDSS_RESOLVE_LOSS_RTOL)
        assert float(info["v_min"]) == pytest.approx(vpu.min()) and float(
            info["v_max"]
        ) == pytest.approx(vpu.max())
        assert float(info["v_mean"]) == pytest.approx(vpu.mean())
        taps, caps = int(a.taps[0]), np.asarray(a.caps)
        np.testing.assert_array_equal(twin.state.taps, a.taps)


def test_inverter_q_is_clipped_at_the_actual_pv(twin, engine):
    twin.reset(options={"start": 20})  # 09:30 of the split's first day: sun
    row = int(twin.state.t)
    pv_kw = np.asarray(twin.params.series.pv_kw[row])
    assert np.all(pv_kw > 0)
    _, _, _, _, info = twin.step(
        VVOAction(jnp.array([16]), jnp.array([1, 1]), jnp.array([1.0, -1.0, 7.0]))
    )
    headroom = np.sqrt(550.0**2 - pv_kw**2)
    np.testing.assert_allclose(
        info["scenario"].pv_kvar, headroom * np.array([1, -1, 1]), rtol=FLOAT64_EXACT
    )
    dss = engine.dss
    for name, kvar in zip(engine.pvs, info["scenario"].pv_kvar):  # what OpenDSS was given
        dss.Generators.Name(name)
        assert dss.Generators.kvar() == pytest.approx(kvar, rel=FLOAT64_EXACT)
        assert abs(kvar) <= np.sqrt(550.0**2 - dss.Generators.kW() ** 2) * (1 + FLOAT64_EXACT)


def test_episode_truncates_after_a_day(engine):
    env = OpenDSSVVOEnv(engine, synthetic_series(engine), split="train", episode_length=5)
    _obs, info = env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]
    assert int(env.state.t) == info["t"] + 5
