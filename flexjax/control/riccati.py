"""Algebraic Riccati and Lyapunov equations in JAX (jit, vmap, grad).

JAX ships no Riccati solver. This module provides

* :func:`care` — continuous ``A'X + XA - XBR^-1B'X + Q = 0`` by the matrix
  sign function of the Hamiltonian (Newton iteration with determinant
  scaling), followed by Newton–Kleinman refinement steps;
* :func:`dare` — discrete ``X = A'XA - A'XB(R+B'XB)^-1B'XA + Q`` by the
  structured doubling algorithm (SDA), followed by Hewer (Newton) refinement;
* :func:`solve_continuous_lyapunov`, :func:`solve_discrete_lyapunov` — dense
  Kronecker (vectorised) solves, fine for n <= ~20.

Both Riccati solvers carry a ``jax.custom_vjp``: the reverse-mode derivative is
implicit (one Lyapunov solve of the closed loop), never a backprop through the
iterations. Forward-mode (``jvp``/``jacfwd``) is therefore not available.

Failure modes. When the inputs are concrete (not traced), the inputs are checked
eagerly with numpy: shapes, finiteness, symmetric ``Q``/``R``, positive-definite
``R``, stabilisability of ``(A, B)`` (PBH test) and absence of unobservable
modes of ``(Q, A)`` on the stability boundary; violations raise ``ValueError``.
Under ``jit``/``vmap`` these checks cannot run; instead the solver verifies its
own result (iteration converged, small residual, closed loop stable, checked
through a Lyapunov certificate rather than ``eig`` so that it also runs on
GPU) and returns an all-NaN ``X`` when the verification fails, never a silently
wrong matrix.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util.validate import is_concrete

__all__ = [
    "care",
    "dare",
    "solve_continuous_lyapunov",
    "solve_discrete_lyapunov",
    "check_riccati_inputs",
]


# ----------------------------------------------------------------------------
# Lyapunov equations
# ----------------------------------------------------------------------------


def solve_continuous_lyapunov(A: jax.Array, Q: jax.Array) -> jax.Array:
    """Solve ``A X + X A' = Q`` for X (scipy's convention, real matrices).

    Args:
      A: [n, n]. Q: [n, n].
    Returns:
      X: [n, n]. Dense Kronecker solve of size n^2 (use for n <= ~20).
      Singular when two eigenvalues of A sum to zero (result then inf/NaN).
    """
    n = A.shape[0]
    eye = jnp.eye(n, dtype=A.dtype)
    # Row-major vec: vec(A X) = (A kron I) vec X, vec(X A') = (I kron A) vec X.
    M = jnp.kron(A, eye) + jnp.kron(eye, A)
    return _solve(M, Q.reshape(-1)).reshape(n, n)


def solve_discrete_lyapunov(A: jax.Array, Q: jax.Array) -> jax.Array:
    """Solve ``A X A' - X + Q = 0`` for X (scipy's convention, real matrices).

    Args:
      A: [n, n]. Q: [n, n].
    Returns:
      X: [n, n]. Dense Kronecker solve of size n^2 (use for n <= ~20).
    """
    n = A.shape[0]
    M = jnp.eye(n * n, dtype=A.dtype) - jnp.kron(A, A)
    return _solve(M, Q.reshape(-1)).reshape(n, n)


def _solve(M, b):
    # Plain LU (not jnp.linalg.solve's custom_linear_solve): same result,
    # about half the compile time, still differentiable.
    return jax.scipy.linalg.lu_solve(jax.scipy.linalg.lu_factor(M), b)


def _is_pd(P):
    """GPU-safe positive-definiteness test (Cholesky is NaN otherwise)."""
    return jnp.all(jnp.isfinite(jnp.linalg.cholesky(_sym(P))))


def _sym(X):
    return 0.5 * (X + X.T)


# ----------------------------------------------------------------------------
# eager input checks
# ----------------------------------------------------------------------------


def check_riccati_inputs(A, B, Q, R, *, discrete: bool) -> None:
    """Eager (numpy) checks of Riccati inputs; raises ``ValueError``.

    Checks: 2-D shapes A [n,n], B [n,m], Q [n,n], R [m,m]; finite entries;
    Q and R symmetric; R positive definite; (A, B) stabilisable (PBH test on
    every eigenvalue of A with Re >= 0, or |.| >= 1 if ``discrete``); no
    eigenvalue of A on the stability boundary that Q does not see
    (rank [A - lambda I; Q] = n), without which no stabilising solution exists.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    Q = np.asarray(Q, dtype=float)
    R = np.asarray(R, dtype=float)
    for name, M in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if M.ndim != 2:
            raise ValueError(f"{name}: expected a 2-D matrix, got shape {M.shape}")
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name}: must be finite, got {M!r}")
    n = A.shape[0]
    if A.shape != (n, n) or n == 0:
        raise ValueError(f"A: expected a square (n, n) matrix with n >= 1, got shape {A.shape}")
    if B.shape[0] != n or B.shape[1] == 0:
        raise ValueError(f"B: expected shape ({n}, m) with m >= 1, got {B.shape}")
    m = B.shape[1]
    if Q.shape != (n, n):
        raise ValueError(f"Q: expected shape {(n, n)}, got {Q.shape}")
    if R.shape != (m, m):
        raise ValueError(f"R: expected shape {(m, m)}, got {R.shape}")
    for name, M in (("Q", Q), ("R", R)):
        if np.linalg.norm(M - M.T) > 1e-10 * max(1.0, np.linalg.norm(M)):
            raise ValueError(f"{name}: must be symmetric, got {M!r}")
    r_eig = np.linalg.eigvalsh(R)
    if np.min(r_eig) <= 1e-14 * max(1.0, np.max(np.abs(r_eig))):
        raise ValueError(
            f"R: must be symmetric positive definite, got eigenvalues {r_eig} "
            "(allowed range: all > 0)"
        )
    scale = max(1.0, np.linalg.norm(A), np.linalg.norm(B))
    lam = np.linalg.eigvals(A)
    eye = np.eye(n)
    for lk in lam:
        if discrete:
            unstable = abs(lk) >= 1.0 - 1e-8
            on_boundary = abs(abs(lk) - 1.0) < 1e-8
        else:
            unstable = lk.real >= -1e-8 * scale
            on_boundary = abs(lk.real) < 1e-8 * scale
        if unstable:
            s = np.linalg.svd(np.hstack([A - lk * eye, B]), compute_uv=False)
            if s[-1] < 1e-9 * scale:
                raise ValueError(
                    f"(A, B): not stabilisable: the mode at eigenvalue {lk:.6g} of A is "
                    "uncontrollable and not stable (PBH rank test)"
                )
        if on_boundary:
            qs = max(1.0, np.linalg.norm(Q))
            s = np.linalg.svd(np.vstack([A - lk * eye, Q / qs * scale]), compute_uv=False)
            if s[-1] < 1e-9 * scale:
                raise ValueError(
                    f"(Q, A): the mode at eigenvalue {lk:.6g} of A lies on the stability "
                    "boundary and is not seen by Q, so no stabilising solution exists"
                )


