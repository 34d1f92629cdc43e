"""Eq. (11) term by term against numbers worked out by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvvo.env.reward import make_costs, reward_terms, summarize

MONITORED = np.array([False, False, True, True, True, True, True, True])


def test_reward_of_a_known_step_by_hand():
    vpu = jnp.array([1.2, 0.5, 0.949, 0.95, 1.0, 1.05, 1.0501, 0.93])  # first two unmonitored
    costs = make_costs()
    s = summarize(vpu, 36.0, True, MONITORED, costs.v_min, costs.v_max)
    assert int(s.n_violations) == 3  # 0.949, 1.0501, 0.93; the limits themselves are inside
    assert float(s.v_min) == pytest.approx(0.93) and float(s.v_max) == pytest.approx(1.0501)
    assert float(s.v_mean) == pytest.approx(np.mean([0.949, 0.95, 1.0, 1.05, 1.0501, 0.93]))
    terms = reward_terms(
        costs, s, jnp.array([16]), jnp.array([19]), jnp.array([1, 0]), jnp.array([0, 0])
    )
    assert int(terms.switchings) == 4  # three tap positions and one capacitor
    assert float(terms.loss_cost) == pytest.approx(20.0 * 0.036)  # $/MWh x MW (loss_hours 1)
    assert float(terms.violation_cost) == pytest.approx(3.0)
    assert float(terms.switching_cost) == pytest.approx(0.4)
    assert float(terms.reward) == pytest.approx(-5.0 * (0.72 + 3.0 + 0.4))


def test_energy_reading_and_cost_overrides():
    s = summarize(jnp.ones(8), 50.0, True, MONITORED, 0.95, 1.05)
    costs = make_costs(loss_hours=0.5, scale=1.0, c_u=1.0)
    terms = reward_terms(costs, s, jnp.array([3, 4]), jnp.array([4, 2]), jnp.zeros(0), jnp.zeros(0))
    assert float(terms.loss_cost) == pytest.approx(20.0 * 0.05 * 0.5)
    assert float(terms.reward) == pytest.approx(-(0.5 + 3.0))


def test_failed_power_flow_is_penalised_never_nan():
    costs = make_costs()
    for vpu, loss, converged in [
        (jnp.full(8, jnp.nan), jnp.nan, False),
        (jnp.ones(8), 10.0, False),
        (jnp.array([1.0] * 7 + [jnp.inf]), 10.0, True),
    ]:
        s = jax.jit(summarize, static_argnums=3)(vpu, loss, converged, tuple(MONITORED), 0.95, 1.05)
        assert not bool(s.ok)
        assert int(s.n_violations) == 6  # every monitored phase voltage
        terms = reward_terms(costs, s, jnp.array([16]), jnp.array([16]), jnp.zeros(0), jnp.zeros(0))
        assert np.isfinite(float(terms.reward)) and float(terms.reward) == pytest.approx(-30.0)
        assert all(np.isfinite(float(x)) for x in s)
