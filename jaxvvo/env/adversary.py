"""The physics adversary: the worst injections inside the uncertainty set, decisions held fixed.

The min-max of the paper's Eq. (9) with the adversary on the transition: the taps, capacitor
states and inverter Q fractions of one half-hour are held, and the loads' kW and kvar and the PV
units' kW move inside the half-hour's box (:mod:`jaxvvo.env.uncertainty`); the inverter kvar
follows the Q fraction at the moved PV (:func:`~jaxvvo.env.spaces.inverter_kvar`, Eq. 5).

The attacks maximise a smooth objective, the soft maximum over the monitored phases of the
voltage's excess beyond the limits brought in by ``margin`` (pu)::

    J(x) = tau * logsumexp([v(x) - (v_max - margin), (v_min + margin) - v(x)] / tau)

which has a gradient everywhere, also where every voltage is inside the limits (a hinge would
be flat there); ``J > margin`` exactly where a phase is violated, up to ``tau log(2 N)``.

* :attr:`Adversary.corners`: two extreme scenarios solved vmapped: every load at its upper bound
  (kW and kvar) with every PV unit at its lower one, and the reverse;
* :attr:`Adversary.pgd`: ``K`` steps of projected sign-gradient ascent (Madry et al.),
  ``x <- clip(x + step (hi - lo) sign(dJ/dx), lo, hi)``, through :func:`powerflow.solve`'s
  implicit gradient, each solve warm-started from the last converged iterate's voltages;
* :attr:`Adversary.attack`: the training attack (``"corners"``, or ``"pgd"`` from the better
  corner);
* :attr:`Adversary.strong`: the evaluation attack, fixed and stronger: the actual injections,
  the forecast, the corners, ``K`` pgd steps from the better corner and from ``R`` random starts
  in the box; the worst of all.

A solve that does not converge is data: the point is not a candidate, the ascent goes back
halfway to the last converged iterate, and :attr:`AttackResult.n_failed` counts it. Every
function is unbatched, pure and jittable; ``jax.vmap`` it over half-hours or environments.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxvvo.env.reward import summarize
from jaxvvo.env.spaces import inverter_kvar
from jaxvvo.env.uncertainty import UncertaintySet, flat, set_row, split_flat
from jaxvvo.grid.scenario import Scenario

__all__ = [
    "ADVERSARIES",
    "Adversary",
    "AttackResult",
    "Decision",
    "Point",
    "attack_sweep",
    "make_adversary",
    "worst_case",
]

#: The ``make_env(..., adversary=...)`` names.
ADVERSARIES = ("none", "corners", "pgd")


class Decision(NamedTuple):
    """The decisions an attack holds: ``taps[R]`` int32 positions in force, ``caps[C]`` int32
    states, ``q[G]`` inverter fractions in [-1, 1], ``pv_kva[G]`` inverter ratings (kVA)."""

    taps: jax.Array
    caps: jax.Array
    q: jax.Array
    pv_kva: jax.Array


class Point(NamedTuple):
    """One solved point of the set: ``objective`` (pu; ``-inf`` where the solve failed),
    ``n_violations`` (int32, monitored phases outside the limits; all where it failed),
    ``ok`` (converged, finite), ``voltages`` ([N] complex, the solve's; ``None`` without)."""

    objective: jax.Array
    n_violations: jax.Array
    ok: jax.Array
    voltages: jax.Array | None


class AttackResult(NamedTuple):
    """What an attack found.

    Attributes:
      x: [2 L + G] the converged point of highest objective (the start where none converged).
      objective: its objective (pu), ``-inf`` where no point converged.
      n_violations: int32, the most monitored phases violated at any converged point tried
        (0 where none converged): a lower bound on the set's worst case.
      n_failed: int32 solves that did not converge.
      converged: bool, some point converged.
    """

    x: jax.Array
    objective: jax.Array
    n_violations: jax.Array
    n_failed: jax.Array
    converged: jax.Array


class Adversary(NamedTuple):
    """The attacks of one case, closed over its physics (:func:`make_adversary`).

    ``limits`` below is ``(v_min, v_max)`` (pu), ``v0`` a warm start ([N] complex voltages, or
    ``None``: cold), ``box`` one row of an :class:`~jaxvvo.env.uncertainty.UncertaintySet`.
    """

    scenario: Callable  # (x, decision) -> Scenario
    objective: Callable  # (network, x, decision, limits, v0=None) -> J (differentiable)
    evaluate: Callable  # (network, x, decision, limits, v0=None) -> Point
    corners: Callable  # (network, decision, box, limits, v0=None) -> AttackResult
    pgd: Callable  # (network, decision, box, limits, x0, v0=None, *, steps, step=None)
    attack: Callable  # (network, decision, box, limits, v0=None, *, kind, steps)
    strong: Callable  # (network, decision, box, limits, x_actual, key, *, steps, restarts)


def make_adversary(
    physics,
    monitored,
    *,
    n_loads: int,
    tau: float = 0.005,
    margin: float = 0.0,
    warm: bool = True,
) -> Adversary:
    """The attacks on a physics ``physics(network, scenario[, v0]) -> PhysicsResult``.

    Args:
      physics: differentiable in the scenario's injections (the JAX power flow,
        :func:`~jaxvvo.env.environment.surrogate_physics`).
      monitored: [N] bool, the phases that count.
      n_loads: ``L``, the flat layout's load blocks.
      tau: the soft maximum's temperature (pu).
      margin: the limits brought in by this much in the objective (pu); it shifts ``J`` and
        not its gradient.
      warm: ``physics`` takes a start ``v0`` (the surrogate does).
    """
    mon = np.asarray(monitored, dtype=bool)
    mask = jnp.asarray(np.concatenate([mon, mon]), dtype=float)
    L = int(n_loads)

    def scenario(x, d: Decision) -> Scenario:
        load_kw, load_kvar, pv_kw = split_flat(x, L)
        return Scenario(
            load_kw=load_kw,
            load_kvar=load_kvar,
            pv_kw=pv_kw,
            pv_kvar=inverter_kvar(d.q.astype(x.dtype), pv_kw, d.pv_kva.astype(x.dtype)),
            taps=d.taps,
            caps=d.caps,
        )

    def solve(net, x, d, v0):
        sc = scenario(x, d)
        return physics(net, sc, v0) if warm and v0 is not None else physics(net, sc)

    def soft_excess(vpu, limits):
        v_min, v_max = limits
        e = jnp.concatenate([vpu - (v_max - margin), (v_min + margin) - vpu])
        e = jnp.where(mask > 0, e, 0.0)  # unmonitored phases weigh 0 (b below), never NaN
        return tau * jax.nn.logsumexp(e / tau, b=mask.astype(e.dtype))

    def objective_aux(net, x, d, limits, v0=None):
        r = solve(net, x, d, v0)
        j = soft_excess(r.vpu, limits)
        s = summarize(r.vpu, r.p_loss_kw, r.converged, mon, limits[0], limits[1])
        ok = s.ok & jnp.isfinite(j)
        point = Point(jnp.where(ok, j, -jnp.inf), s.n_violations, ok, r.voltages)
        return j, point

    def objective(net, x, d, limits, v0=None):
        return objective_aux(net, x, d, limits, v0)[0]

    def evaluate(net, x, d, limits, v0=None) -> Point:
        return objective_aux(net, x, d, limits, v0)[1]

    value_grad = jax.value_and_grad(objective_aux, argnums=1, has_aux=True)

    def cold(x):
        # zeros: the solver's start from no load; a fixed carry for the warm starts
        if not warm:
            return None
        return jnp.zeros(mon.shape, jnp.complex128 if x.dtype == jnp.float64 else jnp.complex64)

    def start(x0) -> AttackResult:
        zero = jnp.zeros((), jnp.int32)
        return AttackResult(x0, jnp.asarray(-jnp.inf, x0.dtype), zero, zero, jnp.asarray(False))

    def add(best: AttackResult, x, p: Point) -> AttackResult:
        better = p.ok & (p.objective > best.objective)
        return AttackResult(
            x=jnp.where(better, x, best.x),
            objective=jnp.where(better, p.objective, best.objective),
            n_violations=jnp.maximum(best.n_violations, jnp.where(p.ok, p.n_violations, 0)),
            n_failed=best.n_failed + (~p.ok).astype(jnp.int32),
            converged=best.converged | p.ok,
        )

    def merge(a: AttackResult, b: AttackResult) -> AttackResult:
        better = b.objective > a.objective
        return AttackResult(
            x=jnp.where(better, b.x, a.x),
            objective=jnp.maximum(a.objective, b.objective),
            n_violations=jnp.maximum(a.n_violations, b.n_violations),
            n_failed=a.n_failed + b.n_failed,
            converged=a.converged | b.converged,
        )

    def corner_points(box: UncertaintySet):
        n = 2 * L
        high = jnp.concatenate([box.hi[:n], box.lo[n:]])  # heavy load, little PV: low voltage
        low = jnp.concatenate([box.lo[:n], box.hi[n:]])  # light load, much PV: high voltage
        return jnp.stack([high, low])

    def corners(net, d, box, limits, v0=None) -> AttackResult:
        xs = corner_points(box)
        pts = jax.vmap(lambda x: evaluate(net, x, d, limits, v0))(xs)
        best = start(box.hat)
        for i in range(2):
            best = add(best, xs[i], jax.tree_util.tree_map(lambda a, i=i: a[i], pts))
        return best

    def pgd(net, d, box, limits, x0, v0=None, *, steps: int, step: float | None = None):
        width = box.hi - box.lo
        alpha = (1.25 / max(int(steps), 1)) if step is None else float(step)
        x0 = jnp.clip(x0, box.lo, box.hi)
        v0 = cold(x0) if v0 is None else v0

        def body(carry, _):
            x, x_good, v_good, best = carry
            (_, p), g = value_grad(net, x, d, limits, v_good)
            best = add(best, x, p)
            g = jnp.where(p.ok, jnp.nan_to_num(g), 0.0)
            ascended = jnp.clip(x + alpha * width * jnp.sign(g), box.lo, box.hi)
            x_next = jnp.where(p.ok, ascended, 0.5 * (x_good + x))
            x_good = jnp.where(p.ok, x, x_good)
            if v_good is not None:
                v_good = jnp.where(p.ok, p.voltages, v_good)
            return (x_next, x_good, v_good, best), None

        carry = (x0, x0, v0, start(x0))
        (x, _, v_good, best), _ = jax.lax.scan(body, carry, None, length=int(steps))
        return add(best, x, evaluate(net, x, d, limits, v_good))

    def attack(net, d, box, limits, v0=None, *, kind: str, steps: int = 5) -> AttackResult:
        if kind not in ADVERSARIES[1:]:
            raise ValueError(f"adversary must be one of {ADVERSARIES[1:]}, not {kind!r}")
        c = corners(net, d, box, limits, v0)
        if kind == "corners":
            return c
        x0 = jnp.where(c.converged, c.x, box.hat)
        return merge(c, pgd(net, d, box, limits, x0, v0, steps=steps))

    def strong(net, d, box, limits, x_actual, key, *, steps: int = 20, restarts: int = 4):
        # one vmapped solve of the fixed points and one vmapped ascent of every start, so that
        # the compiled attack holds two copies of the solver, not one per start
        actual = evaluate(net, x_actual, d, limits, cold(x_actual))
        v0 = actual.voltages
        if v0 is not None:
            v0 = jnp.where(actual.ok, v0, jnp.zeros_like(v0))
        fixed = jnp.concatenate([box.hat[None], corner_points(box)])
        pts = jax.vmap(lambda x: evaluate(net, x, d, limits, v0))(fixed)
        best = add(start(box.hat), x_actual, actual)
        for i in range(fixed.shape[0]):
            best = add(best, fixed[i], jax.tree_util.tree_map(lambda a, i=i: a[i], pts))
        u = jax.random.uniform(key, (int(restarts), box.lo.shape[-1]), box.lo.dtype)
        corner = jnp.where(pts.objective[1] >= pts.objective[2], fixed[1], fixed[2])
        starts = jnp.concatenate([corner[None], box.lo[None] + u * (box.hi - box.lo)[None]])
        runs = jax.vmap(lambda x0: pgd(net, d, box, limits, x0, v0, steps=steps))(starts)
        for i in range(starts.shape[0]):
            best = merge(best, jax.tree_util.tree_map(lambda a, i=i: a[i], runs))
        return best

    return Adversary(scenario, objective, evaluate, corners, pgd, attack, strong)


def worst_case(
    adversary: Adversary,
    network,
    decisions: Decision,
    boxes: UncertaintySet,
    x_actual,
    limits,
    key,
    *,
    steps: int = 20,
    restarts: int = 4,
    batch_size: int = 64,
) -> AttackResult:
    """The evaluation attack (:attr:`Adversary.strong`) on every half-hour of a sweep.

    Args:
      decisions: [T, ...] the settings in force and Q fractions of every step (held).
      boxes: [T, 2 L + G] every step's box (the rows of the steps, not of the series).
      x_actual: [T, 2 L + G] the actual injections of every step.
      key: one PRNG key (split per step, for the random restarts).
      batch_size: half-hours vmapped at once (:func:`jax.lax.map`).

    Returns:
      :class:`AttackResult` of ``[T]`` (``[T, 2 L + G]`` points); its ``n_violations`` count
      the actual injections too, so they are never below the actual step's.
    """
    keys = jax.random.split(key, x_actual.shape[0])

    def one(args):
        d, box, x, k = args
        return adversary.strong(network, d, box, limits, x, k, steps=steps, restarts=restarts)

    return jax.lax.map(one, (decisions, boxes, x_actual, keys), batch_size=batch_size)


def attack_sweep(env, params, uset: UncertaintySet, record, key, *, steps=20, restarts=4,
                 batch_size: int = 64, every: int = 1) -> AttackResult:  # fmt: skip
    """:func:`worst_case` on one seed's evaluation sweep (``jaxvvo evaluate --adversary``).

    Args:
      env, params: the sweep's environment (its physics, action spec, monitored phases) and
        parameters (series, costs, ratings, network).
      uset: the uncertainty set in the rows of ``params.series``.
      record: the sweep's record (:func:`jaxvvo.cli.evaluate.sweep_record`: ``taps``, ``caps``,
        ``q`` and ``info/t`` of every step, ``[T, ...]``; its taps and capacitor states are
        the settings put in force, also where the actions are commands, as
        :func:`agents.rollout` records them).
      every: attack every that many-th step only (steps ``0, every, 2 every, ...``: an evenly
        spread subset; the settings in force are still those the whole sweep put in force).

    Returns:
      host :class:`AttackResult` of ``[ceil(T / every)]``.
    """
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    s = params.series
    t = jnp.asarray(record["info/t"], jnp.int32)
    taps = jnp.asarray(record["taps"], jnp.int32)
    caps = jnp.asarray(record["caps"], jnp.int32)
    q = jnp.clip(jnp.asarray(record["q"], s.pv_kw.dtype), -1.0, 1.0)
    t, taps, caps, q = t[::every], taps[::every], caps[::every], q[::every]
    kva = jnp.broadcast_to(params.pv_kva, q.shape)
    adv = make_adversary(env.physics, env.monitored, n_loads=s.load_kw.shape[1])
    limits = (params.costs.v_min, params.costs.v_max)

    @jax.jit
    def run(t, taps, caps, q, kva, key):
        x = flat(s.load_kw[t], s.load_kvar[t], s.pv_kw[t])
        d = Decision(taps, caps, q, kva)
        return worst_case(
            adv, params.network, d, set_row(uset, t), x, limits, key,
            steps=steps, restarts=restarts, batch_size=batch_size,
        )  # fmt: skip

    return jax.device_get(run(t, taps, caps, q, kva, key))