def _prepare(A, B, Q, R, discrete):
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    Q = jnp.asarray(Q)
    R = jnp.asarray(R)
    dtype = jnp.result_type(A, B, Q, R, float)
    A, B, Q, R = (x.astype(dtype) for x in (A, B, Q, R))
    if B.ndim == 1:
        B = B[:, None]
    if R.ndim == 0:
        R = R * jnp.eye(B.shape[-1], dtype=dtype)
    if is_concrete(A, B, Q, R):
        check_riccati_inputs(A, B, Q, R, discrete=discrete)
    else:
        # Shapes are static even under jit: check them always.
        n = A.shape[0]
        if A.ndim != 2 or A.shape != (n, n):
            raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
        if B.ndim != 2 or B.shape[0] != n:
            raise ValueError(f"B: expected shape ({n}, m), got {B.shape}")
        m = B.shape[1]
        if Q.shape != (n, n):
            raise ValueError(f"Q: expected shape {(n, n)}, got {Q.shape}")
        if R.shape != (m, m):
            raise ValueError(f"R: expected shape {(m, m)}, got {R.shape}")
    # Only the symmetric parts enter; symmetrising here keeps gradients symmetric.
    return A, B, _sym(Q), _sym(R)


def _tols(dtype):
    eps = float(jnp.finfo(dtype).eps)
    return 10.0 * np.sqrt(eps), np.sqrt(eps)


