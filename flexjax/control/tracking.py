"""Finite-horizon LQ tracking (the modal beam, docs/physics.md).

For dx/dt = Ax + Bu, output y = Cx and reference r(t), minimise

    J = ∫_0^tf (Cx - r)' Qy (Cx - r) + u'Ru dt + x(tf)' F x(tf) (+ linear term)

with Qy = q·I (or a matrix). The optimal control is u = -R^-1 B'(K(t) x + s(t)),
where, integrated backwards from tf,

    -dK/dt = A'K + KA - K B R^-1 B' K + C'QyC,            K(tf) = F
    -ds/dt = (A - B R^-1 B' K)' s - C'Qy r(t),             s(tf) = s_f

Both run backwards on the user's time grid with classical RK4 (``substeps``
RK4 steps per grid interval) inside ``lax.scan``.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax._util.validate import is_concrete
from flexjax.control.base import Controller, select

__all__ = ["lq_tracking", "TrackingSolution", "tracking_controller", "reference_r1"]


def reference_r1(t):
    """Modal-beam tip reference path r1(t) [m] for t [s] (scalar or array).

    r1 = 0.8 t² (t < 0.5); 0.4 - 0.8 (1 - t)² (0.5 <= t < 1); 0.4 (t >= 1).
    (For t < 0 the quadratic branch is used as written.)
    """
    t = jnp.asarray(t)
    return jnp.where(t < 0.5, 0.8 * t**2, jnp.where(t < 1.0, 0.4 - 0.8 * (1.0 - t) ** 2, 0.4))


@struct.dataclass
class TrackingSolution:
    """Time-varying LQ tracking solution on a grid of T times.

    Attributes:
      ts: [T] grid times (s).
      K: [T, n, n] Riccati solution K(t).
      s: [T, n] feed-forward vector s(t).
      gain: [T, m, n] feedback gain R^-1 B' K(t).
      ff: [T, m] feed-forward input R^-1 B' s(t); u = -(gain x + ff).
    """

    ts: jax.Array
    K: jax.Array
    s: jax.Array
    gain: jax.Array
    ff: jax.Array


def lq_tracking(
    A,
    B,
    C,
    R,
    q,
    ts,
    r: Callable[[jax.Array], jax.Array],
    F=None,
    s_f=None,
    *,
    substeps: int = 1,
) -> TrackingSolution:
    """Solve the finite-horizon LQ tracking problem backwards on a grid.

    Args:
      A: [n, n]. B: [n, m]. C: [p, n] (or [n] for one output).
      R: [m, m] (or scalar) input weight, positive definite.
      q: output weight, scalar (Qy = q I) or [p, p].
      ts: [T] increasing grid times (s); tf = ts[-1].
      r: reference, JAX-traceable ``r(t) -> [p]`` (or scalar for p = 1).
      F: [n, n] terminal weight K(tf) (default 0).
      s_f: [n] terminal s(tf) (default 0).
      substeps: RK4 steps per grid interval (static int >= 1); RK4 needs
        |h| well below the inverse of the fastest rate of the flow: the
        Hamiltonian eigenvalues and, just before tf, about |F B R^-1 B'|.

    Returns:
      :class:`TrackingSolution` on the grid ``ts``.
    """
    from flexjax._util.validate import integer, positive

    integer("substeps", substeps, 1)
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    if B.ndim == 1:
        B = B[:, None]
    C = jnp.atleast_2d(jnp.asarray(C))
    n, m = B.shape
    p = C.shape[0]
    R = jnp.asarray(R)
    if R.ndim == 0:
        R = R * jnp.eye(m, dtype=jnp.result_type(R, float))
    q = jnp.asarray(q)
    Qy = q * jnp.eye(p, dtype=jnp.result_type(q, float)) if q.ndim == 0 else q
    ts = jnp.asarray(ts)
    dtype = jnp.result_type(A, B, C, R, Qy, ts, float)
    for name, M, shp in (("A", A, (n, n)), ("C", C, (p, n)), ("R", R, (m, m)), ("q", Qy, (p, p))):
        if M.shape != shp:
            raise ValueError(f"{name}: expected shape {shp}, got {M.shape}")
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ValueError(f"ts: expected a 1-D grid of >= 2 times, got shape {ts.shape}")
    F = jnp.zeros((n, n), dtype) if F is None else jnp.asarray(F, dtype)
    s_f = jnp.zeros((n,), dtype) if s_f is None else jnp.asarray(s_f, dtype)
    if F.shape != (n, n):
        raise ValueError(f"F: expected shape {(n, n)}, got {F.shape}")
    if s_f.shape != (n,):
        raise ValueError(f"s_f: expected shape {(n,)}, got {s_f.shape}")
    if is_concrete(R, ts):
        Rn = np.asarray(R, dtype=float)
        positive("R eigenvalues", np.linalg.eigvalsh(0.5 * (Rn + Rn.T)))
        if np.any(np.diff(np.asarray(ts)) <= 0):
            raise ValueError("ts: must be strictly increasing")

    RinvBt = jnp.linalg.solve(R, B.T)
    G = B @ RinvBt
    CtQ = C.T @ Qy
    Qout = CtQ @ C

    def rvec(t):
        return jnp.reshape(jnp.asarray(r(t), dtype), (p,))

    def f(t, K, s):
        dK = -(A.T @ K + K @ A - K @ G @ K + Qout)
        ds = -((A - G @ K).T @ s - CtQ @ rvec(t))
        return dK, ds

    def rk4(carry, t_pair):
        K, s = carry
        t_hi, t_lo = t_pair
        h = (t_lo - t_hi) / substeps  # negative: backwards in time

        def sub(c, i):
            K, s = c
            t = t_hi + i * h
            k1 = f(t, K, s)
            k2 = f(t + h / 2, K + h / 2 * k1[0], s + h / 2 * k1[1])
            k3 = f(t + h / 2, K + h / 2 * k2[0], s + h / 2 * k2[1])
            k4 = f(t + h, K + h * k3[0], s + h * k3[1])
            K = K + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            s = s + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            return (0.5 * (K + K.T), s), None

        (K, s), _ = jax.lax.scan(sub, (K, s), jnp.arange(substeps, dtype=dtype))
        return (K, s), (K, s)

    pairs = (ts[1:][::-1].astype(dtype), ts[:-1][::-1].astype(dtype))
    _, (Ks, ss) = jax.lax.scan(rk4, (F, s_f), pairs)
    K = jnp.concatenate([Ks[::-1], F[None]], axis=0)
    s = jnp.concatenate([ss[::-1], s_f[None]], axis=0)
    gain = jnp.einsum("mn,tnk->tmk", RinvBt, K)
    ff = jnp.einsum("mn,tn->tm", RinvBt, s)
    return TrackingSolution(ts=ts.astype(dtype), K=K, s=s, gain=gain, ff=ff)


def tracking_controller(x_key: str = "x", x_index: tuple[int, ...] | None = None) -> Controller:
    """Time-varying tracking law u_k = -(gain[k] x_k + ff[k]) as a Controller.

    cparams is a :class:`TrackingSolution` whose grid step must equal the
    control period (ts[k] = t_0 + k dt); cstate is the step counter k
    (after the last grid point the final gains are held). ``ref`` is ignored:
    the reference is already inside ``ff``.
    """

    def init(cparams):
        return jnp.zeros((), jnp.int32)

    def apply(cparams, cstate, y, ref):
        x = select(y, x_key, x_index)
        k = jnp.minimum(cstate, cparams.gain.shape[0] - 1)
        u = -(cparams.gain[k] @ x + cparams.ff[k])
        return u, cstate + 1

    return Controller(init, apply)
