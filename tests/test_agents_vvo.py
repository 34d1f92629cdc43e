"""The agents on the VVO environment itself: train, pre-train on the historical dataset, resume,
evaluate, through the CLI's code path (a linear stand-in for the power flow, synthetic profiles;
the JAX power flow is checked against OpenDSS in test_env_surrogate.py)."""

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from tolerances import (
    FLOAT32_ACCUM_ATOL,
    FLOAT32_ACCUM_RTOL,
    FLOAT32_RTOL,
    FLOAT32_STORED_PU,
    STAND_IN_LOSS_RTOL,
    VVR_PCT_ATOL,
)

from agents import load_logs
from jaxvvo.cli.train import Setup, as_transition, evaluate_run, train_run
from jaxvvo.data import synthetic_series
from jaxvvo.env import PhysicsResult, make_costs, make_env, make_params, split_rows
from jaxvvo.env.history import historical_dataset, history_transitions
from jaxvvo.grid.opendss import OpenDSSCase


def linear_physics(net, sc):
    """Voltages linear in the injections, the tap ratio and the capacitors; loss quadratic."""
    ratio = 1.0 + (sc.taps[0] - 16) * 0.00625
    inj = jnp.concatenate([sc.load_kw, sc.load_kvar, sc.pv_kw, sc.pv_kvar])
    vpu = ratio * (1.0 + net["k"] @ inj) + net["kc"] @ sc.caps.astype(inj.dtype)
    net_kw = jnp.sum(sc.load_kw) - jnp.sum(sc.pv_kw)
    return PhysicsResult(
        vpu=vpu,
        p_loss_kw=1e-5 * net_kw**2,
        converged=jnp.bool_(True),
        iterations=jnp.int32(1),
        residual=jnp.zeros((), vpu.dtype),
    )


@pytest.fixture(scope="module")
def stand_in():
    engine = OpenDSSCase("builtin:ieee13")
    data = synthetic_series(engine, days=8)
    frame = historical_dataset(engine, data, rows=split_rows(data, "history"), progress=False)
    n, L, G = len(engine.nodes), len(engine.loads), len(engine.pvs)
    rng = np.random.default_rng(0)
    net = {
        "k": jnp.asarray(rng.uniform(-1, 1, (n, 2 * L + 2 * G)) * 4e-5, jnp.float32),
        "kc": jnp.asarray(rng.uniform(0, 0.01, (n, 2)), jnp.float32),
    }
    costs = make_costs(v_min=engine.case.v_min, v_max=engine.case.v_max, dtype=jnp.float32)

    def setup(case, *, algo, history_path=None, progress=True):
        assert case == "stand-in"
        env = make_env(engine, physics=linear_physics, robust=algo == "robust_ddpg")
        kw = {"costs": costs, "network": net, "dtype": jnp.float32}
        params = make_params(env, engine, data, split="train", observe="actual", **kw)
        batch, _ = history_transitions(env, engine, data, frame, split="history", costs=costs)

        def eval_env(split):
            a, b = split_rows(data, split)
            first = a + 48 - (a % 48) if a % 48 else a + 48  # the first midnight after row a
            long_env = make_env(
                engine,
                physics=linear_physics,
                robust=env.layout.robust,
                episode_length=b - first - 2,
                info_voltages=True,
            )
            p = make_params(long_env, engine, data, split=split, observe="forecast", **kw)
            return long_env, p

        def series_row0(split):
            return max(split_rows(data, split)[0] - 1, 0)

        return Setup("ieee13", env, params, as_transition(batch), eval_env, series_row0)

    setup.data = data
    return setup, len(frame), engine


def test_robust_ddpg_trains_and_evaluates_on_the_vvo_env(stand_in, tmp_path):
    setup, n_history, engine = stand_in
    kw = {"algo": "robust_ddpg", "seeds": 2, "steps": 150, "out": tmp_path, "chunk": 60}
    done = train_run("stand-in", **kw, progress=False, setup_fn=setup)
    assert done["finished"] and done["steps_done"] == 150

    logs = load_logs(tmp_path / "train_log.npz")
    assert logs["reward"].shape == (2, 150)
    # the logged reward is Eq. (11) of the logged terms, times the reward scale 5
    terms = logs["info/loss_cost"] + logs["info/violation_cost"] + logs["info/switching_cost"]
    np.testing.assert_allclose(
        logs["reward"], -5.0 * terms, rtol=FLOAT32_ACCUM_RTOL, atol=FLOAT32_ACCUM_ATOL
    )
    assert np.isfinite(logs["train/critic_loss"]).all() and logs["updated"].all()
    # pre-training: Table II's 500 updates on the history (every half-hour but the split's ends)
    pre = load_logs(tmp_path / "logs" / "pretrain.npz")
    assert pre["critic_loss"].shape == (2, 500)
    assert n_history == 96
    assert (tmp_path / "training.png").stat().st_size > 10_000

    summary = evaluate_run(tmp_path, steps=40, progress=False, setup_fn=setup)
    record = np.load(tmp_path / "eval_test.npz")
    assert record["reward"].shape == (2, 40) and summary["ms_per_decision"] > 0
    # the metrics come from the sweep's own voltages and agree with the environment's counts
    n_mon = int(engine.monitored.sum())
    vvr = 100 * record["info/n_violations"].sum() / (2 * 40 * n_mon)
    assert summary["vvr_pct"] == pytest.approx(vvr, abs=VVR_PCT_ATOL)
    assert summary["loss_mean_mw"] == pytest.approx(
        record["info/p_loss_kw"].mean() / 1e3, rel=FLOAT32_RTOL
    )
    assert summary["v_min_pu"] == pytest.approx(record["info/v_min"].min(), abs=FLOAT32_STORED_PU)
    assert summary["seconds_per_step"] == pytest.approx(summary["ms_per_decision"] / 1e3)
    metrics = pd.read_csv(tmp_path / "metrics_test.csv")
    assert list(metrics["name"]) == [
        "robust_ddpg seed 0",
        "robust_ddpg seed 1",
        "robust_ddpg (all seeds)",
    ]
    # the sweep visits the split's rows in order, from its first midnight, without resets
    assert record["vpu"].shape == (2, 40, len(engine.nodes))
    t = record["info/t"]
    np.testing.assert_array_equal(np.diff(t, axis=1), 1)
    # `row` is the case-series row each step solved: the stand-in's loss is a closed form of
    # that row's actual loads and PV (an off-by-one against the series' extra row 0 breaks it)
    data = setup.data
    row = record["row"]
    a, _ = split_rows(data, "test")
    assert row[0, 0] >= a and row[0, 0] % 48 == 0
    net_kw = np.asarray(data.load_kw)[row].sum(-1) - np.asarray(data.pv_kw)[row].sum(-1)
    np.testing.assert_allclose(record["info/p_loss_kw"], 1e-5 * net_kw**2, rtol=STAND_IN_LOSS_RTOL)
    assert (pd.read_csv(tmp_path / "eval_test.csv")["row"].to_numpy() == row.ravel()).all()
    assert ((record["taps"] >= 0) & (record["taps"] <= 32)).all()
    # the robust observation carries the bounds: [s, y_L, y_U] is wider than s
    plain, robust = (make_env(engine, physics=None, robust=r) for r in (False, True))
    assert record["obs"].shape[-1] == robust.obs_dim == plain.obs_dim + 4 * plain.layout.n_bus
    for name in ("eval_test.csv", "actions.png", "voltages.png"):
        assert (tmp_path / name).stat().st_size > 1000
