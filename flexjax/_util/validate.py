"""Input checks shared by every config and params object.

Each check raises ``ValueError`` naming the field, the offending value and
the allowed range, so that bad input fails before anything is compiled.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def _as_array(name: str, value: Any) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a number or array of numbers, got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return arr


def positive(name: str, value: Any) -> None:
    """Require every element > 0."""
    arr = _as_array(name, value)
    if np.any(arr <= 0):
        raise ValueError(f"{name}: must be > 0, got {value!r} (allowed range (0, inf))")


def nonnegative(name: str, value: Any) -> None:
    """Require every element >= 0."""
    arr = _as_array(name, value)
    if np.any(arr < 0):
        raise ValueError(f"{name}: must be >= 0, got {value!r} (allowed range [0, inf))")


def in_range(name: str, value: Any, lo: float, hi: float, *, lo_open=False, hi_open=False) -> None:
    """Require lo <= value <= hi (or open at either end)."""
    arr = _as_array(name, value)
    bad_lo = np.any(arr <= lo) if lo_open else np.any(arr < lo)
    bad_hi = np.any(arr >= hi) if hi_open else np.any(arr > hi)
    if bad_lo or bad_hi:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"{name}: must be in {lb}{lo}, {hi}{rb}, got {value!r}")


def shape(name: str, value: Any, expected: tuple[int, ...]) -> None:
    """Require an exact array shape."""
    arr = np.asarray(value)
    if arr.shape != tuple(expected):
        raise ValueError(f"{name}: expected shape {tuple(expected)}, got {arr.shape}")


def integer(name: str, value: Any, lo: int, hi: int | float = math.inf) -> None:
    """Require an int in [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {value!r}")
    if value < lo or value > hi:
        raise ValueError(f"{name}: must be an integer in [{lo}, {hi}], got {value!r}")


def boolean(name: str, value: Any) -> None:
    """Require True or False (not 0 / 1 or a string such as "false")."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: must be True or False, got {value!r}")


def choice(name: str, value: Any, allowed: tuple) -> None:
    """Require value in a fixed set."""
    if value not in allowed:
        raise ValueError(f"{name}: must be one of {allowed}, got {value!r}")


def is_concrete(*trees: Any) -> bool:
    """True when no leaf of ``trees`` is a JAX tracer, so its values can be checked now (under
    ``jit`` / ``grad`` the caller validates at the boundary instead)."""
    import jax

    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(trees))


def check_if_concrete(check, name: str, value: Any, *args: Any) -> None:
    """``check(name, value, *args)`` when ``value`` is concrete (:func:`is_concrete`)."""
    if is_concrete(value):
        check(name, value, *args)
