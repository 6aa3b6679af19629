"""Value and gradient of a scalar function, by reverse- or forward-mode AD.

Reverse mode (``jax.value_and_grad``) costs a few forward passes whatever the
number of parameters, but it stores (or recomputes) every step's residuals and
runs a transposed program of its own. Forward mode pushes one tangent per
parameter through the forward pass alongside the primal values: no residuals,
no transpose, memory O(state x n_params), and the tangent arithmetic lands in
the same loops as the primal. For the handful of parameters that tuning and
identification fit (alpha, beta, gains, stiffnesses) over long horizons it is
the cheaper one, above all on a GPU where the reverse pass of a long scan is
bound by kernel launches (docs/design.md, "forward-mode gradients").

Forward mode cannot go through a ``jax.custom_vjp`` (e.g. the Riccati solvers
of :mod:`flexjax.control.riccati`); JAX then raises at trace time.

``"auto"`` (:func:`resolve_mode`) picks forward mode on a GPU or TPU for up to
:data:`FORWARD_MAX_PARAMS` parameters and reverse mode otherwise: on a GPU the
arm's forward-mode gradient is the faster one well beyond that many
parameters, while a CPU, bound by arithmetic rather than launches, runs reverse
mode faster (docs/design.md, "Forward-mode gradients").
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from flexjax._util import validate

AD_MODES = ("reverse", "forward")
AUTO = "auto"
AD_CHOICES = (AUTO,) + AD_MODES  # what a user may ask for
# auto: forward mode on an accelerator for at most this many parameters, well below the measured
# break-even (docs/design.md, "Forward-mode gradients")
FORWARD_MAX_PARAMS = 32


def resolve_mode(mode: str, x: Any) -> str:
    """The AD mode (:data:`AD_MODES`) that ``mode`` (:data:`AD_CHOICES`) means for params ``x``
    on JAX's default backend: ``"auto"`` is forward on a GPU / TPU for at most
    :data:`FORWARD_MAX_PARAMS` scalars in ``x``, reverse otherwise."""
    validate.choice("mode", mode, AD_CHOICES)
    if mode != AUTO:
        return mode
    n_params = sum(int(jnp.size(leaf)) for leaf in jax.tree_util.tree_leaves(x))
    on_accelerator = jax.default_backend() != "cpu"
    return "forward" if on_accelerator and n_params <= FORWARD_MAX_PARAMS else "reverse"


def value_and_grad(f: Callable[..., jax.Array], mode: str = "reverse") -> Callable[..., tuple]:
    """``(x, *args) -> (f(x, *args), df/dx)`` for a scalar ``f`` of a params pytree ``x``.

    Args:
      f: scalar function of a pytree of float arrays ``x`` (and of further
        arguments, not differentiated).
      mode: an adjoint (:mod:`flexjax.plants.adjoint`: its ``ad_mode``), ``"reverse"``
        (``jax.value_and_grad``), ``"forward"`` (one
        ``jax.jvp`` per parameter, vmapped over the unit basis, so the primal
        is computed once and the tangents side by side) or ``"auto"``
        (:func:`resolve_mode`, decided from ``x`` at the first trace).

    Returns:
      A function with the signature of ``jax.value_and_grad(f)``.
    """
    mode = getattr(mode, "ad_mode", mode)  # an adjoint (flexjax.plants.adjoint) names its mode
    validate.choice("mode", mode, AD_CHOICES)
    if mode == AUTO:
        return lambda x, *args: value_and_grad(f, resolve_mode(AUTO, x))(x, *args)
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
