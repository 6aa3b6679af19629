"""Pole placement: ``K`` with eig(A - B K) = poles (python-control's ``place``).

* single input: Ackermann's formula, in JAX (jit/grad-safe, fine for n <~ 10);
* several inputs: the robust eigenstructure method of Kautsky, Nichols and
  Van Dooren ("method 0", 1985) in numpy: the closed-loop eigenvector matrix X is
  made as well conditioned as the input directions allow, which is what makes
  the placed poles insensitive to model error. It needs concrete inputs (a
  design-time computation, not traceable).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util.validate import is_concrete

__all__ = ["place", "ackermann", "controllability_matrix"]


def controllability_matrix(A, B) -> jax.Array:
    """[B, AB, ..., A^{n-1} B], shape [n, n m]."""
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    if B.ndim == 1:
        B = B[:, None]
    cols = [B]
    for _ in range(A.shape[0] - 1):
        cols.append(A @ cols[-1])
    return jnp.concatenate(cols, axis=1)


def _check(A, B, poles):
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B[:, None]
    n = A.shape[0]
    if A.ndim != 2 or A.shape != (n, n):
        raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B: expected shape ({n}, m), got {B.shape}")
    poles = np.atleast_1d(np.asarray(poles, dtype=complex))
    if poles.shape != (n,):
        raise ValueError(f"poles: expected {n} poles, got shape {poles.shape}")
    if not np.all(np.isfinite(poles)):
        raise ValueError(f"poles: must be finite, got {poles}")
    tol = 1e-10 * max(1.0, np.max(np.abs(poles)))
    cplx = list(poles[np.abs(poles.imag) > tol])
    while cplx:  # greedy pairing (sorting is unstable when real parts tie)
        z = cplx.pop(0)
        d = np.abs(np.asarray(cplx) - np.conj(z)) if cplx else np.array([np.inf])
        i = int(np.argmin(d))
        if d[i] > 1e-8 * max(1.0, abs(z)):
            raise ValueError(f"poles: complex poles must come in conjugate pairs, got {poles}")
        cplx.pop(i)
    rank_b = np.linalg.matrix_rank(B)
    for p in poles:
        mult = int(np.sum(np.abs(poles - p) <= 1e-8 * max(1.0, abs(p))))
        if mult > rank_b:
            raise ValueError(
                f"poles: pole {p:.6g} repeated {mult} times, more than rank(B) = {rank_b}"
            )
    scale = max(1.0, np.linalg.norm(A), np.linalg.norm(B))
    for lk in np.linalg.eigvals(A):
        s = np.linalg.svd(np.hstack([A - lk * np.eye(n), B]), compute_uv=False)
        if s[-1] < 1e-10 * scale:
            raise ValueError(
                f"(A, B): not controllable: the mode at eigenvalue {lk:.6g} of A cannot be "
                "moved (PBH rank test)"
            )
    return A, B, poles


def _clean_poles(poles):
    """Snap near-real poles to real and order as reals, then (p, conj p) pairs."""
    poles = np.asarray(poles, dtype=complex)
    tol = 1e-10 * max(1.0, np.max(np.abs(poles)))
    real = np.sort(poles[np.abs(poles.imag) <= tol].real).astype(complex)
    upper = poles[poles.imag > tol]
    upper = upper[np.argsort(upper.real)]
    out = list(real)
    for p in upper:
        out += [p, np.conj(p)]
    return np.array(out), len(real)


def ackermann(A, B, poles) -> jax.Array:
    """Single-input pole placement by Ackermann's formula (JAX, traceable).

    Args:
      A: [n, n]. B: [n, 1] or [n]. poles: [n] (complex ones in conjugate pairs).

    Returns:
      K: [1, n] with eig(A - B K) = poles. K = e_n' Wc^-1 phi(A), with Wc the
      controllability matrix and phi the desired characteristic polynomial.
    """
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    if B.ndim == 1:
        B = B[:, None]
    n = A.shape[0]
    if B.shape != (n, 1):
        raise ValueError(f"B: Ackermann's formula needs a single input, shape ({n}, 1); got {B.shape}")
    coeffs = jnp.real(jnp.poly(jnp.asarray(poles)))  # monic, [n + 1]
    phiA = jnp.zeros_like(A)
    eye = jnp.eye(n, dtype=A.dtype)
    for c in coeffs:  # Horner
        phiA = phiA @ A + c * eye
    Wc = controllability_matrix(A, B)
    e_n = jnp.zeros((n,), A.dtype).at[-1].set(1.0)
    v = jnp.linalg.solve(Wc.T, e_n)
    return (v @ phiA)[None, :]


def _knv0(A, B, poles, n_real, maxiter=50, rtol=1e-6):
    n, m = B.shape
    U, Zfull = np.linalg.qr(B, mode="complete")
    rank = np.linalg.matrix_rank(B)
    U0, U1, Z = U[:, :m], U[:, m:], Zfull[:m]
    if rank < m:
        raise ValueError(f"B: columns must be linearly independent, got rank {rank} < {m}")
    # Allowed eigenvector subspace for pole p: {x : U1'(A - pI) x = 0}.
    bases = []
    for p in poles:
        if n == m:
            bases.append(np.eye(n, dtype=complex))
            continue
        M = U1.conj().T @ (A - p * np.eye(n))
        _, _, Vh = np.linalg.svd(M)
        bases.append(Vh[n - m :].conj().T)  # [n, m] orthonormal
    rng = np.random.default_rng(0)
    X = np.zeros((n, n), dtype=complex)
    for j, S in enumerate(bases):
        z = rng.standard_normal(S.shape[1])
        X[:, j] = S @ z / np.linalg.norm(S @ z)
    # independent columns: reals, then the first of each conjugate pair.
    free = list(range(n_real)) + list(range(n_real, n, 2))
    if n_real < n:
        for j in range(n_real, n, 2):
            X[:, j + 1] = X[:, j].conj()
    prev = np.inf
    for _ in range(maxiter):
        for j in free:
            others = np.delete(X, j, axis=1)
            Q, _ = np.linalg.qr(others, mode="complete")
            y = Q[:, -1]
            S = bases[j]
            x = S @ (S.conj().T @ y)
            nx = np.linalg.norm(x)
            if nx < 1e-12:  # y orthogonal to S: keep the old column
                continue
            X[:, j] = x / nx
            if j >= n_real:
                X[:, j + 1] = X[:, j].conj()
        c = np.linalg.cond(X)
        if abs(prev - c) <= rtol * c:
            break
        prev = c
    M = X @ np.diag(poles) @ np.linalg.inv(X)
    K = np.linalg.solve(Z, U0.conj().T @ (A - M))
    return np.real(K)


def place(A, B, poles, *, method: str | None = None) -> jax.Array:
    """Gain K [m, n] with eig(A - B K) = poles (python-control convention).

    Args:
      A: [n, n]. B: [n, m] (or [n]). poles: [n] desired closed-loop poles
        (complex ones in conjugate pairs; multiplicity <= rank B).
      method: "ackermann" (single input; default when m = 1, traceable) or
        "knv0" (robust, any m; default when m > 1; needs concrete inputs).

    Raises:
      ValueError: wrong shapes, poles not in conjugate pairs, repeated too
        often, or (A, B) not controllable (checked when inputs are concrete).
    """
    from flexjax._util.validate import choice

    B = jnp.asarray(B)
    if B.ndim == 1:
        B = B[:, None]
    m = B.shape[1]
    if method is None:
        method = "ackermann" if m == 1 else "knv0"
    choice("method", method, ("ackermann", "knv0"))
    concrete = is_concrete(A, B, poles)
    if concrete:
        _check(A, B, poles)
    if method == "ackermann":
        return ackermann(A, B, poles)
    if not concrete:
        raise ValueError("method: 'knv0' needs concrete (non-traced) inputs; use 'ackermann' under jit")
    An, Bn, pn = _check(A, B, poles)
    pn, n_real = _clean_poles(pn)
    # Dependent input columns (e.g. a measured rate that no estimated state
    # drives, in a reduced observer): place with B = Br Vr and map back,
    # K = Vr' Kr (minimum-norm gain).
    U, sv, Vh = np.linalg.svd(Bn, full_matrices=False)
    r = int(np.sum(sv > 1e-12 * max(1.0, sv[0])))
    Kr = _knv0(An, U[:, :r] * sv[:r], pn, n_real)
    K = Vh[:r].T @ Kr
    return jnp.asarray(K, dtype=jnp.result_type(jnp.asarray(A), float))
