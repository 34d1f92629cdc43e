"""How low can the violations of a half-hour go? A search over the settings of the case's devices.

For each row of a case series, :func:`floor_counts` solves the JAX power flow (float32, vmapped
over settings) at many settings of the regulator taps, capacitor states and inverter Q fractions
and keeps the fewest violated monitored phases it finds. Summed over a split
(:func:`jaxvvo.metrics.vvr_from_counts`), that is an upper bound on the smallest VVR (Eq. 22) any
policy can reach on that data: the least count at a row is at most the one found, so a setting
found is a certificate, not a proof that nothing does better.

Two searches:

- ``grid``: every setting of :func:`action_grid` (every tap position of every regulator, every
  capacitor combination, inverter Q in {-1, 0, 1} with the first inverter on its own and the others
  together). It grows as ``33^R 2^C 9``: 1188 settings on the 13-bus case, 5.6e9 on the 123-bus
  one.
- ``coordinate``: from a start setting per row, each device in turn (regulators, then capacitors,
  then inverters) tries every value it has with the others held and keeps the best (a tie keeps
  the current value); ``passes`` passes, or fewer where a pass changes nothing. A regulator tries
  its 33 positions with every inverter at Q -1, 0 and 1 together (``joint_q``: a tap and the
  inverters' Q often have to move together, which one-device moves cannot do; on a 13-bus row
  with limits 0.98/1.02 the one-device search stops at 16 violations where the grid has 6), a
  capacitor off/on, an inverter Q in {-1, 0, 1}. Per pass a row costs ``1 + 99 R + 2 C + 3 G``
  solves (``1 + 33 R + 2 C + 3 G`` without ``joint_q``). It is a local search: it may stop above
  the grid's count, and it may also go below it, since its inverters move one by one.

A solve that does not converge counts every monitored phase, as the environment does.
"""

from __future__ import annotations

import itertools
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxvvo.env.environment import surrogate_physics
from jaxvvo.env.spaces import inverter_kvar
from jaxvvo.grid.opendss import Scenario
from jaxvvo.grid.surrogate import powerflow_network
from jaxvvo.metrics import violation_counts

__all__ = ["FLOOR_SEARCHES", "FloorResult", "action_grid", "floor_counts", "grid_size"]

#: The searches :func:`floor_counts` runs (``"auto"`` picks one of the first two).
FLOOR_SEARCHES: tuple[str, ...] = ("grid", "coordinate", "auto")

_Q_LEVELS = (-1.0, 0.0, 1.0)


class FloorResult(NamedTuple):
    """What :func:`floor_counts` found.

    Attributes:
      counts: ``[len(rows)]`` int64, the fewest violated monitored phases found at each row (an
        upper bound on the least any setting reaches there).
      search: the search run, ``"grid"`` or ``"coordinate"``.
      actions: settings solved per row (the mean over rows).
      description: one line saying what was searched, for a report.
      settings: ``[len(rows), R + C + G]`` float32, a setting reaching ``counts`` at each row
        (taps, capacitor states, inverter Q fractions: :func:`action_grid`'s layout).
    """

    counts: np.ndarray
    search: str
    actions: float
    description: str
    settings: np.ndarray


def grid_size(case) -> int:
    """Number of settings in :func:`action_grid` of ``case`` (without building it)."""
    R, C, G = len(case.regulators), len(case.capacitors), len(case.pvs)
    q = 1 if G == 0 else 3 if G == 1 else 9
    return case.taps.positions**R * 2**C * q


def action_grid(case) -> jnp.ndarray:
    """[A, R + C + G] float32, every tap and capacitor setting with inverter Q in {-1, 0, 1} (the
    first inverter on its own, the others together); ``A = grid_size(case)``."""
    R, C, G = len(case.regulators), len(case.capacitors), len(case.pvs)
    levels = _Q_LEVELS
    qs = [(q0, *([q1] * (G - 1))) for q0 in levels for q1 in (levels if G > 1 else (0.0,))]
    grid = [
        (*taps, *caps, *(q if G else ()))
        for taps in itertools.product(range(case.taps.positions), repeat=R)
        for caps in itertools.product((0, 1), repeat=C)
        for q in (qs if G else qs[:1])
    ]
    return jnp.asarray(grid, jnp.float32)


