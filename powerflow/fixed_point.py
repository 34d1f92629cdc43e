"""The fixed-point loop of every kernel: Anderson-mixed iteration with per-scenario convergence,
optionally after plain sweeps.

A kernel supplies one iteration, ``step(x, aux) -> (g, err, aux)``: the image ``g = G(x)`` of
the batch-last state ``x`` [K, B], the per-scenario change ``err`` [B] (OpenDSS's
``max |dV| / Vbase``) and whatever it carries beside the state (``aux``: the sweep kernel's
node voltages and source current; nothing for the dense one). :func:`iterate` runs it to
convergence; :func:`with_plain_first` tries cheaper plain iterations first where
``SolverOptions.plain_first`` asks for them. A converged scenario keeps its input, so later
iterations of the batch give it the same image again and mixing of its vanishing residuals
cannot upset it; the loop ends when every scenario has converged or at ``max_iter``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from powerflow.anderson import anderson_init, anderson_step
from powerflow.types import SolverOptions

__all__ = ["FixedPoint", "iterate", "with_plain_first"]


class FixedPoint(NamedTuple):
    """What a fixed-point iteration ends with (batch-last).

    Attributes:
      state: [K, B] the last iterate of each scenario (a converged one: the input of its
        converging step).
      aux: what the step carried beside it, from the last step.
      iterations: [B] int, iterations each scenario took (until it converged).
      converged: [B] bool.
      residual: [B] its last ``err``.
    """

    state: Any
    aux: Any
    iterations: jnp.ndarray
    converged: jnp.ndarray
    residual: jnp.ndarray


def iterate(
    step: Callable, x0, weight, tol, opts: SolverOptions, *, aux0=(), it0: int = 0
) -> FixedPoint:
    """The fixed point ``x = step(x, aux)[0]`` with Anderson mixing (memory ``opts.memory``,
    0: plain iteration), per scenario.

    Args:
      step: one iteration, ``(x [K, B], aux) -> (g [K, B], err [B], aux)``.
      x0: [K, B] the first iterate; ``aux0`` what the step carries with it.
      weight: [K, 1] real weights of the mixing's least squares (1 / Vbase).
      tol: scalar or [B]; a scenario has converged at ``err <= tol``.
      it0: iterations already done (they count towards ``max_iter`` and the reported
        iterations).
    """
    b = x0.shape[-1]
    state = (
        jnp.asarray(it0, jnp.int32),
        x0,
        aux0,
        anderson_init(x0, opts.memory),
        jnp.zeros((b,), bool),
        jnp.full((b,), it0, jnp.int32),
        jnp.full((b,), jnp.inf, weight.dtype),
    )

    def cond(s):
        it, _x, _aux, _a, conv, _n, _r = s
        return (it < opts.max_iter) & ~jnp.all(conv)

    def body(s):
        it, x, aux, mixing, conv, iters, res = s
        g, err, aux = step(x, aux)
        x_next, mixing = anderson_step(mixing, x, g, weight, opts.memory)
        done = conv | (err <= tol)
        x_next = jnp.where(done[None, :], g, x_next)
        x_next = jnp.where(conv[None, :], x, x_next)
        iters = jnp.where(conv, iters, it + 1)
        res = jnp.where(conv, res, err)
        return it + 1, x_next, aux, mixing, done, iters, res

    _it, x, aux, _a, conv, iters, res = jax.lax.while_loop(cond, body, state)
    return FixedPoint(state=x, aux=aux, iterations=iters, converged=conv, residual=res)


def _plain_then_mixed(run: Callable[[SolverOptions], FixedPoint], opts: SolverOptions):
    """``opts.plain_first`` plain iterations of ``run``; the mixed iteration (from scratch,
    with the iterations left of ``max_iter``) only if some scenario has not converged. The
    predicate is over the whole batch, so under the batch-last kernels this is a real branch,
    not a select; the results should be small (the branch copies them)."""
    n_plain = min(opts.plain_first, opts.max_iter)
    plain = opts._replace(memory=0, max_iter=n_plain, plain_first=0)
    mixed = opts._replace(plain_first=0, max_iter=opts.max_iter - n_plain)
    first = run(plain)
    if mixed.max_iter <= 0:
        return first

    def retry(_):
        second = run(mixed)
        keep = first.converged  # converged scenarios keep their plain result
        pick = lambda a, c: jnp.where(keep, a, c)  # noqa: E731
        return FixedPoint(
            state=jax.tree_util.tree_map(pick, first.state, second.state),
            aux=jax.tree_util.tree_map(pick, first.aux, second.aux),
            iterations=jnp.where(keep, first.iterations, second.iterations + n_plain),
            converged=keep | second.converged,
            residual=jnp.where(keep, first.residual, second.residual),
        )

    return jax.lax.cond(jnp.all(first.converged), lambda _: first, retry, None)


def with_plain_first(run: Callable[[SolverOptions], FixedPoint], opts: SolverOptions):
    """``run(opts)``, a kernel's iteration under the given options, or, where
    ``opts.plain_first`` asks for plain sweeps first (and mixing is on), those first and the
    mixed iteration only for a batch in which some scenario has not converged (see
    :class:`SolverOptions`). ``run`` returns a :class:`FixedPoint`."""
    if opts.plain_first and opts.memory:
        return _plain_then_mixed(run, opts)
    return run(opts)