# ----------------------------------------------------------------------------
# continuous
# ----------------------------------------------------------------------------


@partial(jax.jit, static_argnums=(4, 5))
def _care_solve(A, B, Q, R, max_iter, refine):
    n = A.shape[0]
    dtype = A.dtype
    stop_tol, res_tol = _tols(dtype)
    Rc = jnp.linalg.cholesky(R)
    # R^-1 B' via the Cholesky factor: NaN (not garbage) when R is not PD.
    RinvBt = jax.scipy.linalg.cho_solve((Rc, True), B.T)
    G = B @ RinvBt
    H = jnp.block([[A, -G], [-Q, -A.T]])
    N = 2 * n

    def cond(c):
        k, _, delta = c
        return (k < max_iter) & (delta > stop_tol)

    def body(c):
        k, Z, _ = c
        lu, piv = jax.scipy.linalg.lu_factor(Z)
        logdet = jnp.sum(jnp.log(jnp.abs(jnp.diagonal(lu))))
        # Determinant scaling makes the first steps contract all eigenvalues.
        mu = jnp.exp(-logdet / N)
        Zinv = jax.scipy.linalg.lu_solve((lu, piv), jnp.eye(N, dtype=Z.dtype))
        Znew = 0.5 * (mu * Z + Zinv / mu)
        delta = jnp.sum(jnp.abs(Znew - Z)) / jnp.maximum(jnp.sum(jnp.abs(Znew)), 1e-300)
        delta = jnp.where(jnp.isfinite(delta), delta, 0.0)  # NaN: stop, checked below
        return k + 1, Znew, delta

    k, W, _ = jax.lax.while_loop(cond, body, (0, H, jnp.asarray(jnp.inf, dtype)))
    converged = k < max_iter
    I = jnp.eye(n, dtype=dtype)
    # Stable invariant subspace = null(W + I) = range [I; X].
    lhs = jnp.concatenate([W[:n, n:], W[n:, n:] + I], axis=0)
    rhs = -jnp.concatenate([W[:n, :n] + I, W[n:, :n]], axis=0)
    qf, rf = jnp.linalg.qr(lhs)
    X = jax.scipy.linalg.solve_triangular(rf, qf.T @ rhs)
    X = _sym(X)

    def nk(X, _):
        K = RinvBt @ X
        Acl = A - B @ K
        Xn = solve_continuous_lyapunov(Acl.T, -(Q + K.T @ R @ K))
        return _sym(Xn), None

    X, _ = jax.lax.scan(nk, X, None, length=refine)
    return _care_verify(A, B, Q, R, RinvBt, X, converged, res_tol)


def _care_verify(A, B, Q, R, RinvBt, X, converged, res_tol):
    K = RinvBt @ X
    Acl = A - B @ K
    res = A.T @ X + X @ A - X @ B @ K + Q
    nrm = jnp.linalg.norm
    scale = nrm(Q) + 2 * nrm(A) * nrm(X) + nrm(B @ K) * nrm(X) + 1e-300
    res_ok = nrm(res) <= res_tol * scale
    # Lyapunov certificate of closed-loop stability (GPU-safe, no eig).
    P = solve_continuous_lyapunov(Acl.T, -jnp.eye(A.shape[0], dtype=A.dtype))
    stable = _is_pd(P)
    ok = converged & res_ok & stable & jnp.all(jnp.isfinite(X))
    return jnp.where(ok, X, jnp.nan)