def _counter(engine):
    """``count(load_kw[L], load_kvar[L], pv_kw[G], x[D]) -> int`` violated monitored phases of
    one setting ``x`` (float32, traceable); every monitored phase where the solve fails."""
    case = engine.case
    f32 = jnp.float32
    mon = np.asarray(engine.monitored, bool)
    n_mon = int(mon.sum())
    physics, net = surrogate_physics(engine)
    if jax.config.jax_enable_x64:  # the network follows JAX's default float: make it float32
        net = powerflow_network(engine, dtype=f32)
    kva = jnp.asarray([pv.kva_rated for pv in case.pvs], f32)
    R, C = len(case.regulators), len(case.capacitors)

    def count(load_kw, load_kvar, pv_kw, x):
        s = Scenario(
            load_kw, load_kvar, pv_kw, inverter_kvar(x[R + C :], pv_kw, kva),
            x[:R].astype(jnp.int32), x[R : R + C].astype(jnp.int32),
        )  # fmt: skip
        r = physics(net, s)
        n = violation_counts(r.vpu, mon, v_min=case.v_min, v_max=case.v_max)
        return jnp.where(r.converged, n, n_mon)

    return count


def _row_inputs(data, rows):
    f32 = np.float32
    return (
        np.asarray(data.load_kw, f32)[rows],
        np.asarray(data.load_kvar, f32)[rows],
        np.asarray(data.pv_kw, f32)[rows],
    )


def _start_settings(case, start, n_rows: int) -> np.ndarray:
    """``[n_rows, D]`` float32 from ``start`` = ``(taps, caps)`` or ``(taps, caps, q)``, each
    ``[n_rows, .]`` or one setting ``[.]`` for every row; ``None``: neutral taps, capacitors on,
    Q 0."""
    R, C, G = len(case.regulators), len(case.capacitors), len(case.pvs)
    if start is None:
        start = (np.full(R, case.taps.position(1.0)), np.ones(C), np.zeros(G))
    if len(start) not in (2, 3):
        raise ValueError(f"start must be (taps, caps) or (taps, caps, q), not {len(start)} arrays")
    parts = list(start) if len(start) == 3 else [*start, np.zeros(G)]
    out = []
    for name, part, width in zip(("taps", "caps", "q"), parts, (R, C, G), strict=True):
        a = np.asarray(part, np.float32)
        a = np.broadcast_to(a, (n_rows, width)) if a.ndim == 1 else a
        if a.shape != (n_rows, width):
            raise ValueError(
                f"start {name} of {case.name!r}: shape {a.shape}, expected ({n_rows}, {width}) "
                f"or ({width},)"
            )
        out.append(a)
    x = np.concatenate(out, axis=1)
    taps, caps, q = x[:, :R], x[:, R : R + C], x[:, R + C :]
    if (taps < 0).any() or (taps > case.taps.positions - 1).any() or (taps % 1).any():
        raise ValueError(f"start taps of {case.name!r}: integers in 0..{case.taps.positions - 1}")
    if not np.isin(caps, (0, 1)).all() or (np.abs(q) > 1).any():
        raise ValueError(f"start of {case.name!r}: capacitor states in {{0, 1}}, |q| <= 1")
    return x


def _grid_search(count, inputs, grid, progress):
    solve_many = jax.vmap(count, in_axes=(None, None, None, 0))

    @jax.jit
    def best(lk, lq, pv):
        n = solve_many(lk, lq, pv, grid)
        return n.min(), n.argmin()

    counts, picks = [], []
    n = len(inputs[0])
    for i in range(n):
        c, j = best(*(a[i] for a in inputs))
        counts.append(int(c))
        picks.append(int(j))
        if progress and (i + 1) % 200 == 0:
            print(f"floor grid: {i + 1}/{n} rows", file=sys.stderr, flush=True)
    return np.asarray(counts, np.int64), np.asarray(grid)[np.asarray(picks, np.int64)]


