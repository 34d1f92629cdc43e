"""Radial topology: the feeder as a tree of buses, each branch a two-port, regulators as ideal
transformers.

The tree is rooted at the voltage source's bus. Every other bus ``d`` hangs off its parent
``u`` through one branch (parallel elements merged), described by its admittance blocks
``[[Yuu, Yud], [Ydu, Ydd]]``. Fixed shunts at ``d`` are folded into ``Ydd`` so the sweep never
iterates on them. The branch acts in the sweep as the two-port

* forward  ``V_d = A V_u + B J_d`` with ``A = -Ydd^-1 Ydu``, ``B = -Ydd^-1``,
* backward ``I_u = C J_d + D V_u`` with ``C = -Yud Ydd^-1``, ``D = Yuu - Yud Ydd^-1 Ydu``,

where ``J_d`` is the current bus ``d`` delivers to everything below it and ``I_u`` the current
the branch draws from ``u``. This form exists whenever ``Ydd`` is invertible on the bus's nodes
(delta-wye units, the 1-to-2-node centre-tap transformers), unlike the Kersting form that needs
``Ydu^-1``.

A regulator branch ``Y(t) = Y0 + Y1/t + Y2/t^2`` (tap ``t`` on the winding at ``d``) is split
exactly into a tap-independent branch ``u -> m`` with ``[[Y0uu, Y1ud], [Y1du, Y2dd]]``, an ideal
transformer ``m -> d`` (``V_d = t V_m``, ``I_m = t I_d``) and the shunt ``Y0dd`` at ``d`` (ppm
and magnetising terms, applied as a lagged injection). A tap on the winding at ``u`` mirrors it
(``V_m = V_u / t``). So taps never change a two-port: the sweep only scales by ``t``.

Everything here is host-side numpy, computed once per network.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass

import numpy as np

from powerflow.elements import UnsupportedElementError
from powerflow.extract import FeederArrays

__all__ = ["Bus", "Tree", "build_tree", "compact_ports", "fold", "heights", "two_port"]

_STRUCT_RTOL = 1e-9
#: Largest condition number of an open-delta pair's shared branch on its regulated bus: above
#: it the pair's common phase has no element of its own beside the regulators (a jumper).
_COMMON_COND = 1e6


@dataclass(frozen=True)
class Tree:
    """A radial feeder as a rooted tree (host side); regulators add one virtual bus each.

    Buses ``0..nbus-1`` are the feeder's, ``nbus..`` the regulators' virtual buses.

    Attributes:
      root: the source bus.
      parent: [nb] parent bus (``-1`` at the root).
      slots: [nb, 3] bool, which of nodes 1..3 each bus has.
      y: [nb, 6, 6] complex oriented branch admittance into each bus (parent slots first);
        zeros at the root and for ideal-transformer edges.
      ideal: [nb, 3] int, for an ideal-transformer edge into the bus the regulator group per
        slot (``-1``: none); ``-2`` everywhere for ordinary branches.
      ideal_inverse: [nb] bool, the edge scales by ``1/t`` (tap on the parent side).
      ideal_ref: [nb, 3] int, per slot of an ideal-transformer edge its reference slot: ``-1``
        ground (a line-to-ground unit: ``V_d = t V_m``), another slot ``r`` (a line-to-line
        unit: ``V_d - V_m[r] = t (V_m - V_m[r])``) or itself (the common phase of an
        open-delta pair, which passes through: ``V_d = V_m``).
      lag_y: [nb, 3, 3] complex regulator shunts (ppm, magnetising) at each bus, outside the
        branches (the feeder's fixed shunts are in ``FeederArrays.shunt``).
      root_y: [3, 3] source admittance plus the root's fixed shunts.
      elements: per bus, the element names of its branch (for messages).
      names: per bus, its name.
    """

    root: int
    parent: np.ndarray
    slots: np.ndarray
    y: np.ndarray
    ideal: np.ndarray
    ideal_inverse: np.ndarray
    ideal_ref: np.ndarray
    lag_y: np.ndarray
    root_y: np.ndarray
    elements: tuple
    names: tuple


def _orient(y: np.ndarray, flip: bool) -> np.ndarray:
    if not flip:
        return y
    p = np.r_[3:6, 0:3]
    return y[np.ix_(p, p)]


def _windings(b, tol, element, where):
    """The tapped windings of one unit from its tap term ``b`` (``Y2``, tapped side at 3:6):
    the connected groups of slots it couples, each one slot (line-to-ground) or two
    (line-to-line); a three-phase wye unit has three."""
    blk = b[3:, 3:]
    left = [s for s in range(3) if abs(blk[s, s]) > tol]
    out = []
    while left:
        part = [left.pop(0)]
        for s in list(left):
            if any(abs(blk[s, r]) > tol for r in part):
                part.append(s)
                left.remove(s)
        if len(part) > 2:
            raise UnsupportedElementError(
                f"{element} ({where}): its tapped windings couple {len(part)} phase nodes "
                "(a closed delta?); a controlled regulator is line-to-ground or line-to-line"
            )
        out.append(part)
    return out


def _assignments(units):
    """Candidate ``(groups[3], refs[3])`` for the units ``[(group, slots, element)]``: each
    line-to-line unit taps one of its two slots against the other (its reference, which passes
    through the transformer unscaled); line-to-ground units tap their slot against ground
    (``ref -1``). Assignments where a slot is tapped twice, or is both tapped and a reference,
    are skipped; a pass-through slot carries, as its group, that of a unit referencing it and
    itself as its reference (so ``t V + (1 - t) V = V``)."""
    ll = [k for k, (_, s, _) in enumerate(units) if len(s) == 2]
    for choice in itertools.product((0, 1), repeat=len(ll)):
        pick = dict(zip(ll, choice, strict=True))
        groups, refs = np.full(3, -1, dtype=np.int64), np.full(3, -1, dtype=np.int64)
        tapped, ref_of = set(), {}
        ok = True
        for k, (g, slots, _) in enumerate(units):
            a = slots[pick[k]] if k in pick else slots[0]
            if a in tapped:
                ok = False
                break
            tapped.add(a)
            groups[a] = g
            if k in pick:
                refs[a] = slots[1 - pick[k]]
                ref_of.setdefault(refs[a], g)
        if not ok or tapped & set(ref_of):
            continue
        for c, g in ref_of.items():
            groups[c], refs[c] = g, c
        yield groups, refs


def _tap_matrix(groups, refs, taps):
    """[3, 3] real ``T`` of ``V_d = T V_m``: ``V_d[a] - V_m[r] = t (V_m[a] - V_m[r])`` on a
    tapped slot ``a`` with reference ``r`` (ground: ``V_d[a] = t V_m[a]``), ``V_d[r] = V_m[r]``."""
    t = np.eye(3)
    for a in range(3):
        if groups[a] < 0 or refs[a] == a:
            continue
        t[a, a] = taps[groups[a]]
        if refs[a] >= 0:
            t[a, refs[a]] += 1.0 - taps[groups[a]]
    return t


def _pass_through(groups, refs):
    """[3, 3] ``Q``: a voltage ``V`` mapped to ``sum_c f_c V[c]`` over the pass-through slots
    ``c``, ``f_c`` the indicator of ``c`` and the slots it references. ``Q T^-1 = Q`` for every
    tap, so an admittance ``Q^T Y Q`` passes through the transformer unchanged; zero with no
    line-to-line unit."""
    q = np.zeros((3, 3))
    for c in range(3):
        if groups[c] >= 0 and refs[c] == c:
            q[c, c] = 1.0
            for a in range(3):
                if refs[a] == c and a != c:
                    q[a, c] = 1.0
    return q


def _split_regulator(y0, terms, name, where):
    """Split Y0 + sum(Y1/t + Y2/t^2) into (shared y, side, per-slot groups, per-slot
    references, lagged shunt).

    The branch is a tap-independent two-port ``u -> m`` and an ideal transformer ``m -> d``
    (``V_d = T V_m``, ``I_m = T^T I_d``, :func:`_tap_matrix`), so
    ``Y(t) = [[S_uu, S_ud T^-1], [T^-T S_du, T^-T S_dd T^-1]] + [[0, 0], [0, L]]``; the split is
    checked against the fitted ``Y(t)`` at random taps."""
    scale = max(np.abs(y0).max(), *(max(np.abs(a).max(), np.abs(b).max()) for _, a, b, _ in terms))
    tol = _STRUCT_RTOL * scale
    y1 = sum(a for _, a, _, _ in terms)
    y2 = sum(b for _, _, b, _ in terms)
    uu, ud, du, dd = np.s_[:3, :3], np.s_[:3, 3:], np.s_[3:, :3], np.s_[3:, 3:]
    regs = ", ".join(t[3] for t in terms)
    if np.abs(y1[uu]).max() > tol or np.abs(y1[dd]).max() > tol:
        raise UnsupportedElementError(
            f"{name} ({where}): tap terms of {regs} are not those of a two-winding regulator "
            "with its tap on one winding; leave it out of the case's regulator groups to hold "
            "its tap"
        )
    down = np.abs(y2[dd]).max() > tol
    up = np.abs(y2[uu]).max() > tol
    if down == up or np.abs(y2[ud]).max() > tol:
        raise UnsupportedElementError(
            f"{name} ({where}): tap terms of {regs} are not those of one regulated side; "
            "leave it out of the case's regulator groups to hold its tap"
        )
    # canonical orientation: the tapped side at 3:6
    p = np.r_[0:6] if down else np.r_[3:6, 0:3]
    y0c = y0[np.ix_(p, p)]
    termc = [(g, a[np.ix_(p, p)], b[np.ix_(p, p)], e) for g, a, b, e in terms]
    y1c, y2c = y1[np.ix_(p, p)], y2[np.ix_(p, p)]
    units = [(g, w, e) for g, _, b, e in termc for w in _windings(b, tol, e, where)]
    n_groups = max(g for g, *_ in units) + 1
    rng = np.random.default_rng(0)
    checks = [rng.uniform(0.9, 1.1, n_groups) for _ in range(2)]
    for groups, refs in _assignments(units):
        q = _pass_through(groups, refs)
        lag = y0c[dd] - q.T @ y0c[dd] @ q
        shared = np.zeros((6, 6), dtype=complex)
        shared[uu], shared[ud], shared[du] = y0c[uu], y1c[ud], y1c[du]
        shared[dd] = y2c[dd]
        if q.any():  # what passes through the transformer: a jumper on the common phase
            shared[ud] += y0c[ud]
            shared[du] += y0c[du]
            shared[dd] += y0c[dd] - lag
        if all(_reproduces(shared, lag, groups, refs, y0c, termc, t, tol) for t in checks):
            break
    else:
        others = [e for e in name.split(", ") if e not in {t[3] for t in terms}]
        beside = f" beside {', '.join(others)}" if others else ""
        raise UnsupportedElementError(
            f"{name} ({where}): tap-controlled regulator(s) {regs}{beside} are no ideal "
            "transformer with a fixed branch: an element across a regulated phase (a jumper, "
            "switch or bypass there shorts the regulator) or units tapping one phase twice; "
            "leave these regulators out of the case's regulator groups (their compiled taps "
            "are then held and the branch is solved exactly)"
        )
    on = np.flatnonzero(groups >= 0)
    if q.any() and np.linalg.cond(shared[dd][np.ix_(on, on)]) > _COMMON_COND:
        common = ", ".join(str(c + 1) for c in range(3) if refs[c] == c)
        raise UnsupportedElementError(
            f"{name} ({where}): the line-to-line regulator(s) {regs} leave the common phase "
            f"(node {common}) of their regulated bus held only by ppm_antifloat and what lies "
            "beyond it (no jumper or line beside them on that phase); the solver lags that "
            "part and does not converge. Add the jumper on the common phase, or leave these "
            "regulators out of the case's regulator groups to hold their taps"
        )
    if not down:
        shared = shared[np.ix_(p, p)]
    return shared, down, groups, refs, lag


def _reproduces(shared, lag, groups, refs, y0, terms, taps, tol) -> bool:
    """Whether the split gives the fitted ``Y(t)`` at the group taps ``taps``."""
    fitted = y0 + sum(a / taps[g] + b / taps[g] ** 2 for g, a, b, _ in terms)
    ti = np.linalg.inv(_tap_matrix(groups, refs, taps))
    model = shared.copy()
    model[:3, 3:] = shared[:3, 3:] @ ti
    model[3:, :3] = ti.T @ shared[3:, :3]
    model[3:, 3:] = ti.T @ shared[3:, 3:] @ ti + lag
    return bool(np.abs(model - fitted).max() <= tol)


def build_tree(fa: FeederArrays, label: str = "circuit") -> Tree:
    """Root the feeder at its source, orient branches away from it, split regulators.

    Raises:
      UnsupportedElementError: the network is meshed, a bus is not connected to the source, or
        a regulator branch cannot be split.
    """
    nbus = len(fa.bus_names)
    adj: list[list[tuple[int, int]]] = [[] for _ in range(nbus)]
    for k, (a, b, *_rest) in enumerate(fa.branches):
        adj[a].append((b, k))
        adj[b].append((a, k))
    parent = np.full(nbus, -1, dtype=np.int64)
    seen = np.zeros(nbus, dtype=bool)
    via = np.full(nbus, -1, dtype=np.int64)
    root = fa.source_bus
    seen[root] = True
    queue = deque([root])
    while queue:
        u = queue.popleft()
        for d, k in adj[u]:
            if k == via[u]:
                continue
            if seen[d]:
                names = ", ".join(fa.branches[k][4])
                raise UnsupportedElementError(
                    f"{label}: {names} closes a loop between buses {fa.bus_names[u]!r} and "
                    f"{fa.bus_names[d]!r}; the sweep solver needs a radial feeder"
                )
            parent[d], via[d], seen[d] = u, k, True
            queue.append(d)
    dead = [fa.bus_names[b] for b in range(nbus) if not seen[b] and fa.bus_slots[b].any()]
    if dead:
        raise UnsupportedElementError(
            f"{label}: buses not connected to the source: {', '.join(dead[:5])}"
            + (f" and {len(dead) - 5} more" if len(dead) > 5 else "")
        )

    parents, slots, ys, ideal, inverse, lag = [], [], [], [], [], []
    ideal_ref = []
    elements, names = [], []
    extra = []  # virtual buses
    for d in range(nbus):
        parents.append(parent[d])
        slots.append(fa.bus_slots[d])
        names.append(fa.bus_names[d])
        lag.append(np.zeros((3, 3), complex))
        ideal.append(np.full(3, -2, dtype=np.int64))
        ideal_ref.append(np.full(3, -1, dtype=np.int64))
        inverse.append(False)
        k = via[d]
        if k < 0:
            ys.append(np.zeros((6, 6), complex))
            elements.append(())
            continue
        a, _b, yk, tk, elem = fa.branches[k]
        flip = a != parent[d]
        y = _orient(yk, flip)
        elements.append(elem)
        if not tk:
            ys.append(y)
            continue
        terms = [(t.group, _orient(t.y1, flip), _orient(t.y2, flip), t.element) for t in tk]
        shared, down, groups, refs, lag_y = _split_regulator(
            y,
            terms,
            ", ".join(elem),
            f"between buses {fa.bus_names[parent[d]]!r} and {fa.bus_names[d]!r}",
        )
        m = nbus + len(extra)
        if down and np.any(fa.bus_slots[d] & (groups < 0)):
            raise UnsupportedElementError(
                f"{', '.join(elem)}: bus {fa.bus_names[d]!r} has nodes no regulator feeds"
            )
        if down:  # u -> m shared, m -> d ideal (V_d = t V_m)
            extra.append(
                dict(
                    parent=parent[d],
                    slots=groups >= 0,
                    y=shared,
                    name=f"{fa.bus_names[d]}~reg",
                    elements=elem,
                )
            )
            parents[d] = m
            ys.append(np.zeros((6, 6), complex))
            ideal[d] = groups
            ideal_ref[d] = refs
            lag[d] = lag_y
        else:  # u -> m ideal (V_m = V_u / t), m -> d shared
            extra.append(
                dict(
                    parent=parent[d],
                    slots=groups >= 0,
                    y=None,
                    groups=groups,
                    refs=refs,
                    name=f"{fa.bus_names[d]}~reg",
                    elements=elem,
                    lag=lag_y,
                )
            )
            parents[d] = m
            ys.append(shared)
    for e in extra:
        parents.append(e["parent"])
        slots.append(e["slots"])
        names.append(e["name"])
        elements.append(e["elements"])
        if e["y"] is not None:
            ys.append(e["y"])
            ideal.append(np.full(3, -2, dtype=np.int64))
            ideal_ref.append(np.full(3, -1, dtype=np.int64))
            inverse.append(False)
            lag.append(np.zeros((3, 3), complex))
        else:
            ys.append(np.zeros((6, 6), complex))
            ideal.append(e["groups"])
            ideal_ref.append(e["refs"])
            inverse.append(True)
            lag.append(np.zeros((3, 3), complex))
            # the shunt sits at the parent (tapped side): a lagged injection there
            lag[e["parent"]] = lag[e["parent"]] + e["lag"]
    return Tree(
        root=root,
        parent=np.asarray(parents, dtype=np.int64),
        slots=np.asarray(slots, dtype=bool),
        y=np.asarray(ys),
        ideal=np.asarray(ideal, dtype=np.int64),
        ideal_inverse=np.asarray(inverse, dtype=bool),
        ideal_ref=np.asarray(ideal_ref, dtype=np.int64),
        lag_y=np.asarray(lag),
        root_y=fa.source_y + fa.shunt[root],
        elements=tuple(elements),
        names=tuple(names),
    )


def two_port(y: np.ndarray, slots_d: np.ndarray, name: str = "branch"):
    """``(A, B, C, D)`` [3, 3] each of one oriented branch admittance ``y`` [6, 6].

    ``slots_d`` [3] marks the downstream bus's nodes; absent slots get zero rows/columns.

    Raises:
      UnsupportedElementError: ``Ydd`` is singular on the downstream nodes (a node the branch
        does not determine, e.g. a floating winding with no reference).
    """
    yuu, yud, ydu, ydd = y[:3, :3], y[:3, 3:], y[3:, :3], y[3:, 3:]
    s = np.flatnonzero(slots_d)
    cond = np.linalg.cond(ydd[np.ix_(s, s)]) if s.size else 1.0
    if not np.isfinite(cond) or cond > 1e13:
        raise UnsupportedElementError(
            f"{name}: the branch does not determine every node of its downstream bus "
            f"(condition number of Ydd {cond:.2g})"
        )
    # Ill-conditioned blocks (an ungrounded delta winding held only by ppm_antifloat: cond ~1e8)
    # lose cond * 1e-16 of their accuracy in float64; extended precision keeps the two-port
    # consistent with Kirchhoff's laws there.
    ext = cond > 1e5
    dt = np.clongdouble if ext else complex
    yuu, yud, ydu, ydd = (m.astype(dt) for m in (yuu, yud, ydu, ydd))
    inv = np.zeros((3, 3), dtype=dt)
    if s.size:
        inv[np.ix_(s, s)] = _inverse(ydd[np.ix_(s, s)]) if ext else np.linalg.inv(ydd[np.ix_(s, s)])
    a = -inv @ ydu
    b = -inv
    c = -yud @ inv
    d = yuu + yud @ a
    return tuple(m.astype(complex) for m in (a, b, c, d))


def _inverse(m: np.ndarray) -> np.ndarray:
    """Gauss-Jordan inverse with partial pivoting, in the dtype of ``m`` (numpy's LAPACK has
    no extended-precision complex)."""
    n = m.shape[0]
    aug = np.concatenate([m.copy(), np.eye(n, dtype=m.dtype)], axis=1)
    for k in range(n):
        p = k + int(np.argmax(np.abs(aug[k:, k])))
        aug[[k, p]] = aug[[p, k]]
        aug[k] = aug[k] / aug[k, k]
        for i in range(n):
            if i != k:
                aug[i] = aug[i] - aug[i, k] * aug[k]
    return aug[:, n:]


@dataclass
class Bus:
    index: int
    pu: int
    pd: int
    up_slots: np.ndarray  # parent compact slots touched
    ports: tuple  # (A, B, C, D) compact


def fold(tree: Tree, shunt: np.ndarray):
    """Two-ports with every subtree's Norton admittance folded into its parent (exact).

    Bottom-up, each bus's ``Ydd`` gains its fixed shunts and its children's ``D`` (the
    admittance a child's subtree presents to the bus), so the backward sweep only carries
    current sources and never iterates on the linear network. Buses fed by an ideal
    transformer (regulators) cannot absorb their subtree (it scales with ``t^2``): their
    Norton admittance is returned as a lagged shunt instead, less the part that passes through
    an open-delta pair's common phase (:func:`_pass_through`), which the parent absorbs.

    Returns (ports per bus or None, lag_y [nb, 3, 3], root_y [3, 3]).
    """
    n = tree.parent.size
    h = heights(tree.parent, tree.root)
    own = np.array(shunt, dtype=complex)
    own += tree.lag_y
    extra = np.zeros((n, 3, 3), complex)  # children's D on each bus's slots
    ports: list = [None] * n
    lag = np.zeros((n, 3, 3), complex)
    for b in np.argsort(h, kind="stable"):
        if b == tree.root:
            continue
        if tree.ideal[b][0] != -2:
            lag[b] = own[b] + extra[b]
            q = _pass_through(tree.ideal[b], tree.ideal_ref[b])
            if q.any():
                # the common phase of an open-delta pair passes through the transformer, and
                # so does the subtree's admittance seen through it: fold that part above
                moved = q.T @ lag[b] @ q
                lag[b] -= moved
                extra[tree.parent[b]] += moved
            continue
        y = tree.y[b].copy()
        y[3:, 3:] += own[b] + extra[b]
        name = ", ".join(tree.elements[b]) or tree.names[b]
        a, bb, c, d = two_port(y, tree.slots[b], name=name)
        ports[b] = (a, bb, c, d)
        extra[tree.parent[b]] += d
    root_y = tree.root_y + own[tree.root] - shunt[tree.root] + extra[tree.root]
    return ports, lag, root_y


def compact_ports(tree: Tree, b: int, slots: list, ports) -> Bus:
    p = tree.parent[b]
    a, bb, c, d = ports
    ds = slots[b]
    touched = [s for s in slots[p] if np.abs(tree.y[b][s]).max() > 0]
    if not touched:
        raise UnsupportedElementError(f"bus {tree.names[b]!r}: its branch carries no current")
    us = touched
    return Bus(
        index=b,
        pu=len(us),
        pd=len(ds),
        up_slots=np.asarray([slots[p].index(s) for s in us]),
        ports=(a[np.ix_(ds, us)], bb[np.ix_(ds, ds)], c[np.ix_(us, ds)], d[np.ix_(us, us)]),
    )


def heights(parent: np.ndarray, root: int) -> np.ndarray:
    n = parent.size
    children = [[] for _ in range(n)]
    for b in range(n):
        if parent[b] >= 0:
            children[parent[b]].append(b)
    order, stack = [], [root]
    while stack:
        b = stack.pop()
        order.append(b)
        stack.extend(children[b])
    h = np.zeros(n, dtype=np.int64)
    for b in reversed(order):
        if children[b]:
            h[b] = 1 + max(h[c] for c in children[b])
    return h
