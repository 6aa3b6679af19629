"""Fit the ``spring_layout="fitted"`` tables of flexjax/model/spring_layout.py.

A uniform rod cut into ``n`` rigid bars joined by ``n`` rotational springs.
For the midpoint layout the springs sit at (k + 1/2) L/n with stiffness E I n/L;
here the ``n`` spring positions and ``n`` stiffness factors are chosen to make
the first min(n, 3) bending frequencies of the chain match a converged chain
(400 midpoint segments, itself within 1e-5 of Euler-Bernoulli) over a family of
boundary conditions: clamped root with tip masses 0 ... 5x the rod mass and a
tip rotary inertia, and a pinned root on a hub inertia (1x and 10x rho L^3), with
and without tip mass. The objective is the worst relative error (minimax).

The chain is linearised about the straight rod (small planar deflection), so
its mass matrix is an exact integral and the fit takes seconds per n. Results
are dimensionless (positions in units of l = L/n, stiffness in units of E I/l),
so one table serves every rod. Run:

    python scripts/fit_spring_layout.py        # prints the table to paste

The fitted tables are checked independently in tests/test_spring_layout.py
(C MuJoCo mass matrix of the built model vs the Euler-Bernoulli cantilever).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import eigh
from scipy.optimize import minimize

# Dimensionless rod: L = 1, rho = 1, E I = 1 (frequencies scale out of the errors).
LENGTH, DENSITY, EI = 1.0, 1.0, 1.0
N_REFERENCE = 400
N_MODES = 3


def chain_frequencies(positions, stiffness, tip_mass=0.0, tip_inertia=0.0, root="clamped", hub_inertia=0.0):
    """Bending frequencies (rad/s, ascending, rigid mode dropped) of the linearised chain."""
    x = np.asarray(positions, float)
    k = np.asarray(stiffness, float)
    if root == "pinned":  # one more rotation, at the root, with no spring
        x, k = np.concatenate([[0.0], x]), np.concatenate([[0.0], k])
    a, b = x[:, None], x[None, :]
    s = np.maximum(a, b)

    def antiderivative(t):  # of (t - a)(t - b)
        return t**3 / 3 - (a + b) * t**2 / 2 + a * b * t

    mass = DENSITY * (antiderivative(LENGTH) - antiderivative(s)) + tip_mass * (LENGTH - a) * (LENGTH - b) + tip_inertia
    if root == "pinned":
        mass[0, 0] += hub_inertia
    w2 = eigh(np.diag(k), mass, eigvals_only=True)
    return np.sqrt(np.abs(w2[1:] if root == "pinned" else w2))


def midpoint_layout(n):
    pitch = LENGTH / n
    return (np.arange(n) + 0.5) * pitch, np.full(n, EI / pitch)


ROD_MASS = DENSITY * LENGTH
BOUNDARY_CASES = (
    [dict(tip_mass=mu * ROD_MASS) for mu in (0.0, 0.5, 1.7, 5.0)]
    + [dict(tip_mass=1.7 * ROD_MASS, tip_inertia=0.05 * DENSITY * LENGTH**3)]
    + [dict(tip_mass=mu * ROD_MASS, root="pinned", hub_inertia=j * DENSITY * LENGTH**3) for mu in (0.0, 1.7) for j in (1.0, 10.0)]
)


def layout_errors(positions, stiffness, n, references):
    m = min(n, N_MODES)
    return np.array([chain_frequencies(positions, stiffness, **case)[:m] / ref[:m] - 1
                     for case, ref in zip(BOUNDARY_CASES, references)])


def _unpack(z, n):
    gaps = np.exp(np.clip(z[: n + 1], -20, 20))
    positions = np.cumsum(gaps / gaps.sum() * LENGTH)[:n]
    return positions, np.exp(np.clip(z[n + 1 :], -20, 20)) * EI / (LENGTH / n)


def fit(n, references, restarts=4, seed=0):
    rng = np.random.default_rng(seed)
    z_uniform = np.concatenate([np.log(np.r_[0.5, np.ones(n - 1), 0.5]), np.zeros(n)])

    def worst(z):
        return np.max(np.abs(layout_errors(*_unpack(z, n), n, references)))

    best = None
    for trial in range(restarts):
        start = z_uniform if best is None else best.x + 0.03 * rng.standard_normal(z_uniform.size)
        r = minimize(worst, start, method="Nelder-Mead",
                     options=dict(maxiter=40000, maxfev=40000, xatol=1e-9, fatol=1e-12, adaptive=True))
        if best is None or r.fun < best.fun:
            best = r
    positions, stiffness = _unpack(best.x, n)
    pitch = LENGTH / n
    return positions / pitch, stiffness / (EI / pitch), best.fun, worst(z_uniform)


def main(max_segments=8):
    references = [chain_frequencies(*midpoint_layout(N_REFERENCE), **case) for case in BOUNDARY_CASES]
    print("FITTED = {  # n: (spring positions / l, stiffness / (E I / l)); worst error over the fit family")
    for n in range(1, max_segments + 1):
        pos, stiff, err, err_uniform = fit(n, references)
        fmt = lambda v: "(" + ", ".join(f"{x:.6f}" for x in v) + ("," if len(v) == 1 else "") + ")"  # noqa: E731
        print(f"    {n}: ({fmt(pos)}, {fmt(stiff)}),  # {err * 100:.2f} % (uniform {err_uniform * 100:.2f} %)")
    print("}")


if __name__ == "__main__":
    main()
