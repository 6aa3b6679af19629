"""Matrix-multiply precision of the physics: exact float32 on every backend.

On NVIDIA GPUs since Ampere (the H100 and H200 included), XLA runs a float32
``dot`` at JAX's default precision with TF32 inputs: each operand is rounded to
a 10-bit mantissa (relative error ~5e-4) before the multiply. That is the usual
trade for neural networks; for the segment arm it is fatal. Its stiff segment
springs are integrated near the explicit step's stability limit, and an
inertia or Jacobian product wrong by 5e-4 of a large term injects energy:
measured on the CPU with :func:`emulated_tf32` (``scripts/tf32_probe.py``: 4
fitted segments per link, batch 16, a servo step to random targets), all 16
envs were NaN from the first 2 ms control step, against 16 of 16 finite with
exact products. The GPU benchmark runs before this module (H100 2026-12-13:
every MJX physics row non-finite; H200 2026-12-17: a NaN gradient) fit that
diagnosis; ``scripts/gpu_session.sh fixed`` checks it on the card.

So every plant's ``init`` / ``step`` / ``observe`` is traced under
:func:`exact_matmuls`, which asks for ``"highest"`` precision (true float32 on
GPUs; no change on the CPU, where float32 dots are exact already, or in
float64, which has no TF32 mode). Policy and value networks keep JAX's default.
"""

from __future__ import annotations

import contextlib
import functools
from typing import Callable, TypeVar

import jax
import jax.numpy as jnp

# read at trace time; None gives JAX's default back (for diagnostics such as scripts/tf32_probe.py)
PHYSICS_MATMUL_PRECISION = "highest"

F = TypeVar("F", bound=Callable)


def exact_matmuls(fn: F) -> F:
    """Trace ``fn`` with float32 matrix products at full precision.

    The precision is fixed into each ``dot_general`` when the function is
    traced, so it holds inside any outer ``jit``, ``vmap``, ``scan`` or ``grad``
    (the transposed products of the backward pass inherit it).
    """

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision(PHYSICS_MATMUL_PRECISION):
            return fn(*args, **kwargs)

    return wrapped  # type: ignore[return-value]


def _round_to_tf32(x: jax.Array) -> jax.Array:
    """Round float32 values to TF32's 10-bit mantissa (round half up on the magnitude)."""
    bits = jax.lax.bitcast_convert_type(x, jnp.uint32)
    bits = (bits + jnp.uint32(0x1000)) & jnp.uint32(0xFFFFE000)
    return jax.lax.bitcast_convert_type(bits, jnp.float32)


@contextlib.contextmanager
def emulated_tf32():
    """Diagnostic: on any backend, round float32 ``dot`` inputs as a GPU's TF32 mode does.

    Inside the context, every ``lax.dot_general`` traced at default precision
    (no ``precision`` given and no ``jax.default_matmul_precision`` set, or
    ``"default"``) gets its float32 operands rounded to 10 mantissa bits first;
    ``"high"`` and ``"highest"`` products are left exact (on Hopper, XLA's
    "high" is bf16x3, within float32 rounding for this purpose). Use it to check
    on a CPU whether a computation survives a GPU's default matmul precision.
    It patches JAX's internal ``jax._src.lax.lax.dot_general``, which every
    ``jnp`` product calls. ``jnp.matmul`` and friends are themselves jitted and
    their traces cached, so the context clears JAX's caches on entry and on
    exit (the next calls retrace and recompile).
    """
    from jax._src.lax import lax as lax_internal

    original = lax_internal.dot_general
    default = lax_internal.Precision.DEFAULT

    def dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None, **kwargs):
        canonical = lax_internal.canonicalize_precision(precision)
        if canonical is None or canonical == (default, default):
            lhs, rhs = jnp.asarray(lhs), jnp.asarray(rhs)
            lhs = _round_to_tf32(lhs) if lhs.dtype == jnp.float32 else lhs
            rhs = _round_to_tf32(rhs) if rhs.dtype == jnp.float32 else rhs
        return original(lhs, rhs, dimension_numbers, precision=precision,
                        preferred_element_type=preferred_element_type, **kwargs)

    jax.clear_caches()
    lax_internal.dot_general = dot_general
    try:
        yield
    finally:
        lax_internal.dot_general = original
        jax.clear_caches()
