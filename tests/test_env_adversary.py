"""The physics adversary: its set, its ascent, its gradient, the environment's reward with it,
and the evaluation's worst case (13-node feeder, JAX power flow, synthetic profiles)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import ADVERSARY_FD_RTOL, FD_ATOL, FLOAT64_EXACT

from jaxvvo.data import synthetic_series
from jaxvvo.env import VVOAction, make_env, make_params
from jaxvvo.env.adversary import Decision, attack_sweep, make_adversary, worst_case
from jaxvvo.env.core import reset_state
from jaxvvo.env.environment import surrogate_physics
from jaxvvo.env.uncertainty import flat, set_row, uncertainty_set
from jaxvvo.grid.opendss import OpenDSSCase

ROW = 40  # a half-hour of the synthetic series whose forecast is near the upper limit


@pytest.fixture(scope="module")
def case():
    engine = OpenDSSCase("builtin:ieee13")
    data = synthetic_series(engine)
    physics, net = surrogate_physics(engine)
    adv = make_adversary(physics, engine.monitored, n_loads=len(engine.loads))
    kva = jnp.asarray([pv.kva_rated for pv in engine.case.pvs])
    sc = engine.default_scenario()
    d = Decision(jnp.asarray(sc.taps), jnp.asarray(sc.caps), 0.5 * jnp.ones(len(kva)), kva)
    lim = (jnp.asarray(0.95), jnp.asarray(1.05))
    return engine, data, physics, net, adv, d, lim


def test_set_is_the_shrunk_enbpi_box(case):
    _, data, *_ = case
    rows = (10, 60)
    full = uncertainty_set(data, rows)
    half = uncertainty_set(data, rows, shrink=0.5)
    sel = slice(*rows)
    hat = np.concatenate([data.load_kw_hat[sel], data.load_kvar_hat[sel], data.pv_kw_hat[sel]], 1)
    lo = np.concatenate([data.load_kw_lo[sel], data.load_kvar_lo[sel], data.pv_kw_lo[sel]], 1)
    hi = np.concatenate([data.load_kw_hi[sel], data.load_kvar_hi[sel], data.pv_kw_hi[sel]], 1)
    np.testing.assert_allclose(full.lo, lo, rtol=FLOAT64_EXACT)
    np.testing.assert_allclose(full.hi, hi, rtol=FLOAT64_EXACT)
    np.testing.assert_allclose(half.lo, hat + 0.5 * (lo - hat), rtol=FLOAT64_EXACT)
    np.testing.assert_allclose(half.hi, hat + 0.5 * (hi - hat), rtol=FLOAT64_EXACT)
    assert np.all(half.lo <= half.hat) and np.all(half.hat <= half.hi)
    with pytest.raises(ValueError, match="shrink"):
        uncertainty_set(data, rows, shrink=0.0)


def test_set_names_a_crossed_bound():
    class Bad:
        load_kw_hat = load_kw_lo = load_kw_hi = np.ones((3, 2))
        load_kvar_hat = load_kvar_lo = load_kvar_hi = np.ones((3, 2))
        pv_kw_hat = pv_kw_hi = np.ones((3, 1))
        pv_kw_lo = np.full((3, 1), 2.0)

    with pytest.raises(ValueError, match="pv_kw_hi < pv_kw_lo at row 0 \\+ 0"):
        uncertainty_set(Bad(), (0, 3), where="test")


def test_pgd_stays_in_the_set_and_raises_the_objective(case):
    _, data, _, net, adv, d, lim = case
    row = set_row(uncertainty_set(data, (0, len(data.time))), ROW)
    half = set_row(uncertainty_set(data, (0, len(data.time)), shrink=0.5), ROW)
    point = row._replace(lo=row.hat, hi=row.hat)  # zero width: the forecast alone
    boxes = jax.tree_util.tree_map(lambda *a: jnp.stack(a), row, half, point)
    run = jax.jit(jax.vmap(lambda b: adv.pgd(net, d, b, lim, b.hat, steps=3)))
    out = run(boxes)
    j_hat = out.objective[2]  # the zero-width box holds the forecast alone
    assert np.all(out.x >= boxes.lo) and np.all(out.x <= boxes.hi)
    assert np.all(np.asarray(out.converged)) and int(out.n_failed.sum()) == 0
    assert float(out.objective[0]) > float(j_hat) + 1e-3  # a clear rise, not rounding
    assert float(out.objective[0]) >= float(out.objective[1]) >= float(out.objective[2])
    np.testing.assert_array_equal(out.x[2], row.hat)


def test_objective_gradient_is_central_differences(case):
    engine, data, *_ = case
    physics, net = surrogate_physics(engine, tol=1e-13)
    adv = make_adversary(physics, engine.monitored, n_loads=len(engine.loads))
    _, _, _, _, _, d, lim = case
    x = uncertainty_set(data, (0, len(data.time))).hat[ROW]
    u = np.random.default_rng(0).normal(size=x.shape)
    h = 0.3
    # one compiled function for the gradient and the differences
    vg = jax.jit(jax.vmap(jax.value_and_grad(lambda x: adv.objective(net, x, d, lim))))
    (_, f_plus, f_minus), (g, _, _) = vg(jnp.stack([x, x + h * u, x - h * u]))
    fd = (f_plus - f_minus) / (2 * h)
    np.testing.assert_allclose(fd, g @ u, rtol=ADVERSARY_FD_RTOL, atol=FD_ATOL)


def test_no_adversary_leaves_the_environment_as_it_was(case):
    engine, data, _, net, *_ = case
    plain = make_env(engine)
    none = make_env(engine, adversary="none")
    assert plain.attacks is None and none.attacks is None
    p0 = make_params(plain, engine, data, network=net)
    p1 = make_params(none, engine, data, network=net)
    assert p0.series.uncertainty is None
    assert jax.tree_util.tree_structure(p0) == jax.tree_util.tree_structure(p1)
    with pytest.raises(ValueError, match="adversary must be one of"):
        make_env(engine, adversary="strong")
    with pytest.raises(ValueError, match="adversary_shrink"):
        make_env(engine, adversary="pgd", adversary_shrink=1.5)


def test_a_sweep_is_attacked_at_the_settings_it_put_in_force(case):
    # a record of an environment with tap commands holds the taps put in force
    # (agents.rollout), which the attack must hold as they are, not resolve again as commands
    engine, data, _, net, adv, d, lim = case
    env = make_env(engine, obs_dtype=jnp.float64, tap_step=2)
    params = make_params(env, engine, data, observe="actual", network=net)
    t = np.array([20, 21, 22])
    record = {"taps": np.array([[0, 0, 0], [32, 32, 32], [16, 16, 16]]),
              "caps": np.ones((3, 2), np.int32), "q": np.zeros((3, 3)), "info/t": t}  # fmt: skip
    record["taps"] = record["taps"][:, : env.spec.n_regulators]
    record["q"] = record["q"][:, : env.spec.n_inverters]
    uset = uncertainty_set(data, (0, len(data.time)), shrink=1e-9)  # the forecast point
    found = attack_sweep(env, params, uset, record, jax.random.key(0), steps=1, restarts=1)
    held = d._replace(
        taps=jnp.asarray(record["taps"]),
        caps=jnp.asarray(record["caps"]),
        q=jnp.zeros((3, *d.q.shape)),
        pv_kva=jnp.broadcast_to(d.pv_kva, (3, *d.pv_kva.shape)),
    )

    def count(names):
        x = flat(*(jnp.asarray(getattr(data, k)[t]) for k in names))
        ev = jax.vmap(lambda xi, di: adv.evaluate(net, xi, di, lim).n_violations)
        return np.asarray(jax.jit(ev)(x, held))

    expect = np.maximum(
        count(("load_kw", "load_kvar", "pv_kw")),
        count(("load_kw_hat", "load_kvar_hat", "pv_kw_hat")),
    )
    np.testing.assert_array_equal(np.asarray(found.n_violations), expect)
    assert expect[0] > 0 and expect[1] > 0  # tap 0 and tap 32 violate: the taps were held


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["corners", "pgd"])
def test_adversarial_reward_takes_the_worst_violations(case, kind):
    engine, data, _, net, *_ = case
    plain = make_env(engine, obs_dtype=jnp.float64)
    env = make_env(engine, obs_dtype=jnp.float64, adversary=kind, adversary_steps=3)
    p_plain = make_params(plain, engine, data, observe="actual", network=net)
    p_adv = make_params(env, engine, data, observe="actual", network=net)
    n = 4
    keys = jax.random.split(jax.random.key(0), n)
    states = jax.vmap(lambda k: reset_state(plain, k, p_plain))(keys)
    states = states._replace(t=states.t + jnp.arange(n, dtype=jnp.int32) * 7 + 20)
    rng = np.random.default_rng(1)
    actions = VVOAction(
        taps=jnp.asarray(rng.integers(12, 21, (n, plain.spec.n_regulators)), jnp.int32),
        caps=jnp.asarray(rng.integers(0, 2, (n, plain.spec.n_capacitors)), jnp.int32),
        q=jnp.asarray(rng.uniform(-1, 1, (n, plain.spec.n_inverters))),
    )
    step = lambda e, p: jax.jit(jax.vmap(e.step, in_axes=(0, 0, 0, None)))(  # noqa: E731
        keys, states, actions, p
    )
    _, _, r0, *_, i0 = step(plain, p_plain)
    _, _, r1, *_, i1 = step(env, p_adv)
    for k in ("loss_cost", "switching_cost", "violation_cost", "n_violations", "p_loss_kw"):
        np.testing.assert_array_equal(i1[k], i0[k])
    assert np.all(i1["adv_violation_cost"] >= i0["violation_cost"])
    assert np.all(np.asarray(r1) <= np.asarray(r0))
    assert np.any(i1["adv_n_violations"] > i0["n_violations"])
    expect = -5.0 * (i0["loss_cost"] + i1["adv_violation_cost"] + i0["switching_cost"])
    np.testing.assert_allclose(r1, expect, rtol=FLOAT64_EXACT)


@pytest.mark.slow
def test_worst_case_is_at_least_the_actual(case):
    _, data, _, net, adv, d, lim = case
    t = np.arange(20, 36)
    boxes = set_row(uncertainty_set(data, (0, len(data.time))), t)
    x = flat(*(jnp.asarray(getattr(data, k)[t]) for k in ("load_kw", "load_kvar", "pv_kw")))
    ds = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (len(t), *a.shape)), d)
    out = jax.jit(
        lambda k: worst_case(adv, net, ds, boxes, x, lim, k, steps=2, restarts=1, batch_size=8)
    )(jax.random.key(0))
    actual = jax.vmap(lambda xi: adv.evaluate(net, xi, d, lim))(x)
    assert np.all(np.asarray(actual.ok))
    assert np.all(out.n_violations >= actual.n_violations)
    assert np.sum(out.n_violations) > np.sum(actual.n_violations)
