"""The historical dataset: taps are what OpenDSS's controllers settle on, re-solved in a fresh
engine; the schema round-trips through parquet; pre-training transitions by hand."""

import numpy as np
import pytest
from tolerances import (
    FLOAT32_ACCUM_RTOL,
    FLOAT32_RTOL,
    FLOAT32_STORED_PU,
    OPENDSS_RESOLVE_LOSS_RTOL,
)

from jaxvvo.data import synthetic_series
from jaxvvo.env import (
    baseline_metrics,
    historical_dataset,
    history_transitions,
    make_env,
    read_dataset,
    settings_before,
    write_dataset,
)
from jaxvvo.grid.opendss import OpenDSSCase, Scenario


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    engine = OpenDSSCase("builtin:ieee13")
    data = synthetic_series(engine, days=4)
    frame = historical_dataset(engine, data, progress=False)
    path = tmp_path_factory.mktemp("ds") / "ieee13.parquet"
    write_dataset(frame, path)
    return engine, data, read_dataset(path)


def _cols(frame, prefix, names):
    return np.stack([frame[f"{prefix}.{n}"].to_numpy() for n in names], axis=-1)


def test_schema_round_trips(built):
    engine, data, frame = built
    case = engine.case
    assert len(frame) == len(data.time) and frame["row"].tolist() == list(range(len(frame)))
    assert frame["tap.reg1"].dtype == np.int16 and frame["cap.cap1"].dtype == np.int8
    assert frame["vpu.650.1"].dtype == np.float32 and frame["converged"].all()
    assert frame.attrs["jaxvvo.case"] == "ieee13"
    np.testing.assert_allclose(_cols(frame, "load_kw", engine.loads), data.load_kw)
    np.testing.assert_array_equal(_cols(frame, "pv_kvar", engine.pvs), 0.0)
    assert [c for c in frame.columns if c.startswith("tap_xfmr.")] == [
        f"tap_xfmr.{t}" for t in case.regulator_transformers
    ]
    vpu = _cols(frame, "vpu", engine.nodes)[:, engine.monitored].astype(float)
    n_viol = np.sum((vpu < 0.95) | (vpu > 1.05), axis=1)
    np.testing.assert_array_equal(frame["n_violations"], n_viol)
    np.testing.assert_allclose(frame["v_min"], vpu.min(axis=1), atol=FLOAT32_STORED_PU)
    np.testing.assert_allclose(frame["v_max"], vpu.max(axis=1), atol=FLOAT32_STORED_PU)
    np.testing.assert_allclose(frame["v_mean"], vpu.mean(axis=1), atol=FLOAT32_STORED_PU)


def test_taps_are_what_the_controllers_settle_on_in_a_fresh_engine(built):
    _, data, frame = built
    fresh = OpenDSSCase("builtin:ieee13")
    case = fresh.case
    taps = _cols(frame, "tap", [g.name for g in case.regulators])
    xfmr = _cols(frame, "tap_xfmr", case.regulator_transformers)
    caps = _cols(frame, "cap", [u.name for u in case.capacitors])
    assert len(np.unique(xfmr, axis=0)) > 3  # the controllers do move over the days
    rows = np.random.default_rng(0).choice(np.arange(1, len(frame)), 12, replace=False)
    for t in sorted(rows):
        s = Scenario(data.load_kw[t], data.load_kvar[t], data.pv_kw[t], np.zeros(3),
                     taps[t - 1], caps[t - 1])  # fmt: skip
        out = fresh.solve_controlled(s, start="scenario", transformer_taps=xfmr[t - 1])
        assert out.result.converged
        np.testing.assert_array_equal(out.transformer_taps, xfmr[t])
        np.testing.assert_array_equal(out.taps, taps[t])
        np.testing.assert_array_equal(out.caps, caps[t])
        stored = _cols(frame.iloc[[t]], "vpu", fresh.nodes)[0]  # float32
        np.testing.assert_allclose(out.result.vpu, stored, rtol=0, atol=FLOAT32_STORED_PU)
        assert out.result.p_loss_kw == pytest.approx(
            frame["p_loss_kw"][t], rel=OPENDSS_RESOLVE_LOSS_RTOL
        )
        # Settled means settled: starting from its own settings the controller stays there.
        again = fresh.solve_controlled(s._replace(taps=taps[t], caps=caps[t]),
                                       transformer_taps=xfmr[t])  # fmt: skip
        np.testing.assert_array_equal(again.transformer_taps, xfmr[t])
    first = fresh.solve_controlled(
        Scenario(data.load_kw[0], data.load_kvar[0], data.pv_kw[0], np.zeros(3),
                 *fresh.default_scenario()[4:]), start="neutral")  # fmt: skip
    np.testing.assert_array_equal(first.transformer_taps, xfmr[0])


