"""Shared evaluation metrics against numbers computed by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from tolerances import FLOAT64_EXACT, FLOAT64_ULP

from jaxvvo.metrics import (
    format_table,
    loss_stats,
    summarize,
    violation_counts,
    voltage_stats,
    vvr,
    vvr_from_counts,
    write_table,
)

# Two steps, four phases; the last phase is not monitored (e.g. the source bus).
VPU = np.array([[1.00, 0.94, 1.06, 1.00], [0.95, 1.05, 1.051, 0.90]])
MON = np.array([True, True, True, False])


def test_violations_are_strict_and_per_phase():
    # step 0: 0.94 < 0.95 and 1.06 > 1.05; step 1: 0.95 and 1.05 sit on the limits (no
    # violation), 1.051 violates; the unmonitored 0.90 does not count.
    np.testing.assert_array_equal(violation_counts(VPU, MON), [2, 1])
    assert vvr(VPU, MON) == pytest.approx(100 * 3 / 6, abs=FLOAT64_EXACT)
    assert vvr(VPU, MON, v_min=0.9, v_max=1.1) == 0.0


def test_one_counter_for_numpy_and_jax():
    # the same function counts under jit and vmap, with limits as traced scalars too
    count = jax.jit(jax.vmap(violation_counts, in_axes=(0, None)))
    np.testing.assert_array_equal(count(jnp.asarray(VPU), MON), [2, 1])
    limited = jax.jit(lambda v, lo, hi: violation_counts(v, MON, v_min=lo, v_max=hi))
    np.testing.assert_array_equal(limited(jnp.asarray(VPU), 0.9, 1.1), [0, 0])
    assert isinstance(violation_counts(VPU, MON), np.ndarray)
    assert int(violation_counts(VPU[0], MON)) == 2  # one step: a scalar count
    nan = VPU.copy()
    nan[0, 1] = np.nan  # not counted here (vvr raises, the environment decides)
    np.testing.assert_array_equal(violation_counts(nan, MON), [1, 1])
    assert vvr_from_counts([2, 1], 3) == pytest.approx(50.0, abs=FLOAT64_EXACT)


def test_voltage_and_loss_statistics():
    vmin, vmax, vmean = voltage_stats(VPU, MON)
    assert (vmin, vmax) == (0.94, 1.06)
    assert vmean == pytest.approx((1.00 + 0.94 + 1.06 + 0.95 + 1.05 + 1.051) / 6, abs=FLOAT64_ULP)
    mean, std = loss_stats([30.0, 50.0])  # kW
    assert mean == pytest.approx(0.040, abs=FLOAT64_ULP)
    assert std == pytest.approx(0.010, abs=FLOAT64_ULP)
    assert loss_stats([30.0, 50.0], ddof=1)[1] == pytest.approx(0.01 * np.sqrt(2), abs=FLOAT64_ULP)


def test_summarize_and_table(tmp_path):
    row = summarize("algo", [30.0, 50.0], VPU, MON, [0.5, 1.5], gap_pct=0.25)
    assert row.steps == 2 and row.seconds_per_step == pytest.approx(1.0)
    assert row.vvr_pct == pytest.approx(50.0) and row.extra == {"gap_pct": 0.25}
    assert summarize("algo", [30.0, 50.0], VPU, MON, 4.0).seconds_per_step == pytest.approx(2.0)
    text = write_table([row], tmp_path / "m.csv")
    assert text.splitlines()[0].split() == list(row.as_dict())
    back = pd.read_csv(tmp_path / "m.csv")
    assert back.loc[0, "loss_mean_mw"] == pytest.approx(0.04, abs=FLOAT64_ULP)
    assert back.loc[0, "gap_pct"] == pytest.approx(0.25)
    assert "algo" in format_table([row])


def test_bad_input_is_an_error():
    bad = VPU.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="steps \\[1\\]"):
        vvr(bad, MON)
    with pytest.raises(ValueError, match="monitored"):
        vvr(VPU, MON[:3])
    with pytest.raises(ValueError, match="3 losses"):
        summarize("x", [1.0, 2.0, 3.0], VPU, MON, 1.0)
