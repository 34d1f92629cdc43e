"""Judging MICP decisions by exact physics, and how far the DistFlow model was from it.

A decision (taps, capacitor states, inverter Q) is applied with a step's *actual* loads and PV
to an exact power flow of the same case; :func:`judge` returns the exact loss and voltages next
to the model's, so that each step reports the model error (loss in percent, voltage in pu over
the model's monitored nodes, each compared with every OpenDSS node it stands for).

A :class:`Judge` is an exact power flow bound to one compiled case, made once by
:func:`make_judge` (the backends by name in :data:`BACKENDS`):

* ``"opendss"``: :meth:`jaxvvo.grid.opendss.OpenDSSCase.solve` (Tolerance 1e-10, controls off).
* ``"surrogate"``: the JAX power flow (:func:`powerflow.solve` on
  :func:`~jaxvvo.grid.surrogate.powerflow_network` of the same engine, float64, tolerance
  1e-10 pu). It agrees with ``"opendss"`` to about 1e-9 pu and 1e-8 in relative loss
  (``tests/test_micp_judge.py``); its network is extracted once per judge, at its first
  verdict (or passed in by the caller), and its solve compiled once per network.

Violations are counted by :func:`jaxvvo.metrics.violation_counts` on the case's monitored
phases.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

import powerflow
from jaxvvo.grid.scenario import Scenario
from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network
from jaxvvo.metrics import violation_counts
from jaxvvo.micp.network import BranchNetwork
from jaxvvo.micp.step import Decision, StepResult

__all__ = [
    "BACKENDS",
    "Exact",
    "Judge",
    "Judgement",
    "exact_squared_voltages",
    "judge",
    "make_judge",
    "opendss_judge",
    "scenario_of",
    "surrogate_judge",
]


class Exact(NamedTuple):
    """An exact power flow: ``vpu`` [N_dss] (OpenDSS node order), ``loss_kw``, ``converged``."""

    vpu: np.ndarray
    loss_kw: float
    converged: bool


class Judge(NamedTuple):
    """An exact power flow bound to one compiled case.

    Attributes:
      backend: its name (a key of :data:`BACKENDS`).
      solve: ``Scenario -> Exact`` for the case.
      monitored: [N_dss] bool, the case's monitored phases (where violations count).
    """

    backend: str
    solve: Callable[[Scenario], Exact]
    monitored: np.ndarray


def opendss_judge(engine) -> Judge:
    """OpenDSS itself: :meth:`~jaxvvo.grid.opendss.OpenDSSCase.solve` of ``engine``."""

    def solve(scenario) -> Exact:
        r = engine.solve(scenario)
        return Exact(vpu=r.vpu, loss_kw=float(r.p_loss_kw), converged=bool(r.converged))

    return Judge("opendss", solve, np.asarray(engine.monitored, dtype=bool))


def surrogate_judge(engine, network: powerflow.Network | None = None) -> Judge:
    """The JAX power flow of ``engine``'s feeder, in float64 whatever the caller's setting.

    Args:
      engine: the compiled case (its scenarios' order of loads, PV units and controls).
      network: its float64 :func:`~jaxvvo.grid.surrogate.powerflow_network` (built under
        ``jax.enable_x64``); when None, extracted from ``engine`` at the first verdict.

    Raises:
      ValueError: ``network`` is not float64.
    """
    if network is not None and np.asarray(network.base).dtype != np.float64:
        raise ValueError(
            "the surrogate judge needs a float64 power-flow network "
            f"(this one is {np.asarray(network.base).dtype}): build it under jax.enable_x64"
        )
    case = engine.case

    # Extracted at the first verdict, not here: the extraction solves the engine's circuit and
    # OpenDSS starts each solve from the last one, so extracting before a run's first OpenDSS
    # solves would move their results (and the extracted source EMF) in the last digits.
    def solve(scenario) -> Exact:
        nonlocal network
        # float64 whatever the caller's setting: the verdict must match OpenDSS to ~1e-9 pu
        with jax.enable_x64(True):
            if network is None:
                network = powerflow_network(engine)
            inj, ctrl = powerflow_inputs(scenario, case)
            res = powerflow.solve(network, inj, ctrl)  # jitted inside: one compiled call
            vpu, loss, ok = np.asarray(res.vpu), float(res.p_loss_kw), bool(res.converged)
        return Exact(vpu=vpu, loss_kw=loss, converged=ok)

    return Judge("surrogate", solve, np.asarray(engine.monitored, dtype=bool))


#: Judges by name, each ``engine -> Judge``; add one factory here to judge with another engine.
BACKENDS: dict[str, Callable[..., Judge]] = {
    "opendss": opendss_judge,
    "surrogate": surrogate_judge,
}


def make_judge(engine, backend: str = "opendss", *, network=None) -> Judge:
    """The judge ``backend`` of ``engine``.

    Args:
      network: for ``"surrogate"``, its power-flow network built once by the caller
        (:func:`surrogate_judge`); None to extract it here.

    Raises:
      ValueError: an unknown backend, or a network for a backend other than ``"surrogate"``.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown judge {backend!r}; known: {sorted(BACKENDS)}")
    if network is None:
        return BACKENDS[backend](engine)
    if backend != "surrogate":
        raise ValueError(f"the {backend!r} judge takes no power-flow network")
    return surrogate_judge(engine, network)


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
    by: Judge,
    net: BranchNetwork,
    result: StepResult,
    load_kw,
    load_kvar,
    pv_kw,
    *,
    v_min: float = 0.95,
    v_max: float = 1.05,
) -> Judgement:
    """Apply ``result.decision`` at the given (actual) injections to the exact power flow of
    ``by`` (:func:`make_judge`); ``violations`` is -1 when it did not converge."""
    scenario = scenario_of(result.decision, load_kw, load_kvar, pv_kw)
    ex = by.solve(scenario)
    vpu = np.asarray(ex.vpu, dtype=float)
    violations = -1
    if ex.converged:
        violations = int(violation_counts(vpu, by.monitored, v_min=v_min, v_max=v_max))
    i, k = _pairs(net)
    dv = np.abs(result.model_v[i] - vpu[k])
    return Judgement(
        backend=by.backend,
        loss_kw=ex.loss_kw,
        vpu=vpu,
        converged=ex.converged,
        violations=violations,
        model_loss_kw=result.model_loss_kw,
        loss_error_pct=100.0 * (result.model_loss_kw - ex.loss_kw) / max(abs(ex.loss_kw), 1e-9),
        v_error_max=float(dv.max()) if dv.size else 0.0,
        v_error_mean=float(dv.mean()) if dv.size else 0.0,
    )
