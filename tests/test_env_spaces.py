"""The hybrid action pytree, its unit and box forms, and the Eq. (5) inverter clipping."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import FLOAT32_ATOL, FLOAT64_EXACT

from jaxvvo.env.spaces import (
    ActionSpec,
    VVOAction,
    action_from_box,
    action_from_unit,
    action_to_box,
    action_to_unit,
    cap_commands,
    clip_action,
    inverter_kvar,
    resolve_action,
    tap_commands,
)
from jaxvvo.grid.cases import get_case

SPEC = ActionSpec(n_regulators=2, n_capacitors=2, n_inverters=3)


def test_spec_of_the_paper_cases():
    assert ActionSpec.from_case(get_case("ieee13")) == ActionSpec(1, 33, 2, 3)
    spec = ActionSpec.from_case(get_case("ieee123"))
    assert (spec.n_regulators, spec.n_capacitors, spec.n_inverters) == (5, 4, 8)
    assert spec.discrete_sizes == (33,) * 5 + (2,) * 4
    assert spec.n_devices == 17 and spec.neutral_tap == 16


def test_unit_and_box_forms_round_trip_on_the_whole_grid():
    q = jnp.array([-1.0, 0.25, 1.0])
    for t0, t1, c0, c1 in itertools.product(range(33), (0, 32), (0, 1), (0, 1)):
        a = VVOAction(jnp.array([t0, t1], jnp.int32), jnp.array([c0, c1], jnp.int32), q)
        for back in (
            action_from_unit(SPEC, *action_to_unit(SPEC, a)),
            action_from_box(SPEC, action_to_box(SPEC, a)),
        ):
            np.testing.assert_array_equal(back.taps, a.taps)
            np.testing.assert_array_equal(back.caps, a.caps)
            np.testing.assert_allclose(back.q, a.q, rtol=0, atol=FLOAT32_ATOL)


def test_unit_form_reads_sigmoid_and_tanh_heads():
    a = action_from_unit(
        SPEC, jnp.array([0.5 / 32 - 1e-6, 1.7, 0.49, 0.51]), jnp.array([-3.0, 0.3, 2.0])
    )
    assert a.taps.tolist() == [0, 32]  # round(32 x), x clipped to [0, 1]
    assert a.caps.tolist() == [0, 1]  # x > 0.5
    np.testing.assert_allclose(a.q, [-1.0, 0.3, 1.0])
    assert a.taps.dtype == jnp.int32 and a.caps.dtype == jnp.int32
    discrete, continuous = action_to_unit(SPEC, a)
    assert discrete.shape == (4,) and continuous.shape == (3,)
    assert float(discrete.min()) >= 0 and float(discrete.max()) <= 1


def test_box_form_is_symmetric_and_checks_its_length():
    a = action_from_box(SPEC, -jnp.ones(7))
    assert a.taps.tolist() == [0, 0] and a.caps.tolist() == [0, 0]
    a = action_from_box(SPEC, jnp.ones(7))
    assert a.taps.tolist() == [32, 32] and a.caps.tolist() == [1, 1]
    assert action_from_box(SPEC, jnp.zeros(7)).taps.tolist() == [16, 16]
    with pytest.raises(ValueError, match=r"expected \(7,\)"):
        action_from_box(SPEC, jnp.zeros(6))


def test_clip_action_makes_any_action_valid():
    a = clip_action(
        SPEC, VVOAction(jnp.array([-4, 40]), jnp.array([3, -1]), jnp.array([-2.0, 0.1, 9.0]))
    )
    assert a.taps.tolist() == [0, 32] and a.caps.tolist() == [1, 0]
    np.testing.assert_allclose(a.q, [-1.0, 0.1, 1.0])
    a = clip_action(SPEC, VVOAction(jnp.array([3.6, 0.2]), jnp.array([0.7, 0.2]), jnp.zeros(3)))
    assert a.taps.tolist() == [4, 0] and a.caps.tolist() == [1, 0]


def test_inverter_kvar_obeys_eq5():
    kva = jnp.full(3, 550.0)
    # At 500 kW of a 550 kVA inverter: sqrt(550^2 - 500^2) = 229.128... kvar left.
    kvar = inverter_kvar(jnp.array([1.0, -1.0, 0.5]), jnp.full(3, 500.0), kva)
    np.testing.assert_allclose(
        kvar, [229.128784747792, -229.128784747792, 114.564392373896], rtol=FLOAT64_EXACT
    )
    # The paper's example: s = 1.1 p -> |q| <= sqrt(1.21 - 1) p = 0.4583 p.
    np.testing.assert_allclose(inverter_kvar(1.0, 1.0, 1.1), np.sqrt(0.21), rtol=FLOAT64_EXACT)
    # No headroom at or above the rating, and never NaN.
    np.testing.assert_array_equal(
        inverter_kvar(jnp.ones(3), jnp.array([550.0, 600.0, 0.0]), kva)[:2], [0, 0]
    )
    rng = np.random.default_rng(0)
    q, p = rng.uniform(-3, 3, 1000), rng.uniform(0, 560, 1000)
    k = jax.jit(inverter_kvar)(q, p, jnp.full(1000, 550.0))
    assert np.all(np.abs(k) <= np.sqrt(np.maximum(550.0**2 - p**2, 0)) * (1 + FLOAT64_EXACT))
    np.testing.assert_allclose(
        k, np.clip(q, -1, 1) * np.sqrt(np.maximum(550.0**2 - p**2, 0)), rtol=FLOAT64_EXACT
    )


def test_tap_commands_move_from_the_taps_in_force():
    spec = ActionSpec(n_regulators=3, n_capacitors=1, n_inverters=1, tap_step=2)
    assert spec.tap_choices == 5 and spec.discrete_sizes == (5, 5, 5, 2)
    now = jnp.array([0, 16, 31], jnp.int32)
    for c in itertools.product(range(5), repeat=3):
        a = VVOAction(jnp.array(c, jnp.int32), jnp.array([1], jnp.int32), jnp.array([0.5]))
        out = resolve_action(spec, now, a)
        by_hand = [min(max(int(n) + int(x) - 2, 0), 32) for n, x in zip(now, c, strict=True)]
        assert out.taps.tolist() == by_hand
        # the unit form spans the commands: round(4 x) is command x
        np.testing.assert_array_equal(action_from_unit(spec, *action_to_unit(spec, a)).taps, c)
    # the commands toward a target: the move, cut to the step
    target = jnp.array([1, 10, 32], jnp.int32)
    assert tap_commands(spec, now, target).tolist() == [3, 0, 3]
    back = resolve_action(spec, now, VVOAction(tap_commands(spec, now, target), a.caps, a.q))
    assert back.taps.tolist() == [1, 14, 32]
    # without a tap_step the action is the taps themselves
    plain = ActionSpec(n_regulators=3, n_capacitors=1, n_inverters=1)
    assert tap_commands(plain, now, target).tolist() == target.tolist()
    assert resolve_action(plain, now, a).taps.tolist() == list(c)
    with pytest.raises(ValueError, match="tap_step 17"):
        ActionSpec(n_regulators=1, tap_step=17)


def test_capacitor_commands_keep_or_set_the_states_in_force():
    spec = ActionSpec(n_regulators=1, n_capacitors=3, n_inverters=0, cap_commands=True)
    assert spec.cap_choices == 3 and spec.discrete_sizes == (33, 3, 3, 3)
    now = jnp.array([0, 1, 1], jnp.int32)
    for c in itertools.product(range(3), repeat=3):
        a = VVOAction(jnp.array([16], jnp.int32), jnp.array(c, jnp.int32), jnp.zeros(0))
        out = resolve_action(spec, jnp.array([16]), a, now)
        by_hand = [int(n) if x == 1 else x // 2 for n, x in zip(now, c, strict=True)]
        assert out.caps.tolist() == by_hand
        # the unit form spans the commands: round(2 x) is command x
        np.testing.assert_array_equal(action_from_unit(spec, *action_to_unit(spec, a)).caps, c)
        # the commands that reach a state from the states in force reach it
        back = cap_commands(spec, now, out.caps)
        again = resolve_action(spec, jnp.array([16]), a._replace(caps=back), now)
        assert again.caps.tolist() == by_hand
    assert cap_commands(spec, now, jnp.array([0, 1, 0])).tolist() == [1, 1, 0]