@partial(jax.custom_vjp, nondiff_argnums=(4, 5))
def _care_core(A, B, Q, R, max_iter, refine):
    return _care_solve(A, B, Q, R, max_iter, refine)


def _care_fwd(A, B, Q, R, max_iter, refine):
    X = _care_solve(A, B, Q, R, max_iter, refine)
    return X, (A, B, R, X)


@partial(jax.jit, static_argnums=(0, 1))
def _care_bwd(max_iter, refine, res, Xbar):
    A, B, R, X = res
    K = _solve(R, B.T @ X)
    Acl = A - B @ K
    # Adjoint of dX -> Acl' dX + dX Acl = -M: solve Acl Y + Y Acl' = -sym(Xbar),
    # then <Xbar, dX> = <Y, M(dA, dB, dQ, dR)>.
    Y = _sym(solve_continuous_lyapunov(Acl, -_sym(Xbar)))
    XY = X @ Y
    Abar = 2.0 * XY
    Bbar = -2.0 * XY @ K.T
    Qbar = Y
    Rbar = K @ Y @ K.T
    return Abar, Bbar, Qbar, Rbar


_care_core.defvjp(_care_fwd, _care_bwd)


def care(A, B, Q, R, *, max_iter: int = 100, refine: int = 2) -> jax.Array:
    """Stabilising solution of the continuous algebraic Riccati equation.

    Solves ``A'X + XA - XBR^-1B'X + Q = 0`` such that ``A - BR^-1B'X`` is
    Hurwitz (same result as ``scipy.linalg.solve_continuous_are(A, B, Q, R)``).

    Args:
      A: [n, n] state matrix.
      B: [n, m] input matrix (a vector [n] is taken as [n, 1]).
      Q: [n, n] symmetric state weight.
      R: [m, m] symmetric positive-definite input weight (a scalar means R*I).
      max_iter: cap on sign-function iterations (static).
      refine: number of Newton–Kleinman refinement steps (static).

    Returns:
      X: [n, n] symmetric. All NaN if the traced solve fails its own
      verification (see module docstring); eager bad input raises ValueError.

    jit-, vmap- and grad-safe (implicit reverse-mode derivative).
    """
    from flexjax._util.validate import integer

    integer("max_iter", max_iter, 1)
    integer("refine", refine, 0)
    A, B, Q, R = _prepare(A, B, Q, R, discrete=False)
    return _care_core(A, B, Q, R, max_iter, refine)


# ----------------------------------------------------------------------------
# discrete
# ----------------------------------------------------------------------------


