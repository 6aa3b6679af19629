"""Luenberger observers in discrete time (one update per control period).

The plant dx/dt = Ax + Bu, y = Cx is discretised with a zero-order hold over
the control period dt (``Ad = expm(A dt)``, ``Bd = ∫ expm(A s) ds B``). Observer
poles are given in continuous time (rad/s) and mapped to z = exp(p dt), so a
pole p makes its error component decay as exp(p t) at the sample times.

* Full-order (current estimator): with the prior x̄_k,
  x̂_k = x̄_k + Lc (y_k - C x̄_k),  x̄_{k+1} = Ad x̂_k + Bd u_k,
  where L = Ad Lc places eig(Ad - L C); the estimate uses the newest sample.
* Reduced-order (Luenberger): with T = [C; V] (V spans the complement of C's
  rows), the measured part of Tx is y itself and only w = V x (n - p states) is
  estimated: ŵ_k = ξ_k + L y_k, ξ_{k+1} = F ξ_k + Gy y_k + Gu u_k with
  F = A22 - L A12 (error w - ŵ obeys e_{k+1} = F e_k).

An :class:`Observer` is a triple of pure functions ``init(oparams) -> ostate``,
``estimate(oparams, ostate, y) -> x̂`` and ``update(oparams, ostate, y, u) ->
ostate``; :func:`observer_based` wraps a state-feedback controller with one.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax.control.base import Controller
from flexjax.control.place import place

__all__ = [
    "zoh",
    "default_observer_poles",
    "Observer",
    "FullOrderParams",
    "ReducedOrderParams",
    "design_full_order",
    "design_reduced_order",
    "full_order_observer",
    "reduced_order_observer",
    "observer_based",
]


def zoh(A, B, dt):
    """Zero-order-hold discretisation over dt [s].

    Args: A [n, n], B [n, m], dt > 0. Returns (Ad [n, n], Bd [n, m]).
    """
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    if B.ndim == 1:
        B = B[:, None]
    n, m = B.shape
    M = jnp.zeros((n + m, n + m), jnp.result_type(A, B, float))
    M = M.at[:n, :n].set(A).at[:n, n:].set(B)
    E = jax.scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def default_observer_poles(A, count: int, factor: float = 5.0) -> np.ndarray:
    """Observer poles ``factor`` times faster than the fastest plant mode.

    Places ``count`` poles in a Butterworth pattern on the circle of radius
    factor * max|eig(A)| (at least ``factor`` rad/s): every pole is at least
    ``factor`` times the largest modal frequency, the poles are distinct (so
    any output count can place them) and the pattern is well damped.
    """
    from flexjax._util.validate import integer, positive

    integer("count", count, 1)
    positive("factor", factor)
    w = float(np.max(np.abs(np.linalg.eigvals(np.asarray(A, dtype=float)))))
    rho = factor * max(w, 1.0)
    k = np.arange(1, count // 2 + 1)
    upper = rho * np.exp(1j * (np.pi / 2 + (2 * k - 1) * np.pi / (2 * count)))
    poles = [p for u in upper for p in (u, np.conj(u))]
    if count % 2:
        poles.append(-rho + 0j)
    return np.array(poles)


class Observer(NamedTuple):
    """State observer as three pure functions (see module docstring)."""

    init: Callable[[Any], Any]
    estimate: Callable[[Any, Any, Any], jax.Array]
    update: Callable[[Any, Any, Any, jax.Array], Any]


@struct.dataclass
class FullOrderParams:
    """Full-order observer arrays: Ad [n,n], Bd [n,m], C [p,n], Lc [n,p]
    (current-estimator gain), x0 [n] initial prior; L = Ad Lc is the
    prediction gain whose eig(Ad - L C) are the designed z-poles."""

    Ad: jax.Array
    Bd: jax.Array
    C: jax.Array
    Lc: jax.Array
    x0: jax.Array


@struct.dataclass
class ReducedOrderParams:
    """Reduced-order observer arrays: F [r,r], Gy [r,p], Gu [r,m], L [r,p],
    Tinv [n,n] (x = Tinv [y; w]), T [n,n], x0 [n] initial estimate; r = n - p."""

    F: jax.Array
    Gy: jax.Array
    Gu: jax.Array
    L: jax.Array
    T: jax.Array
    Tinv: jax.Array
    x0: jax.Array


def _check_design(A, B, C, dt):
    from flexjax._util.validate import positive

    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B[:, None]
    C = np.atleast_2d(np.asarray(C, dtype=float))
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
    if B.shape[0] != n:
        raise ValueError(f"B: expected shape ({n}, m), got {B.shape}")
    if C.shape[1] != n:
        raise ValueError(f"C: expected shape (p, {n}), got {C.shape}")
    positive("dt", dt)
    if np.linalg.matrix_rank(C) < C.shape[0]:
        raise ValueError(f"C: rows must be linearly independent, got rank {np.linalg.matrix_rank(C)} < {C.shape[0]}")
    return A, B, C


def design_full_order(A, B, C, dt, poles=None, x0=None, *, factor: float = 5.0) -> FullOrderParams:
    """Design a full-order discrete observer for dx/dt = Ax + Bu, y = Cx.

    Args:
      A [n, n], B [n, m], C [p, n]; dt: control period [s].
      poles: [n] continuous-time observer poles [rad/s] (default
        :func:`default_observer_poles` with ``factor``).
      x0: [n] initial prior estimate (default 0).
    Returns: :class:`FullOrderParams` (design-time, numpy placement).
    """
    A, B, C = _check_design(A, B, C, dt)
    n = A.shape[0]
    if poles is None:
        poles = default_observer_poles(A, n, factor)
    z = np.exp(np.asarray(poles, dtype=complex) * dt)
    Ad, Bd = (np.asarray(M) for M in zoh(A, B, dt))
    L = np.asarray(place(Ad.T, C.T, z)).T
    Lc = np.linalg.solve(Ad, L)  # Ad = expm(A dt) is always invertible
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    return FullOrderParams(*(jnp.asarray(v) for v in (Ad, Bd, C, Lc, x0)))


def design_reduced_order(A, B, C, dt, poles=None, x0=None, *, factor: float = 5.0) -> ReducedOrderParams:
    """Design a reduced-order (Luenberger) discrete observer.

    Args:
      A [n, n], B [n, m], C [p, n] with independent rows (e.g. tip position,
      hub rate and root strain rows of the modal beam); dt: control period [s].
      poles: [n - p] continuous-time poles [rad/s] (default
        :func:`default_observer_poles`). x0: [n] initial estimate (default 0;
        only its unmeasured part is used).
    Returns: :class:`ReducedOrderParams`.
    """
    import scipy.linalg

    A, B, C = _check_design(A, B, C, dt)
    n = A.shape[0]
    p = C.shape[0]
    r = n - p
    if r == 0:
        raise ValueError(f"C: all {n} states are measured; no reduced observer is needed")
    if poles is None:
        poles = default_observer_poles(A, r, factor)
    z = np.exp(np.asarray(poles, dtype=complex) * dt)
    if z.shape != (r,):
        raise ValueError(f"poles: expected {r} poles (n - p), got shape {z.shape}")
    Ad, Bd = (np.asarray(M) for M in zoh(A, B, dt))
    V = scipy.linalg.null_space(C).T  # [r, n]
    T = np.vstack([C, V])
    Tinv = np.linalg.inv(T)
    Ab = T @ Ad @ Tinv
    Bb = T @ Bd
    A11, A12, A21, A22 = Ab[:p, :p], Ab[:p, p:], Ab[p:, :p], Ab[p:, p:]
    B1, B2 = Bb[:p], Bb[p:]
    L = np.asarray(place(A22.T, A12.T, z)).T  # [r, p]
    F = A22 - L @ A12
    Gy = F @ L + A21 - L @ A11
    Gu = B2 - L @ B1
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    return ReducedOrderParams(*(jnp.asarray(v) for v in (F, Gy, Gu, L, T, Tinv, x0)))


def _measure(y, y_keys):
    if y_keys is None:
        return jnp.atleast_1d(jnp.asarray(y))
    return jnp.concatenate([jnp.ravel(jnp.asarray(y[k])) for k in y_keys])


def full_order_observer(y_keys: tuple[str, ...] | None = None) -> Observer:
    """Full-order current-estimator observer.

    Args:
      y_keys: observation keys whose (raveled) values, concatenated in order,
        form the measurement vector y = C x; None: the observation is y itself.
    ostate: the prior x̄_k [n]. oparams: :class:`FullOrderParams`.
    """

    def init(op):
        return jnp.asarray(op.x0)

    def estimate(op, xbar, y):
        ym = _measure(y, y_keys)
        return xbar + op.Lc @ (ym - op.C @ xbar)

    def update(op, xbar, y, u):
        xhat = estimate(op, xbar, y)
        return op.Ad @ xhat + op.Bd @ jnp.atleast_1d(u)

    return Observer(init, estimate, update)


class _ReducedState(NamedTuple):
    xi: jax.Array
    started: jax.Array


def reduced_order_observer(y_keys: tuple[str, ...] | None = None) -> Observer:
    """Reduced-order Luenberger observer (measured part of x taken from y).

    ``y_keys`` as in :func:`full_order_observer`. ostate holds ξ and a flag:
    on the first sample ξ is set so that ŵ_0 equals the unmeasured part of
    ``x0`` (the usual ξ_0 = ŵ_0 - L y_0 needs y_0, unknown at init).
    """

    def _xi(op, st, ym):
        p = ym.shape[0]
        w0 = (op.T @ op.x0)[p:]
        return jnp.where(st.started, st.xi, w0 - op.L @ ym)

    def init(op):
        r = op.F.shape[0]
        return _ReducedState(jnp.zeros((r,), op.F.dtype), jnp.asarray(False))

    def estimate(op, st, y):
        ym = _measure(y, y_keys)
        w = _xi(op, st, ym) + op.L @ ym
        return op.Tinv @ jnp.concatenate([ym, w])

    def update(op, st, y, u):
        ym = _measure(y, y_keys)
        xi = _xi(op, st, ym)
        xi_next = op.F @ xi + op.Gy @ ym + op.Gu @ jnp.atleast_1d(u)
        return _ReducedState(xi_next, jnp.asarray(True))

    return Observer(init, estimate, update)


def observer_based(controller: Controller, observer: Observer, x_key: str = "x") -> Controller:
    """Feed a state-feedback controller with an observer's estimate.

    The estimate x̂ is put into the observation under ``x_key`` (so e.g.
    :func:`flexjax.control.lqr.state_feedback` with that key sees it), the
    controller computes u, and the observer is updated with (y, u).

    cparams = (controller_params, observer_params);
    cstate = (controller_state, observer_state).
    """

    def init(cparams):
        cp, op = cparams
        return controller.init(cp), observer.init(op)

    def apply(cparams, cstate, y, ref):
        cp, op = cparams
        cs, os_ = cstate
        xhat = observer.estimate(op, os_, y)
        y_aug = dict(y) if isinstance(y, dict) else {}
        y_aug[x_key] = xhat
        u, cs = controller.apply(cp, cs, y_aug, ref)
        os_ = observer.update(op, os_, y, u)
        return u, (cs, os_)

    return Controller(init, apply)