def _coordinate_pass(count, case, joint_q: bool):
    """One pass over every device for one row: ``(lk, lq, pv, x[D]) -> (x, count)``."""
    R, C, G = len(case.regulators), len(case.capacitors), len(case.pvs)
    solve_many = jax.vmap(count, in_axes=(None, None, None, 0))

    def sweep(inputs, carry, devices, values):
        """Each device of ``devices`` in turn tries ``values`` (one table for all of them)."""

        def step(carry, d):
            x, n = carry
            cands = jnp.broadcast_to(x, (values.shape[0], x.shape[0])).at[:, d].set(values[:, 0])
            if values.shape[1] > 1:  # the second column sets every inverter's Q together
                cands = cands.at[:, R + C :].set(values[:, 1:])
            ns = solve_many(*inputs, cands)
            j = jnp.argmin(ns)
            better = ns[j] < n  # a tie keeps the current value
            return (jnp.where(better, cands[j], x), jnp.where(better, ns[j], n)), None

        if len(devices) == 0:
            return carry
        return jax.lax.scan(step, carry, jnp.asarray(devices, jnp.int32))[0]

    f32 = jnp.float32
    taps = jnp.arange(case.taps.positions, dtype=f32)[:, None]
    if joint_q and G:  # every tap position with every inverter at -1, 0 and 1 together
        levels = jnp.asarray(_Q_LEVELS, f32)
        taps = jnp.stack(
            [jnp.repeat(taps[:, 0], len(_Q_LEVELS)), jnp.tile(levels, case.taps.positions)], 1
        )
    caps = jnp.asarray((0.0, 1.0), f32)[:, None]
    qs = jnp.asarray(_Q_LEVELS, f32)[:, None]

    def one_pass(lk, lq, pv, x):
        inputs = (lk, lq, pv)
        carry = (x, count(lk, lq, pv, x))
        carry = sweep(inputs, carry, range(R), taps)
        carry = sweep(inputs, carry, range(R, R + C), caps)
        return sweep(inputs, carry, range(R + C, R + C + G), qs)

    return one_pass


def _coordinate_search(count, case, inputs, x0, passes, batch, joint_q, progress):
    one_pass = jax.jit(jax.vmap(_coordinate_pass(count, case, joint_q)))
    n = len(x0)
    x = np.array(x0, np.float32)
    counts = np.zeros(n, np.int64)
    used = np.zeros(n, np.int64)  # passes run per row until one changed nothing
    for lo in range(0, n, batch):
        idx = np.minimum(np.arange(lo, lo + batch), n - 1)  # the last batch repeats its last row
        args = tuple(a[idx] for a in inputs)
        xb = x[idx]
        done = np.zeros(batch, bool)
        nb = np.zeros(batch, np.int64)
        ran = np.zeros(batch, np.int64)
        for _ in range(passes):
            xn, cn = one_pass(*args, xb)
            xn, cn = np.asarray(xn), np.asarray(cn)
            ran += ~done
            changed = (xn != xb).any(axis=1)
            done |= ~changed
            xb, nb = xn, cn
            if done.all():
                break
        k = min(batch, n - lo)
        x[lo : lo + k], counts[lo : lo + k], used[lo : lo + k] = xb[:k], nb[:k], ran[:k]
        if progress:
            print(f"floor coordinate: {lo + k}/{n} rows", file=sys.stderr, flush=True)
    return counts, x, used


