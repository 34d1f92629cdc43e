"""One OpenDSS circuit element as arrays: its primitive admittance and its conductors' nodes.

The readers of :mod:`powerflow.extract` (the power-delivery network, the source) and of
:mod:`powerflow.injections` (loads and generators) see an element through these: ``YPrim``
as a complex matrix, each conductor as a padded node index (node ``k`` of bus ``b`` is
``3 b + k - 1``; ground ``-1``), the Kron reduction of nodes only one element touches
(floating neutrals), and the sum of a primitive matrix into a bus pair's ``[6, 6]`` matrix.
The elements a scenario controls are sampled through OpenDSS at several settings (restored
afterwards): a regulator transformer's ``Y(t) = Y0 + Y1 / t + Y2 / t^2`` in its tap, a switched
capacitor's admittance on and off. Every function reads the *active* element of an
``opendssdirect`` context. A circuit the surrogate cannot represent raises
:class:`UnsupportedElementError` naming the element.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "UnsupportedElementError",
    "capacitor_admittances",
    "conductor_nodes",
    "element_names",
    "eliminate",
    "fit_taps",
    "raw_nodes",
    "scatter",
    "yprim",
]

#: Tap ratios the regulator admittances are sampled at (fit, then check).
_FIT_TAPS = (0.9, 1.0, 1.1)
_CHECK_TAPS = (0.95, 1.0625)
_FIT_RTOL = 1e-9


class UnsupportedElementError(ValueError):
    """A circuit element the surrogate cannot represent; the message names it."""


def yprim(dss) -> np.ndarray:
    """[n, n] complex primitive admittance (S) of the active element, over its conductors."""
    y = np.asarray(dss.CktElement.YPrim(), dtype=float)
    n = round(math.sqrt(y.size // 2))
    return (y[0::2] + 1j * y[1::2]).reshape(n, n)


def raw_nodes(dss) -> list[tuple[str, int]]:
    """(bus, node) of each conductor of the active element."""
    buses = [b.split(".")[0].lower() for b in dss.CktElement.BusNames()]
    order = list(dss.CktElement.NodeOrder())
    ncond = int(dss.CktElement.NumConductors())
    return [(buses[k // ncond], int(node)) for k, node in enumerate(order)]


def conductor_nodes(dss, bus_index: dict[str, int], name: str, internal=None) -> list[int]:
    """Padded node index of each conductor of the active element (ground: -1).

    Nodes above 3 that only this element touches (``internal``: (bus, node) -> k) come back
    as ``-2 - k`` so the caller can eliminate them; any other node above 3 is an error.
    """
    out = []
    for bus, node in raw_nodes(dss):
        if node == 0:
            out.append(-1)
        elif 1 <= node <= 3:
            out.append(3 * bus_index[bus] + node - 1)
        elif internal is not None and (bus, node) in internal:
            out.append(-2 - internal[(bus, node)])
        else:
            raise UnsupportedElementError(
                f"{name}: connects node {node} of bus {bus!r}, which other elements share; the "
                "surrogate supports phase nodes 1-3 and floating neutrals inside one element"
            )
    return out


def eliminate(y: np.ndarray, nodes: list[int]):
    """Kron-reduce the internal (``< -1``) conductors out of a primitive matrix.

    Returns the reduced matrix over the remaining conductors, their node list, and per
    internal node (its code, the remaining conductors' indices, recovery coefficients) with
    ``V_internal = coef @ V_remaining``.
    """
    codes = sorted({n for n in nodes if n < -1})
    if not codes:
        return y, nodes, []
    ext = [i for i, n in enumerate(nodes) if n >= -1]
    merged = {c: [i for i, n in enumerate(nodes) if n == c] for c in codes}
    # conductors on the same internal node are one node: sum their rows and columns
    m = np.zeros((len(codes), y.shape[0]), dtype=complex)
    for k, c in enumerate(codes):
        m[k, merged[c]] = 1.0
    y_ii = m @ y @ m.T
    y_ie = (m @ y)[:, ext]
    y_ei = (y @ m.T)[ext, :]
    y_ee = y[np.ix_(ext, ext)]
    solve = np.linalg.solve(y_ii, y_ie)
    reduced = y_ee - y_ei @ solve
    ext_nodes = [nodes[i] for i in ext]
    recover = [(c, ext_nodes, -solve[k]) for k, c in enumerate(codes)]
    return reduced, ext_nodes, recover


def scatter(y: np.ndarray, nodes: list[int], keep: dict[int, int], size: int) -> np.ndarray:
    """Sum a primitive matrix into a small dense matrix over ``keep``'s nodes (ground dropped)."""
    out = np.zeros((size, size), dtype=complex)
    idx = [keep.get(n, -1) for n in nodes]
    for i, a in enumerate(idx):
        if a < 0:
            continue
        for j, b in enumerate(idx):
            if b >= 0:
                out[a, b] += y[i, j]
    return out


def element_names(dss, first, following) -> list[str]:
    """Names of the elements an OpenDSS iterator visits: ``first()`` and ``following()``
    (e.g. ``Circuit.FirstPDElement`` / ``NextPDElement``) activate them one after another."""
    names = []
    i = first()
    while i > 0:
        names.append(dss.CktElement.Name())
        i = following()
    return names


def _rebuild(dss) -> None:
    """Rebuild the system Y: the YPrim of an edited element refreshes only then."""
    dss.Solution.BuildYMatrix(0, 0)


def fit_taps(dss, name: str, winding: int, element_y) -> tuple[np.ndarray, ...]:
    """Y(t) = Y0 + Y1/t + Y2/t^2 of one transformer, sampled through OpenDSS."""
    tr = dss.Transformers
    tr.Name(name.split(".", 1)[1])
    tr.Wdg(winding)
    original = tr.Tap()
    samples = {}
    try:
        for t in (*_FIT_TAPS, *_CHECK_TAPS):
            tr.Name(name.split(".", 1)[1])
            tr.Wdg(winding)
            tr.Tap(t)
            _rebuild(dss)
            dss.Circuit.SetActiveElement(name)
            samples[t] = element_y()
    finally:
        tr.Name(name.split(".", 1)[1])
        tr.Wdg(winding)
        tr.Tap(original)
        _rebuild(dss)
    u = np.array([1.0 / t for t in _FIT_TAPS])
    vander = np.stack([np.ones(3), u, u * u], axis=1)
    stacked = np.stack([samples[t] for t in _FIT_TAPS])
    coef = np.linalg.solve(vander, stacked.reshape(3, -1)).reshape(stacked.shape)
    scale = max(np.abs(stacked).max(), 1e-300)
    for t in _CHECK_TAPS:
        model = coef[0] + coef[1] / t + coef[2] / t**2
        if np.abs(model - samples[t]).max() > _FIT_RTOL * scale:
            raise UnsupportedElementError(
                f"{name}: its admittance is not of the form Y0 + Y1/t + Y2/t^2 in the tap of "
                f"winding {winding}; cannot make it a tap-controlled regulator"
            )
    return coef[0], coef[1], coef[2]


def capacitor_admittances(dss, name: str, element_y) -> tuple[np.ndarray, np.ndarray]:
    """``(Y on, Y off)`` of one switched capacitor, every step switched together through
    OpenDSS (its states are restored)."""
    cp = dss.Capacitors
    short = name.lower().split(".", 1)[1]
    cp.Name(short)
    states = list(cp.States())
    try:
        cp.States([1] * len(states))
        _rebuild(dss)
        dss.Circuit.SetActiveElement(name)
        y_on = element_y()
        cp.Name(short)
        cp.States([0] * len(states))
        _rebuild(dss)
        dss.Circuit.SetActiveElement(name)
        y_off = element_y()
    finally:
        cp.Name(short)
        cp.States(states)
        _rebuild(dss)
    return y_on, y_off