def test_pretraining_transitions_by_hand(built):
    engine, data, frame = built
    env = make_env(engine, physics=None)
    batch, info = history_transitions(env, engine, data, frame, split="history")
    a, b = data.split.history
    rows = np.arange(a + 1, b - 1)
    assert batch.obs.shape == (len(rows), env.obs_dim) and not np.any(batch.done)
    taps = frame["tap.reg1"].to_numpy()
    caps = _cols(frame, "cap", ["cap1", "cap2"])
    np.testing.assert_array_equal(batch.action.taps[:, 0], taps[rows])
    np.testing.assert_array_equal(batch.action.q, 0.0)
    switch = np.abs(taps[rows] - taps[rows - 1]) + np.abs(caps[rows] - caps[rows - 1]).sum(1)
    loss = frame["p_loss_kw"].to_numpy()[rows]
    viol = frame["n_violations"].to_numpy()[rows]
    by_hand = -5.0 * (20.0 * loss / 1000 + viol + 0.1 * switch)
    np.testing.assert_allclose(batch.reward, by_hand, rtol=FLOAT32_RTOL)
    np.testing.assert_array_equal(info["switchings"], switch)
    # Half-hours chain: what one transition reaches is what the next one starts from.
    np.testing.assert_allclose(batch.next_obs[:-1], batch.obs[1:], rtol=0, atol=0)
    sl = env.layout.slices()
    np.testing.assert_allclose(batch.obs[:, sl["taps"]][:, 0], (taps[rows - 1] - 16) / 16)
    # Without stored voltages the stored counts give the same transitions.
    slim = frame[[c for c in frame.columns if not c.startswith("vpu.")]]
    slim.attrs.update(frame.attrs)
    batch2, _ = history_transitions(env, engine, data, slim, split="history")
    np.testing.assert_allclose(batch2.reward, batch.reward, rtol=FLOAT32_RTOL)
    # As tap commands of at most one position: the move from the previous half-hour's tap.
    moves = history_transitions(make_env(engine, physics=None, tap_step=1), engine, data, frame)[0]
    np.testing.assert_array_equal(
        moves.action.taps[:, 0], np.clip(taps[rows] - taps[rows - 1], -1, 1) + 1
    )
    np.testing.assert_allclose(moves.reward, batch.reward, rtol=0, atol=0)
    switches = history_transitions(make_env(engine, physics=None, cap_commands=True), engine,
                                   data, frame)[0].action.caps  # fmt: skip
    np.testing.assert_array_equal(
        switches, np.where(caps[rows] == caps[rows - 1], 1, 2 * caps[rows])
    )
    # The last half-hour's voltages, where observed: the previous row's solution in the dataset.
    seen = history_transitions(make_env(engine, physics=None, observe_voltages=True), engine,
                               data, frame)[0]  # fmt: skip
    prev = frame.set_index("row").loc[rows[1:] - 1]
    n_mon = int(np.sum(engine.monitored))
    by_hand = np.stack([(prev["v_min"] - 1) / 0.05, (prev["v_max"] - 1) / 0.05,
                        prev["n_violations"] / n_mon], axis=1)  # fmt: skip
    np.testing.assert_allclose(seen.obs[1:, -3:], by_hand, rtol=FLOAT32_RTOL, atol=1e-5)
    np.testing.assert_array_equal(seen.obs[0, -3:], 0.0)
    np.testing.assert_array_equal(seen.obs[:, :-3], batch.obs)
    # Forecasts observed (a learner trained on them): only the p_hat and q_hat blocks change,
    # q_hat to the forecast load kvar at t (its ratio to the actual block cancels the scale).
    fc = history_transitions(env, engine, data, frame, observe="forecast")[0]
    layout = env.layout

    def by_bus(x):
        out = np.zeros((len(rows), layout.n_bus))
        np.add.at(out.T, layout.load_bus, np.asarray(x)[rows].T)
        return out

    hat, actual = by_bus(data.load_kvar_hat), by_bus(data.load_kvar)
    ok = actual > 1.0
    seen, was = np.asarray(fc.obs[:, sl["q_hat"]]), np.asarray(batch.obs[:, sl["q_hat"]])
    np.testing.assert_allclose(seen[ok] / was[ok], hat[ok] / actual[ok], rtol=FLOAT32_ACCUM_RTOL)
    other = np.ones(env.obs_dim, bool)
    other[sl["p_hat"]] = other[sl["q_hat"]] = False
    np.testing.assert_array_equal(fc.obs[:, other], batch.obs[:, other])
    np.testing.assert_array_equal(fc.reward, batch.reward)
    taps_prev, caps_prev = settings_before(frame, engine, len(data.time))
    assert taps_prev[0].tolist() == engine.default_scenario().taps.tolist()
    np.testing.assert_array_equal(taps_prev[1:, 0], taps[:-1])
    np.testing.assert_array_equal(caps_prev[1:], caps[:-1])


def test_baseline_metrics_by_hand(built):
    engine, _, frame = built
    m = baseline_metrics(frame)
    vpu = _cols(frame, "vpu", engine.nodes)[:, engine.monitored].astype(float)
    n_ph = int(engine.monitored.sum())
    assert m["vvr"] == pytest.approx(100 * np.sum((vpu < 0.95) | (vpu > 1.05)) / vpu.size)
    assert vpu.shape[1] == n_ph == 38  # 41 nodes less the source bus's three
    assert m["loss_mw_mean"] == pytest.approx(frame["p_loss_kw"].mean() / 1000)
    assert m["v_min"] == pytest.approx(vpu.min(), abs=FLOAT32_STORED_PU)
    taps = frame[["tap.reg1"]].to_numpy()
    caps = _cols(frame, "cap", ["cap1", "cap2"])
    assert (
        m["switchings"] == np.abs(np.diff(taps, axis=0)).sum() + np.abs(np.diff(caps, axis=0)).sum()
    )
