"""Matrix-multiply precision of the physics: exact float32 on every backend.

On NVIDIA GPUs since Ampere (Hopper included), XLA runs a float32
``dot`` at JAX's default precision with TF32 inputs: each operand is rounded to
a 10-bit mantissa (relative error ~5e-4) before the multiply. That is the usual
trade for neural networks; for the segment arm it is fatal. Its stiff segment
springs are integrated near the explicit step's stability limit, and an
inertia or Jacobian product wrong by 5e-4 of a large term injects energy
(the evidence: docs/design.md, "full-precision physics matmuls").

So every plant's ``init`` / ``step`` / ``observe`` is traced under
:func:`exact_matmuls`, which asks for the plant's ``matmul_precision``, a
static field (default ``"highest"``: true float32 on GPUs; no change on the
CPU, where float32 dots are exact already, or in float64, which has no TF32
mode). ``matmul_precision=None`` gives JAX's default back, for diagnostics.
Policy and value networks keep JAX's default.
"""

from __future__ import annotations

import functools
from typing import Callable, TypeVar

import jax

PHYSICS_MATMUL_PRECISION = "highest"  # the plants' default ``matmul_precision``
MATMUL_PRECISIONS = (None, "default", "high", "highest")

F = TypeVar("F", bound=Callable)


def check_matmul_precision(value) -> None:
    """``ValueError`` naming ``matmul_precision`` unless it is one of :data:`MATMUL_PRECISIONS`."""
    if value not in MATMUL_PRECISIONS:
        raise ValueError(f"matmul_precision: must be one of {MATMUL_PRECISIONS}, got {value!r}")


def exact_matmuls(method: F) -> F:
    """Trace a plant method with its float32 matrix products at the plant's ``matmul_precision``.

    The precision is fixed into each ``dot_general`` when the method is traced,
    so it holds inside any outer ``jit``, ``vmap``, ``scan`` or ``grad`` (the
    transposed products of the backward pass inherit it). It is read from the
    plant (``self``), never from module state.
    """

    @functools.wraps(method)
    def wrapped(self, *args, **kwargs):
        with jax.default_matmul_precision(self.matmul_precision):
            return method(self, *args, **kwargs)

    return wrapped  # type: ignore[return-value]