def floor_counts(
    engine,
    data,
    rows,
    *,
    search: str = "auto",
    max_grid: int = 4096,
    passes: int = 3,
    start=None,
    joint_q: bool = True,
    batch: int = 32,
    progress: bool = False,
) -> FloorResult:
    """The fewest violated monitored phases a search over settings finds at each row.

    The counts are an **upper bound** on the floor (the least count any setting reaches at that
    row): ``grid`` tries a finite grid (inverter Q at three levels, the inverters but the first
    together), ``coordinate`` is a local search. Float32, as the agents' environment.

    Args:
      engine: the compiled case (:class:`~jaxvvo.grid.opendss.OpenDSSCase`): devices, limits
        (``case.v_min``, ``case.v_max``), monitored phases.
      data: its case series (``load_kw``, ``load_kvar``, ``pv_kw``: the actual values).
      rows: the series rows to search (ints; e.g. ``range(*split_rows(data, "test"))``).
      search: ``"grid"`` (every setting of :func:`action_grid`), ``"coordinate"`` (coordinate
        search, see the module docstring) or ``"auto"`` (grid where ``grid_size(case) <=
        max_grid``, else coordinate).
      max_grid: the largest grid searched; ``search="grid"`` on a larger one raises.
      passes: the coordinate search's most passes (a row stops after a pass that changes nothing).
      start: the coordinate search's start per row, ``(taps, caps)`` or ``(taps, caps, q)``
        (``[len(rows), R]``, ``[len(rows), C]``, ``[len(rows), G]``, or one setting for every
        row), e.g. the historical controllers' settings; default every regulator at ratio 1.0,
        capacitors on, Q 0.
      joint_q: in the coordinate search, try each regulator's tap positions with every
        inverter at Q -1, 0 and 1 together (``3 x 33`` settings) rather than with the inverters
        held: a tap and the inverters' Q often have to move together (a higher tap with Q
        absorbing, a lower one with Q injecting), which one-device moves cannot do.
      batch: rows vmapped together in the coordinate search (the last batch is padded).
      progress: report progress on stderr.

    Raises:
      ValueError: an unknown ``search``, a grid over ``max_grid``, a bad ``start`` or
        ``passes``.
    """
    if search not in FLOOR_SEARCHES:
        raise ValueError(f"floor search {search!r}: choose one of {', '.join(FLOOR_SEARCHES)}")
    case = engine.case
    size = grid_size(case)
    R, C, G = len(case.regulators), len(case.capacitors), len(case.pvs)
    if search == "auto":
        search = "grid" if size <= max_grid else "coordinate"
    if search == "grid" and size > max_grid:
        raise ValueError(
            f"the action grid of {case.name!r} has {size if size < 10**6 else f'{size:.3g}'} "
            "settings "
            f"({case.taps.positions}^{R} taps x 2^{C} capacitor states x inverter Q), over "
            f"max_grid={max_grid}: use search='coordinate'"
        )
    if passes < 1:
        raise ValueError(f"passes must be >= 1, not {passes}")
    rows = np.asarray(list(rows), np.int64)
    if rows.size == 0:
        raise ValueError("floor_counts needs at least one row")
    x0 = None if search == "grid" else _start_settings(case, start, len(rows))
    inputs = _row_inputs(data, rows)
    count = _counter(engine)
    if search == "grid":
        counts, settings = _grid_search(count, inputs, action_grid(case), progress)
        return FloorResult(
            counts=counts,
            search="grid",
            actions=float(size),
            description=(
                f"grid search over every setting ({size} per half-hour: {case.taps.positions}"
                f"^{R} taps x 2^{C} capacitor states x {size // (case.taps.positions**R * 2**C)}"
                " inverter Q levels in {-1, 0, 1}, the first inverter on its own)"
            ),
            settings=settings,
        )
    counts, settings, used = _coordinate_search(
        count, case, inputs, x0, passes, max(1, min(batch, len(rows))), joint_q, progress
    )
    joint_q = joint_q and G > 0
    per_pass = 1 + case.taps.positions * R * (3 if joint_q else 1) + 2 * C + 3 * G
    origin = "the neutral tap, capacitors on, Q 0" if start is None else "the given settings"
    joint = " x every inverter at Q -1, 0, 1 together" if joint_q else ""
    return FloorResult(
        counts=counts,
        search="coordinate",
        actions=float(used.mean() * per_pass),
        description=(
            f"coordinate search from {origin}: each of {R} regulators ({case.taps.positions} "
            f"taps{joint}), {C} capacitors (off/on) and {G} inverters (Q in {{-1, 0, 1}}) in "
            f"turn, the others held, keeping the fewest violations (a tie keeps the current); "
            f"up to {passes} passes (mean {used.mean():.2f}), {used.mean() * per_pass:.0f} "
            f"settings per half-hour (the full grid: {size:.3g})"
        ),
        settings=settings,
    )