@partial(jax.jit, static_argnums=(4, 5))
def _dare_solve(A, B, Q, R, max_iter, refine):
    n = A.shape[0]
    dtype = A.dtype
    stop_tol, res_tol = _tols(dtype)
    I = jnp.eye(n, dtype=dtype)
    Rc = jnp.linalg.cholesky(R)
    G0 = B @ jax.scipy.linalg.cho_solve((Rc, True), B.T)

    def cond(c):
        k, _, _, _, delta = c
        return (k < max_iter) & (delta > stop_tol)

    def body(c):
        k, Ak, Gk, Hk, _ = c
        W = I + Gk @ Hk
        V = _solve(W, jnp.concatenate([Ak, Gk], axis=1))
        V1, V2 = V[:, :n], V[:, n:]
        An = Ak @ V1
        Gn = _sym(Gk + Ak @ V2 @ Ak.T)
        Hn = _sym(Hk + Ak.T @ Hk @ V1)
        delta = jnp.sum(jnp.abs(Hn - Hk)) / jnp.maximum(jnp.sum(jnp.abs(Hn)), 1e-300)
        delta = jnp.where(jnp.isfinite(delta), delta, 0.0)
        return k + 1, An, Gn, Hn, delta

    init = (0, A, G0, Q, jnp.asarray(jnp.inf, dtype))
    k, _, _, X, _ = jax.lax.while_loop(cond, body, init)
    converged = k < max_iter

    def hewer(X, _):
        K = _solve(R + B.T @ X @ B, B.T @ X @ A)
        Acl = A - B @ K
        Xn = solve_discrete_lyapunov(Acl.T, Q + K.T @ R @ K)
        return _sym(Xn), None

    X, _ = jax.lax.scan(hewer, X, None, length=refine)

    K = _solve(R + B.T @ X @ B, B.T @ X @ A)
    Acl = A - B @ K
    res = A.T @ X @ A - X - A.T @ X @ B @ K + Q
    nrm = jnp.linalg.norm
    scale = nrm(Q) + nrm(X) + nrm(A) ** 2 * nrm(X) + 1e-300
    res_ok = nrm(res) <= res_tol * scale
    P = solve_discrete_lyapunov(Acl.T, I)
    stable = _is_pd(P)
    ok = converged & res_ok & stable & jnp.all(jnp.isfinite(X))
    return jnp.where(ok, X, jnp.nan)


@partial(jax.custom_vjp, nondiff_argnums=(4, 5))
def _dare_core(A, B, Q, R, max_iter, refine):
    return _dare_solve(A, B, Q, R, max_iter, refine)


def _dare_fwd(A, B, Q, R, max_iter, refine):
    X = _dare_solve(A, B, Q, R, max_iter, refine)
    return X, (A, B, R, X)


@partial(jax.jit, static_argnums=(0, 1))
def _dare_bwd(max_iter, refine, res, Xbar):
    A, B, R, X = res
    K = _solve(R + B.T @ X @ B, B.T @ X @ A)
    Acl = A - B @ K
    # dX - Acl' dX Acl = M with M = dAcl' X Acl + Acl' X dAcl + K'dRK + dQ,
    # dAcl = dA - dB K (envelope theorem: K is optimal). Adjoint:
    # Y - Acl Y Acl' = sym(Xbar).
    Y = _sym(solve_discrete_lyapunov(Acl, _sym(Xbar)))
    XAY = X @ Acl @ Y
    Abar = 2.0 * XAY
    Bbar = -2.0 * XAY @ K.T
    Qbar = Y
    Rbar = K @ Y @ K.T
    return Abar, Bbar, Qbar, Rbar


_dare_core.defvjp(_dare_fwd, _dare_bwd)


def dare(A, B, Q, R, *, max_iter: int = 100, refine: int = 2) -> jax.Array:
    """Stabilising solution of the discrete algebraic Riccati equation.

    Solves ``X = A'XA - A'XB(R + B'XB)^-1 B'XA + Q`` such that
    ``A - B(R + B'XB)^-1 B'XA`` is Schur (same result as
    ``scipy.linalg.solve_discrete_are(A, B, Q, R)``).

    Args:
      A: [n, n]. B: [n, m] (or [n]). Q: [n, n] symmetric. R: [m, m] symmetric
      positive definite (a scalar means R*I).
      max_iter: cap on doubling iterations (static).
      refine: number of Hewer (Newton) refinement steps (static).

    Returns:
      X: [n, n] symmetric; all NaN when the traced solve fails verification.

    jit-, vmap- and grad-safe (implicit reverse-mode derivative).
    """
    from flexjax._util.validate import integer

    integer("max_iter", max_iter, 1)
    integer("refine", refine, 0)
    A, B, Q, R = _prepare(A, B, Q, R, discrete=True)
    return _dare_core(A, B, Q, R, max_iter, refine)
