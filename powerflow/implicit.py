"""Gradients of the power-flow solution by implicit differentiation of its fixed point.

The solve returns ``V*`` with ``V* = Phi(V*, theta)``, ``Phi`` one plain sweep
(:func:`powerflow.kernels.iteration_map`) and ``theta`` the network's numeric leaves, the
injections and the controls. Differentiating the identity gives, for a cotangent ``g`` of
``V*``, the adjoint ``w = g + (dPhi/dV)^T w`` and ``theta_bar = (dPhi/dtheta)^T w``: one linear
solve with the transposed sweep per gradient, whatever the number of iterations (and whether
Anderson mixing was used) in the forward solve. ``Phi`` is only real-linear in complex voltages
(it uses ``conj`` and ``|v|``), so the adjoint system is solved by GMRES on the stacked real
and imaginary parts. Load-model regime switches make ``Phi`` piecewise smooth; the gradient is
that of the regime the solution sits in.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.sparse.linalg import gmres

from powerflow.kernels import iteration_map

__all__ = ["attach_vjp"]


def _to_real(z):
    return jnp.concatenate([jnp.real(z), jnp.imag(z)])


def _to_complex(r, n):
    return r[:n] + 1j * r[n:]


def attach_vjp(core, opts, *, gmres_tol: float = 1e-12, restart: int = 30, maxiter: int = 20):
    """Wrap ``core(net, inj, ctrl, tol, v0) -> (V*, aux, stats)`` with the implicit-function
    VJP of ``V*`` (``aux``, the outputs the kernel computed, gets no cotangent: the solver
    takes their derivative from ``V*``; nor does the start ``v0``, which moves the iterates,
    not the fixed point)."""

    @jax.custom_vjp
    def fixed_point(net, inj, ctrl, tol, v0):
        return core(net, inj, ctrl, tol, v0)

    def fwd(net, inj, ctrl, tol, v0):
        v, aux, stats = core(net, inj, ctrl, tol, v0)
        return (v, aux, stats), (net, inj, ctrl, tol, v0, v)

    def bwd(res, cot):
        net, inj, ctrl, tol, v0, v = res
        g = cot[0]
        n = v.shape[0]
        _, vjp_v = jax.vjp(lambda vv: iteration_map(net, inj, ctrl, vv), v)

        def op(r):
            w = _to_complex(r, n).astype(v.dtype)
            return r - _to_real(vjp_v(w)[0])

        b = _to_real(g.astype(v.dtype))
        r, _info = gmres(
            op,
            b,
            x0=b,
            tol=gmres_tol,
            atol=0.0,
            restart=restart,
            maxiter=maxiter,
            solve_method="batched",
        )
        w = _to_complex(r, n).astype(v.dtype)
        _, vjp_t = jax.vjp(lambda a, b_, c: iteration_map(a, b_, c, v), net, inj, ctrl)
        return (*vjp_t(w), jnp.zeros_like(tol), jax.tree_util.tree_map(jnp.zeros_like, v0))

    fixed_point.defvjp(fwd, bwd)
    return fixed_point
