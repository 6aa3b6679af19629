"""Test utility: emulate a GPU's TF32 matrix products on any backend (see flexjax/_util/precision.py)."""

import contextlib

import jax
import jax.numpy as jnp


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
