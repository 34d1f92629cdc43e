"""The surrogate's adapters: a compiled OpenDSS case and its scenarios as power-flow arrays.

:func:`powerflow_network` reads a compiled :class:`~jaxvvo.grid.opendss.OpenDSSCase` into a
:class:`powerflow.Network` (OpenDSS parses the feeder; :func:`powerflow.extract` reads its
primitive admittances, :func:`powerflow.from_arrays` builds the network), and
:func:`powerflow_inputs` turns a :class:`~jaxvvo.grid.scenario.Scenario` (tap positions) into the
solver's ``(Injections, Controls)``. The power flow itself knows no case, engine or scenario.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from powerflow import Controls, Injections, Network, default_float, extract, from_arrays

__all__ = ["powerflow_inputs", "powerflow_network"]


def powerflow_network(
    engine, *, dtype=None, width: int = 16, block_min: int = 48, dense_max: int = 64
) -> Network:
    """Extract a :class:`Network` from a compiled :class:`jaxvvo.grid.opendss.OpenDSSCase`.

    The case fixes the input order: loads as ``engine.loads``, PV units as ``engine.pvs``,
    regulator groups and capacitor units as in ``engine.case``. Devices the case does not
    control stay at their compiled settings. The engine is left as found.

    Args:
      engine: the compiled case (its ``.dss`` context is read).
      dtype: float64 or float32 for the numeric leaves and the solve; default float64 when
        ``jax_enable_x64`` is on, else float32 (as ``jnp.asarray`` would truncate it).
      width: bus slots per scan step for narrow tree heights.
      block_min: tree heights with more buses than this become one exact-width block.
      dense_max: build the dense small-feeder kernel (:mod:`powerflow.dense`) when its state
        (load rows plus lagged and regulator nodes) has at most this many entries (0: never).
        Above a few dozen its dense products cost more than the sweep (123-bus: 140 entries,
        1.6x slower than the sweep); below, it needs far fewer operations per iteration.

    Raises:
      UnsupportedElementError: naming an element the surrogate cannot represent.
    """
    case = engine.case
    engine.restore_fixed()  # devices outside the case at their compiled settings
    fa = extract(
        engine.dss,
        loads=engine.loads,
        pvs=engine.pvs,
        regulators=tuple((g.transformers, g.winding) for g in case.regulators),
        capacitor_units=tuple(u.capacitors for u in case.capacitors),
        label=f"case {case.name!r}",
    )
    s0 = engine.default_scenario()
    return from_arrays(
        fa,
        nodes=engine.nodes,
        n_pvs=len(engine.pvs),
        n_groups=len(case.regulators),
        tap_ratio0=np.asarray(case.taps.ratio(np.asarray(s0.taps)), dtype=float),
        cap_on0=np.asarray(s0.caps, dtype=float),
        name=case.name,
        dtype=dtype,
        width=width,
        block_min=block_min,
        dense_max=dense_max,
    )


def powerflow_inputs(scenario, case, dtype=None) -> tuple[Injections, Controls]:
    """Turn a :class:`jaxvvo.grid.opendss.Scenario` (tap positions) into ``(Injections, Controls)``.

    Works on leading batch axes too. ``case`` is the :class:`jaxvvo.grid.cases.VVOCase` (its tap
    range maps positions to ratios).
    """
    dtype = default_float(dtype)
    f = lambda x: jnp.asarray(np.asarray(x, dtype=float), dtype=dtype)  # noqa: E731
    inj = Injections(
        f(scenario.load_kw), f(scenario.load_kvar), f(scenario.pv_kw), f(scenario.pv_kvar)
    )
    ctrl = Controls(f(case.taps.ratio(np.asarray(scenario.taps))), f(scenario.caps))
    return inj, ctrl
