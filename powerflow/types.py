"""Inputs, outputs and settings of a power-flow solve (one scenario; leading batch axes under
vmap), and the dtypes a network computes in."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "Controls",
    "Injections",
    "PowerFlowResult",
    "SolverOptions",
    "complex_dtype",
    "default_float",
]


def default_float(dtype=None):
    """``dtype``, or float64 when x64 is enabled and float32 otherwise."""
    return (
        jnp.dtype(dtype)
        if dtype is not None
        else jnp.dtype(jax.dtypes.canonicalize_dtype(jnp.float64))
    )


def complex_dtype(dtype):
    """The complex dtype of a float one (complex128 for float64, else complex64)."""
    return jnp.complex128 if jnp.dtype(dtype) == jnp.float64 else jnp.complex64


class Injections(NamedTuple):
    """Power injections of one scenario.

    Attributes:
      load_kw, load_kvar: [L] per load element (kW, kvar consumed), ``network.plan`` order.
      pv_kw, pv_kvar: [G] per PV unit (kW, kvar produced; kvar > 0 injects).
    """

    load_kw: jnp.ndarray
    load_kvar: jnp.ndarray
    pv_kw: jnp.ndarray
    pv_kvar: jnp.ndarray


class Controls(NamedTuple):
    """Volt-VAR controls of one scenario.

    Attributes:
      tap_ratio: [R] turns ratio per regulator group (``1 + (tap - 16) * 0.00625``); a group's
        ratio applies to all its transformers at the group's winding.
      cap_on: [C] per capacitor unit, 1 on, 0 off (fractions interpolate the admittance).
    """

    tap_ratio: jnp.ndarray
    cap_on: jnp.ndarray


class PowerFlowResult(NamedTuple):
    """Solution of one scenario (leading batch axes under vmap / :func:`solve_batch`).

    Attributes:
      voltages: [N] complex node voltages (V, line-to-neutral), ``engine.nodes`` order.
      vpu: [N] magnitudes in per unit of each bus's line-to-neutral base.
      p_loss_kw, q_loss_kvar: total losses of the series power-delivery elements (lines,
        transformers, regulators), shunt capacitors and reactors left out as in OpenDSS's
        ``Circuit.Losses``.
      source_kw, source_kvar: power the source delivers into the circuit.
      converged: ``max |dV|/Vbase <= tol`` was reached.
      iterations: sweeps done.
      residual: last ``max |dV|/Vbase`` (pu).
    """

    voltages: jnp.ndarray
    vpu: jnp.ndarray
    p_loss_kw: jnp.ndarray
    q_loss_kvar: jnp.ndarray
    source_kw: jnp.ndarray
    source_kvar: jnp.ndarray
    converged: jnp.ndarray
    iterations: jnp.ndarray
    residual: jnp.ndarray


class SolverOptions(NamedTuple):
    """Iteration settings (hashable; static under jit). The tolerance is not among them: it is
    an ordinary input, so changing it does not recompile.

    Attributes:
      max_iter: iteration limit.
      memory: Anderson memory (0: plain sweeps).
      method: ``"auto"`` (the dense kernel where the network has one, else the sweep),
        ``"dense"`` or ``"sweep"``.
      chunk: scenarios per kernel call under vmap; larger batches run chunk after chunk
        (``lax.map``), so each chunk's state stays in cache. 0: as many as keep it within
        about 1 MB on the dense kernel (13-node: a few hundred) and 4 MB on the sweep
        (float64: 123-node about 100, 8500-node 4; float32 twice as many).
      plain_first: with ``memory > 0``, first try up to this many plain sweeps (cheaper per
        iteration than mixing) and run the mixed iteration from the start only where they
        have not converged (0: mix from the first iteration); both count towards
        ``max_iter``. Batched, the retry runs once per chunk in which any scenario failed;
        converged scenarios keep their plain result. :func:`powerflow.solve` defaults to
        ``PLAIN_FIRST`` on the dense kernel.
    """

    max_iter: int = 100
    memory: int = 3
    method: str = "auto"
    chunk: int = 0
    plain_first: int = 0
