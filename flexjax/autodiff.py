"""Value and gradient of a scalar function, by reverse- or forward-mode AD.

Reverse mode (``jax.value_and_grad``) costs a few forward passes whatever the
number of parameters, but it stores (or recomputes) every step's residuals and
runs a transposed program of its own. Forward mode pushes one tangent per
parameter through the forward pass alongside the primal values: no residuals,
no transpose, memory O(state x n_params), and the tangent arithmetic lands in
the same loops as the primal. For the handful of parameters that tuning and
identification fit (alpha, beta, gains, stiffnesses) over long horizons it is
the cheaper one, above all on a GPU where the reverse pass of a long scan is
bound by kernel launches (PERF_NOTES entry 17).

Forward mode cannot go through a ``jax.custom_vjp`` (e.g. the Riccati solvers
of :mod:`flexjax.control.riccati`); JAX then raises at trace time.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from flexjax import validate

AD_MODES = ("reverse", "forward")


def value_and_grad(f: Callable[..., jax.Array], mode: str = "reverse") -> Callable[..., tuple]:
    """``(x, *args) -> (f(x, *args), df/dx)`` for a scalar ``f`` of a params pytree ``x``.

    Args:
      f: scalar function of a pytree of float arrays ``x`` (and of further
        arguments, not differentiated).
      mode: ``"reverse"`` (``jax.value_and_grad``) or ``"forward"`` (one
        ``jax.jvp`` per parameter, vmapped over the unit basis, so the primal
        is computed once and the tangents side by side).

    Returns:
      A function with the signature of ``jax.value_and_grad(f)``.
    """
    validate.choice("mode", mode, AD_MODES)
    if mode == "reverse":
        return jax.value_and_grad(f)

    def forward_value_and_grad(x, *args):
        flat, unravel = ravel_pytree(x)
        g = lambda u: f(unravel(u), *args)  # noqa: E731

        def directional(v):
            return jax.jvp(g, (flat,), (v,))

        # the primal does not depend on v, so vmap leaves it unbatched: it is computed once
        values, slopes = jax.vmap(directional, out_axes=(None, 0))(jnp.eye(flat.size, dtype=flat.dtype))
        return values, unravel(slopes)

    return forward_value_and_grad
