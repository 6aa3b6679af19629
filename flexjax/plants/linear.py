"""Shared pieces of the linear time-invariant analytic plants.

A continuous model ``xdot = A x + B u`` held at a constant input over one
control period ``dt`` (zero-order hold) has the exact discrete map

    x[k+1] = Ad x[k] + Bd u[k],   [[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)

(Van Loan's block form). ``jax.scipy.linalg.expm`` is differentiable, so the
discrete map, and every rollout built from it, can be differentiated with respect
to the physical parameters that produced ``A`` and ``B``.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from flexjax._util.validate import is_concrete
from flexjax._util.xla_flags import FUSION_ON


@struct.dataclass
class LinearState:
    """State of a linear plant.

    Attributes:
      x: state vector [n] (SI units, radians).
      t: time since ``init`` [s], scalar.
    """

    x: jax.Array
    t: jax.Array


def zoh(A: jax.Array, B: jax.Array, dt: float) -> tuple[jax.Array, jax.Array]:
    """Exact zero-order-hold discretisation.

    Args:
      A: [n, n] continuous state matrix [1/s].
      B: [n, m] continuous input matrix.
      dt: hold period [s].

    Returns:
      (Ad [n, n], Bd [n, m]) with ``x[k+1] = Ad x[k] + Bd u[k]``.
    """
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    n, m = B.shape
    dtype = jnp.result_type(A.dtype, B.dtype, float)
    aug = jnp.zeros((n + m, n + m), dtype)
    aug = aug.at[:n, :n].set(A).at[:n, n:].set(B)
    e = jax.scipy.linalg.expm(aug * dt)
    return e[:n, :n], e[:n, n:]


def run_compiled(fn: Callable, params: Any, *static_args: Any) -> Any:
    """``fn(params, *static_args)`` for concrete ``params``, run now as one compiled program.

    ``fn`` is a ``jax.jit`` whose arguments after ``params`` are all static. A
    compiled executable runs at once even while another jit is tracing, and
    jax's caches make the lower + compile free after the first call (the
    persistent cache serves later processes). ``jax.ensure_compile_time_eval``
    would instead fold the traced function op by op, thousands of times slower
    (docs/design.md, "Analytic plants: fusion on, matrices compiled once").
    XLA's CPU fusion is on, as for every analytic plant
    (:mod:`flexjax._util.xla_flags`).
    """
    return fn.lower(params, *static_args).compile(compiler_options=FUSION_ON)(params)


def fold_if_concrete(fn: Callable, params: Any, *static_args: Any) -> Any:
    """``fn(params, *static_args)``, evaluated now (:func:`run_compiled`) when ``params`` hold no tracers.

    A jit that closes over constant params (an experiment's fixed arm) would
    otherwise stage the params -> matrices computation (modal analysis, matrix
    exponential) into every program that steps the plant, which then compiles
    far slower (docs/design.md, "Analytic plants: fusion on, matrices compiled
    once"). Traced params (tuning, identification,
    ``vmap`` over params) are staged as before.
    """
    if is_concrete(params):
        return run_compiled(fn, params, *static_args)
    return fn(params, *static_args)
