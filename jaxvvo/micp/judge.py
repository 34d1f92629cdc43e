"""Judging MICP decisions by exact physics, and how far the DistFlow model was from it.

A decision (taps, capacitor states, inverter Q) is applied with a step's *actual* loads and PV
to an exact power flow of the same case; :func:`judge` returns the exact loss and voltages next
to the model's, so that each step reports the model error (loss in percent, voltage in pu over
the model's monitored nodes, each compared with every OpenDSS node it stands for).

Exact power flows are plain functions ``(engine, scenario) -> Exact`` in :data:`BACKENDS`:

* ``"opendss"``: :meth:`jaxvvo.grid.opendss.OpenDSSCase.solve` (Tolerance 1e-10, controls off).
* ``"surrogate"``: the JAX power flow (:func:`powerflow.solve` on
  :func:`powerflow_network` of the same engine, float64, tolerance 1e-10 pu). It agrees
  with ``"opendss"`` to about 1e-9 pu and 1e-8 in relative loss (``tests/test_micp_judge.py``);
  its network is extracted once per engine and its solve compiled once per network.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

import powerflow
from jaxvvo.grid.scenario import Scenario
from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network
from jaxvvo.micp.network import BranchNetwork
from jaxvvo.micp.step import Decision, StepResult

__all__ = ["BACKENDS", "Exact", "Judgement", "exact_squared_voltages", "judge", "scenario_of"]


class Exact(NamedTuple):
    """An exact power flow: ``vpu`` [N_dss] (OpenDSS node order), ``loss_kw``, ``converged``."""

    vpu: np.ndarray
    loss_kw: float
    converged: bool


def _opendss(engine, scenario) -> Exact:
    r = engine.solve(scenario)
    return Exact(vpu=r.vpu, loss_kw=float(r.p_loss_kw), converged=bool(r.converged))


# One extracted network per engine, dropped with the engine (an id() key could be reused).
_SURROGATE_NETWORKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _surrogate(engine, scenario) -> Exact:
    # float64 whatever the caller's setting: the verdict must match OpenDSS to ~1e-9 pu
    with jax.enable_x64(True):
        net = _SURROGATE_NETWORKS.get(engine)
        if net is None:
            net = _SURROGATE_NETWORKS[engine] = powerflow_network(engine)
        inj, ctrl = powerflow_inputs(scenario, engine.case)
        res = powerflow.solve(net, inj, ctrl)  # jitted inside: one compiled call
        vpu, loss, ok = np.asarray(res.vpu), float(res.p_loss_kw), bool(res.converged)
    return Exact(vpu=vpu, loss_kw=loss, converged=ok)


#: Exact power flows by name; add one function here to judge with another engine.
BACKENDS: dict[str, Callable] = {"opendss": _opendss, "surrogate": _surrogate}


class Judgement(NamedTuple):
    """A decision under exact physics.

    Attributes:
      backend: the exact power flow's name.
      loss_kw: exact loss; vpu: [N_dss] exact voltages (OpenDSS node order); converged.
      violations: monitored phases outside ``[v_min, v_max]``.
      model_loss_kw: the model's loss; loss_error_pct: ``100 (model - exact) / exact``.
      v_error_max, v_error_mean: ``|v_model - v_exact|`` over the model's monitored nodes (pu).
    """

    backend: str
    loss_kw: float
    vpu: np.ndarray
    converged: bool
    violations: int
    model_loss_kw: float
    loss_error_pct: float
    v_error_max: float
    v_error_mean: float


def scenario_of(decision: Decision, load_kw, load_kvar, pv_kw):
    """The OpenDSS :class:`~jaxvvo.grid.scenario.Scenario` of a decision at given injections."""
    return Scenario(
        load_kw=np.asarray(load_kw, dtype=float),
        load_kvar=np.asarray(load_kvar, dtype=float),
        pv_kw=np.asarray(pv_kw, dtype=float),
        pv_kvar=np.asarray(decision.q_kvar, dtype=float),
        taps=np.asarray(decision.taps, dtype=np.int64),
        caps=np.asarray(decision.caps, dtype=np.int64),
    )


def _pairs(net: BranchNetwork):
    idx = [(i, k) for i in np.flatnonzero(net.monitored) for k in net.node_dss[i]]
    return np.array([i for i, _ in idx], dtype=np.int64), np.array([k for _, k in idx], np.int64)


def exact_squared_voltages(net: BranchNetwork, vpu: np.ndarray) -> np.ndarray:
    """[N, 2] lowest and highest squared exact voltage over the OpenDSS nodes of each model
    node (NaN where a node stands for none)."""
    out = np.full((net.n_nodes, 2), np.nan)
    for i, ks in enumerate(net.node_dss):
        if ks:
            v2 = np.asarray(vpu)[list(ks)] ** 2
            out[i] = v2.min(), v2.max()
    return out


def judge(
    engine,
    net: BranchNetwork,
    result: StepResult,
    load_kw,
    load_kvar,
    pv_kw,
    *,
    backend: str = "opendss",
    v_min: float = 0.95,
    v_max: float = 1.05,
) -> Judgement:
    """Apply ``result.decision`` at the given (actual) injections to an exact power flow."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown judge {backend!r}; known: {sorted(BACKENDS)}")
    scenario = scenario_of(result.decision, load_kw, load_kvar, pv_kw)
    ex = BACKENDS[backend](engine, scenario)
    vpu = np.asarray(ex.vpu, dtype=float)
    mon = np.asarray(engine.monitored, dtype=bool)
    violations = int(((vpu[mon] < v_min) | (vpu[mon] > v_max)).sum()) if ex.converged else -1
    i, k = _pairs(net)
    dv = np.abs(result.model_v[i] - vpu[k])
    return Judgement(
        backend=backend,
        loss_kw=ex.loss_kw,
        vpu=vpu,
        converged=ex.converged,
        violations=violations,
        model_loss_kw=result.model_loss_kw,
        loss_error_pct=100.0 * (result.model_loss_kw - ex.loss_kw) / max(abs(ex.loss_kw), 1e-9),
        v_error_max=float(dv.max()) if dv.size else 0.0,
        v_error_mean=float(dv.mean()) if dv.size else 0.0,
    )
