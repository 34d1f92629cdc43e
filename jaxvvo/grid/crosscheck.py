"""The JAX power flow against OpenDSS on random scenarios (``jaxvvo crosscheck CASE``).

Draws ``N`` scenarios (every load x U[0.3, 1.4] independently, regulator taps anywhere in
range, random capacitor states, PV output in [0, rated] with inverter Q anywhere inside its
limit), solves them with :mod:`powerflow` (one batched call, at the solver's default tolerance
:data:`powerflow.DEFAULT_TOL`) and with OpenDSS (tolerance 1e-10, controls off), and prints
the worst voltage, angle and loss errors. Exit status 1 when an error is above tolerance
(float64: 1e-6 pu and 1e-6 relative loss error; float32: 1e-5 pu and 1e-4) or the surrogate
fails to converge where OpenDSS converged; with ``--json`` the last line is one JSON object.
"""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

import powerflow as pf
from jaxvvo.grid.opendss import OpenDSSCase
from jaxvvo.grid.scenario import Scenario
from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network

__all__ = ["TOLERANCES", "crosscheck", "random_scenarios"]

#: (max |dV| in pu, max relative loss error) accepted per dtype.
TOLERANCES = {"float64": (1e-6, 1e-6), "float32": (1e-5, 1e-4)}


def random_scenarios(engine, n: int, rng: np.random.Generator, *, load_range=(0.3, 1.4)):
    """``n`` random :class:`jaxvvo.grid.opendss.Scenario` of a compiled case.

    Each load's kW and kvar scale by one factor U[load_range]; PV output is U[0, rated] and
    its kvar U[-1, 1] times the inverter limit ``sqrt(kva^2 - p^2)``; taps are uniform over
    the case's positions and capacitor units on or off with probability 1/2.
    """
    case = engine.case
    rated = np.array([pv.kw_rated for pv in case.pvs], dtype=float)
    out = []
    for _ in range(n):
        f = rng.uniform(*load_range, len(engine.loads))
        pv_kw = rng.uniform(0.0, 1.0, len(case.pvs)) * rated
        limit = np.array([pv.q_limit(p) for pv, p in zip(case.pvs, pv_kw, strict=True)])
        out.append(
            Scenario(
                load_kw=engine.load_kw0 * f,
                load_kvar=engine.load_kvar0 * f,
                pv_kw=pv_kw,
                pv_kvar=rng.uniform(-1.0, 1.0, len(case.pvs)) * limit,
                taps=rng.integers(0, case.taps.positions, len(case.regulators)),
                caps=rng.integers(0, 2, len(case.capacitors)),
            )
        )
    return out


def _stack(items):
    return type(items[0])(*(np.stack(col) for col in zip(*items, strict=True)))


def crosscheck(
    spec: str,
    *,
    scenarios: int = 20,
    seed: int = 0,
    dtype: str = "float64",
    progress: bool = True,
) -> dict:
    """Compare the surrogate with OpenDSS on random scenarios; returns the summary dict.

    ``dtype="float64"`` needs ``jax_enable_x64`` (the ``jaxvvo crosscheck`` command sets it).
    """
    if dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError(
            "crosscheck(dtype='float64') needs jax.config.update('jax_enable_x64', True)"
        )
    engine = OpenDSSCase(spec, tolerance=1e-10)
    t0 = time.perf_counter()
    net = powerflow_network(engine, dtype=jnp.float64 if dtype == "float64" else jnp.float32)
    t_build = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    scen = random_scenarios(engine, scenarios, rng)

    refs = []
    for s in tqdm(scen, desc=f"OpenDSS {engine.case.name}", disable=not progress, leave=False):
        refs.append(engine.solve(s))
    f = jnp.float64 if dtype == "float64" else jnp.float32
    inj, ctrl = powerflow_inputs(_stack(scen), engine.case, dtype=f)
    tol = pf.DEFAULT_TOL[jnp.dtype(f).name]
    solve = jax.jit(lambda i, c: pf.solve_batch(net, i, c, tol=tol, max_iter=200))
    t0 = time.perf_counter()
    res = jax.block_until_ready(solve(inj, ctrl))
    t_solve = time.perf_counter() - t0
    volts = np.asarray(res.voltages, dtype=complex)
    base = np.asarray(net.out_base, dtype=float)

    dss_ok = np.array([r.converged for r in refs])
    conv = np.asarray(res.converged)
    dv, dang, dloss, rel = [], [], [], []
    for k, r in enumerate(refs):
        if not dss_ok[k]:
            continue
        dv.append(np.max(np.abs(volts[k] - r.voltages) / base))
        live = np.abs(r.voltages) > 1e-3 * base
        d = np.angle(volts[k][live] / r.voltages[live], deg=True)
        dang.append(np.max(np.abs(d)) if d.size else 0.0)
        dloss.append(abs(float(res.p_loss_kw[k]) - r.p_loss_kw))
        rel.append(dloss[-1] / max(abs(r.p_loss_kw), 1e-12))
    worst = lambda x: float(np.max(x)) if x else math.nan  # noqa: E731
    summary = {
        "case": engine.case.name,
        "feeder": engine.feeder.label,
        "dtype": dtype,
        "scenarios": int(scenarios),
        "seed": int(seed),
        "nodes": len(engine.nodes),
        "max_dv_pu": worst(dv),
        "max_angle_err_deg": worst(dang),
        "max_loss_err_kw": worst(dloss),
        "max_loss_rel_err": worst(rel),
        "converged_frac": float(np.mean(conv)) if conv.size else math.nan,
        "opendss_converged_frac": float(np.mean(dss_ok)) if dss_ok.size else math.nan,
        "missed": int(np.sum(dss_ok & ~conv)),
        "iterations_mean": float(np.mean(res.iterations)),
        "iterations_max": int(np.max(res.iterations)),
        "opendss_iterations_mean": float(np.mean([r.iterations for r in refs])),
        "build_s": t_build,
        "first_solve_s": t_solve,
    }
    tol_v, tol_l = TOLERANCES[dtype]
    summary["tolerance_pu"] = tol_v
    summary["tolerance_loss_rel"] = tol_l
    summary["passed"] = bool(
        summary["max_dv_pu"] <= tol_v
        and summary["max_loss_rel_err"] <= tol_l
        and summary["missed"] == 0
    )
    return summary
