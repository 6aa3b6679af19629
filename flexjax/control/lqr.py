"""Linear-quadratic regulators (python-control conventions) and state feedback.

``lqr``/``dlqr`` return ``(K, S, E)`` as ``control.lqr``/``control.dlqr`` do:
the optimal feedback is ``u = -K x``, ``S`` the Riccati solution, ``E`` the
closed-loop eigenvalues. Everything is JAX: jit-, vmap- and grad-safe through
:func:`flexjax.control.riccati.care` / ``dare`` (``E`` uses ``jnp.linalg.eigvals``,
which JAX provides on CPU; pass ``eigs=False`` where it is unavailable).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from flexjax.control.base import Controller, select
from flexjax.control.riccati import care, dare

__all__ = ["lqr", "dlqr", "output_weights", "state_feedback", "StateFeedbackParams"]


def _cross(A, B, Q, R, N):
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    if B.ndim == 1:
        B = B[:, None]
    Q = jnp.asarray(Q)
    R = jnp.asarray(R)
    if R.ndim == 0:
        R = R * jnp.eye(B.shape[1], dtype=jnp.result_type(R, float))
    if N is None:
        return A, B, Q, R, None
    N = jnp.asarray(N)
    if N.ndim == 1:
        N = N[:, None]
    if N.shape != (A.shape[0], B.shape[1]):
        raise ValueError(f"N: expected shape {(A.shape[0], B.shape[1])}, got {N.shape}")
    return A, B, Q, R, N


def lqr(A, B, Q, R, N=None, *, eigs: bool = True):
    """Continuous-time LQR: minimise ∫ x'Qx + u'Ru + 2x'Nu dt for dx/dt = Ax + Bu.

    Args:
      A: [n, n]. B: [n, m]. Q: [n, n]. R: [m, m] (or scalar). N: [n, m] or None.
      eigs: also return the closed-loop eigenvalues (``jnp.linalg.eigvals``).

    Returns:
      K: [m, n] gain, u = -K x. S: [n, n] Riccati solution. E: [n] complex
      eigenvalues of A - BK (None if ``eigs=False``).
    """
    A, B, Q, R, N = _cross(A, B, Q, R, N)
    if N is None:
        S = care(A, B, Q, R)
        K = jnp.linalg.solve(R, B.T @ S)
    else:
        # u = v - R^-1 N' x removes the cross term.
        RiNt = jnp.linalg.solve(R, N.T)
        S = care(A - B @ RiNt, B, Q - N @ RiNt, R)
        K = jnp.linalg.solve(R, B.T @ S + N.T)
    E = jnp.linalg.eigvals(A - B @ K) if eigs else None
    return K, S, E


def dlqr(A, B, Q, R, N=None, *, eigs: bool = True):
    """Discrete-time LQR: minimise Σ x'Qx + u'Ru + 2x'Nu for x+ = Ax + Bu.

    Args/Returns as :func:`lqr`; ``K = (R + B'SB)^-1 (B'SA + N')``.
    """
    A, B, Q, R, N = _cross(A, B, Q, R, N)
    if N is None:
        S = dare(A, B, Q, R)
        K = jnp.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
    else:
        RiNt = jnp.linalg.solve(R, N.T)
        S = dare(A - B @ RiNt, B, Q - N @ RiNt, R)
        K = jnp.linalg.solve(R + B.T @ S @ B, B.T @ S @ A + N.T)
    E = jnp.linalg.eigvals(A - B @ K) if eigs else None
    return K, S, E


def output_weights(C, G, a) -> jax.Array:
    """State weight for an output cost ∫ y² + a·ẏ² dt (the modal beam, docs/physics.md).

    Args:
      C: [n] or [p, n] output row(s) (tip position). G: [n] or [p, n] rate
      row(s) (tip velocity). a: weight on the rate term (s², >= 0).

    Returns:
      Q = C'C + a G'G, [n, n].
    """
    C = jnp.atleast_2d(jnp.asarray(C))
    G = jnp.atleast_2d(jnp.asarray(G))
    if C.shape[1] != G.shape[1]:
        raise ValueError(f"G: expected {C.shape[1]} columns to match C, got shape {G.shape}")
    if not isinstance(a, jax.core.Tracer):
        from flexjax._util.validate import nonnegative

        nonnegative("a", a)
    return C.T @ C + a * (G.T @ G)


@struct.dataclass
class StateFeedbackParams:
    """Parameters of :func:`state_feedback`.

    Attributes:
      K: [m, n] feedback gain (u = -K (x - x_ref)).
      ref_gain: [n, p] map from the reference to the state set-point,
        x_ref = ref_gain @ ref; None means ``ref`` is x_ref itself (or None = 0).
    """

    K: jax.Array
    ref_gain: Any = None


def state_feedback(x_key: str = "x", x_index: tuple[int, ...] | None = None) -> Controller:
    """Static state feedback ``u = -K (x - x_ref)`` as a :class:`Controller`.

    Args:
      x_key: key of the state vector in the observation dict (None: ``y`` is x).
      x_index: optional entries of ``y[x_key]`` forming x.

    The controller is stateless (cstate = ()); cparams is a
    :class:`StateFeedbackParams`. ``ref``: None (regulate to 0), an array
    (x_ref if ``ref_gain`` is None, else mapped through ``ref_gain``).
    """

    def init(cparams):
        return ()

    def apply(cparams, cstate, y, ref):
        x = select(y, x_key, x_index)
        K = jnp.atleast_2d(cparams.K)
        if ref is None:
            e = x
        else:
            r = jnp.atleast_1d(jnp.asarray(ref))
            x_ref = r if cparams.ref_gain is None else jnp.asarray(cparams.ref_gain) @ r
            e = x - x_ref
        return -K @ e, cstate

    return Controller(init, apply)
