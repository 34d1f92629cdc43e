"""The power flow's acceptance runs: 200 random scenarios per feeder (loads x U[0.3, 1.4] each,
taps anywhere, random capacitors, PV in [0, rated] with Q inside its limit) against OpenDSS at
Tolerance=1e-10, float64 and float32. Slow: run with ``-m slow`` (CI runs the fast subsets in
test_powerflow_solver.py)."""

import pytest

from jaxvvo.grid.crosscheck import TOLERANCES, crosscheck

SPECS = [
    "ieee13",
    "ieee123",
    "ieee8500",
    "4Bus-DY-Bal/4Bus-DY-Bal.DSS",
    "4Bus-GrdYD-Bal/4Bus-GrdYD-Bal.DSS",
    "4Bus-YD-Bal/4Bus-YD-Bal.DSS",
    "4Bus-YY-Bal/4Bus-YY-Bal.DSS",
]


#: Ungrounded secondaries whose zero sequence only ppm_antifloat fixes (a 6 MVA delta winding:
#: condition ~3e7). A float32 *sweep* amplifies the rounding of the phase currents into their
#: line-to-ground voltages (2-4 %); the dense kernel these small feeders get combines each
#: row's node terms in float64 when it builds its matrices, so float32 holds 1e-5 pu.
FLOAT32_ILL_CONDITIONED = ["4Bus-GrdYD-Bal/4Bus-GrdYD-Bal.DSS", "4Bus-YD-Bal/4Bus-YD-Bal.DSS"]


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("spec", SPECS)
def test_two_hundred_scenarios(feeders, spec, dtype):
    path = spec if spec.startswith("ieee") else str(feeders / spec)
    s = crosscheck(path, scenarios=200, seed=11, dtype=dtype, progress=False)
    tol_v, tol_loss = TOLERANCES[dtype]
    assert s["missed"] == 0
    assert s["converged_frac"] == 1.0
    assert s["max_dv_pu"] <= tol_v
    assert s["max_loss_rel_err"] <= tol_loss


@pytest.mark.parametrize("spec", FLOAT32_ILL_CONDITIONED)
def test_float32_on_floating_delta_secondaries(feeders, spec):
    """The fast subset of the float32 runs on the ill-conditioned 4Bus cases (a zero sequence
    held only by ppm_antifloat), which the dense kernel's float64-built matrices keep accurate."""
    s = crosscheck(str(feeders / spec), scenarios=30, seed=11, dtype="float32", progress=False)
    tol_v, tol_loss = TOLERANCES["float32"]
    assert s["converged_frac"] == 1.0
    assert s["max_dv_pu"] <= tol_v
    assert s["max_loss_rel_err"] <= tol_loss
