"""Pole placement vs python-control / scipy, full- and reduced-order observers."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal as ssig

from flexjax.control import (
    StateFeedbackParams,
    ackermann,
    closed_loop_step,
    default_observer_poles,
    design_full_order,
    design_reduced_order,
    full_order_observer,
    lqr,
    observer_based,
    output_weights,
    place,
    reduced_order_observer,
    state_feedback,
    zoh,
)


def _match(a, b, rtol):
    a = list(np.asarray(a, dtype=complex))
    for z in np.asarray(b, dtype=complex):
        i = int(np.argmin(np.abs(np.asarray(a) - z)))
        assert abs(a[i] - z) <= rtol * max(1.0, abs(z)), (a, b)
        a.pop(i)


# ---------------------------------------------------------------- placement


def test_place_single_input_matches_control():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 5))
    B = rng.standard_normal((5, 1))
    poles = np.array([-1.0, -2.0, -3.0 + 1j, -3.0 - 1j, -5.0])
    K = place(A, B, poles)
    Kc = control.place(A, B, poles)
    assert np.linalg.norm(np.asarray(K) - Kc) <= 1e-8 * np.linalg.norm(Kc)
    _match(np.linalg.eigvals(A - B @ np.asarray(K)), poles, 1e-8)
    # Ackermann is traceable
    Kj = jax.jit(ackermann)(A, B, poles)
    np.testing.assert_allclose(Kj, K, rtol=1e-10)


@pytest.mark.parametrize("n,m,seed", [(6, 2, 1), (8, 3, 2), (4, 4, 3), (3, 2, 4)])
def test_place_multi_input_hits_poles_robustly(n, m, seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    all_poles = {
        6: [-1, -2, -3 + 1j, -3 - 1j, -5 + 2j, -5 - 2j],
        8: [-1, -2, -3 + 1j, -3 - 1j, -4, -5 + 2j, -5 - 2j, -6],
        4: [-1, -1, -2, -3],  # repeated pole (multiplicity <= rank B)
        3: [-1, -1, -2],
    }
    poles = np.array(all_poles[n], dtype=complex)
    K = np.asarray(place(A, B, poles))
    _match(np.linalg.eigvals(A - B @ K), poles, 1e-8)
    ref = ssig.place_poles(A, B, poles, method="YT")
    _match(ref.computed_poles, poles, 1e-8)
    cond = np.linalg.cond(np.linalg.eig(A - B @ K)[1])
    cond_ref = np.linalg.cond(np.linalg.eig(A - B @ ref.gain_matrix)[1])
    print(f"n={n} m={m}: eigenvector cond {cond:.3g} (scipy YT {cond_ref:.3g})")
    assert cond <= 1.5 * cond_ref


def test_place_errors():
    A = np.diag([1.0, 2.0])
    B = np.array([[1.0], [0.0]])  # mode at 2 unreachable
    with pytest.raises(ValueError, match="not controllable"):
        place(A, B, [-1.0, -2.0])
    B = np.ones((2, 1))
    with pytest.raises(ValueError, match="expected 2 poles"):
        place(A, B, [-1.0])
    with pytest.raises(ValueError, match="conjugate pairs"):
        place(A, B, [-1.0 + 1j, -2.0])
    with pytest.raises(ValueError, match="repeated 2 times"):
        place(A, B, [-1.0, -1.0])


def test_zoh_matches_scipy():
    rng = np.random.default_rng(5)
    A = rng.standard_normal((4, 4))
    B = rng.standard_normal((4, 2))
    Ad, Bd = zoh(A, B, 0.01)
    Ad_r, Bd_r, *_ = ssig.cont2discrete((A, B, np.eye(4), np.zeros((4, 2))), 0.01, method="zoh")
    np.testing.assert_allclose(Ad, Ad_r, rtol=1e-12)
    np.testing.assert_allclose(Bd, Bd_r, rtol=1e-10)


# ---------------------------------------------------------------- observers


def _beam():
    """Rigid mode + three flexible modes, x = [θ, θ̇, q1, q̇1, q2, q̇2, q3, q̇3] (the modal beam's shape).

    Measurements (the modal beam, docs/physics.md): tip position, hub rate, root strain.
    """
    w = 2 * np.pi * np.array([3.0, 10.0, 25.0])
    zeta = 0.05
    A = np.zeros((8, 8))
    A[0, 1] = 1.0
    b = np.array([0.0, 3.0, 0.0, -4.0, 0.0, 2.5, 0.0, -1.5])
    for i, wi in enumerate(w):
        j = 2 + 2 * i
        A[j, j + 1] = 1.0
        A[j + 1, j] = -wi**2
        A[j + 1, j + 1] = -2 * zeta * wi
    C = np.zeros((3, 8))
    C[0, [0, 2, 4, 6]] = [1.0, 0.9, -0.7, 0.5]  # tip position
    C[1, 1] = 1.0  # hub rate
    C[2, [2, 4, 6]] = [1e-3, 2e-3, 3e-3]  # root strain
    return A, b[:, None], C


def _ct_plant_steps(A, B, dt):
    # Independent ZOH (scipy expm of the augmented matrix) for the true plant.
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = sla.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def test_default_poles_are_5x_faster():
    A, B, C = _beam()
    p = default_observer_poles(A, 8)
    w_max = np.max(np.abs(np.linalg.eigvals(A)))
    assert np.all(np.abs(p) >= 5 * w_max * (1 - 1e-12)) and np.all(p.real < 0)
    dt = 0.002
    op = design_full_order(A, B, C, dt)
    L = np.asarray(op.Ad) @ np.asarray(op.Lc)
    _match(np.linalg.eigvals(np.asarray(op.Ad) - L @ C), np.exp(p * dt), 1e-8)
    rp = design_reduced_order(A, B, C, dt)
    _match(np.linalg.eigvals(np.asarray(rp.F)), np.exp(default_observer_poles(A, 5) * dt), 1e-8)


def _simulate(observer, op, A, B, C, dt, steps, x0):
    Ad, Bd = _ct_plant_steps(A, B, dt)
    rng = np.random.default_rng(0)
    us = rng.standard_normal((steps, 1)) * 0.1
    xs = [x0]
    for k in range(steps - 1):
        xs.append(Ad @ xs[-1] + Bd @ us[k])
    xs = np.array(xs)
    ys = {"tip": xs @ C[0], "qd": xs[:, 1:2], "strain": xs @ C[2]}

    def body(ost, inp):
        y, u = inp
        xhat = observer.estimate(op, ost, y)
        return observer.update(op, ost, y, u), xhat

    _, xhat = jax.lax.scan(body, observer.init(op), (ys, jnp.asarray(us)))
    return xs, np.asarray(xhat)


def test_full_order_error_decays_at_designed_rate():
    A, B, C = _beam()
    dt = 0.002
    poles = np.array([-30 + 20j, -30 - 20j, -40 + 30j, -40 - 30j, -50, -60, -70 + 10j, -70 - 10j])
    op = design_full_order(A, B, C, dt, poles)
    obs = full_order_observer(("tip", "qd", "strain"))
    x0 = np.array([0.1, 0.0, 0.15, 0.0, 0.02, 0.0, 0.01, 0.0])
    xs, xhat = _simulate(obs, op, A, B, C, dt, 60, x0)
    Ad, Lc = np.asarray(op.Ad), np.asarray(op.Lc)
    # x̂ error obeys e+ = (I - Lc C) Ad e, similar to Ad - L C: eigenvalues exp(p dt)
    Me = (np.eye(8) - Lc @ C) @ Ad
    _match(np.linalg.eigvals(Me), np.exp(poles * dt), 1e-8)
    lam, Wl = sla.eig(Me, left=True, right=False)
    e = xs - xhat
    k = np.arange(60)
    for i in range(8):
        proj = e @ Wl[:, i].conj()
        pred = proj[0] * lam[i] ** k  # lam_i^k = exp(p_i t_k), checked below
        assert np.max(np.abs(proj - pred)) <= 1e-8 * np.max(np.abs(e[0]))
    # the continuous-time pole it realises
    _match(np.log(lam) / dt, poles, 1e-8)


def test_reduced_order_error_decays_at_designed_rate():
    A, B, C = _beam()
    dt = 0.002
    poles = np.array([-30 + 20j, -30 - 20j, -40.0, -50 + 10j, -50 - 10j])
    rp = design_reduced_order(A, B, C, dt, poles)
    _match(np.linalg.eigvals(np.asarray(rp.F)), np.exp(poles * dt), 1e-8)
    obs = reduced_order_observer(("tip", "qd", "strain"))
    x0 = np.array([0.1, 0.0, 0.15, 0.0, 0.02, 0.0, 0.01, 0.0])
    xs, xhat = _simulate(obs, rp, A, B, C, dt, 60, x0)
    # measured combinations are exact
    np.testing.assert_allclose(xhat @ C.T, xs @ C.T, atol=1e-12)
    T = np.asarray(rp.T)
    ew = (xs - xhat) @ T[3:].T  # error of the estimated coordinates w = V x
    lam, Wl = sla.eig(np.asarray(rp.F), left=True, right=False)
    k = np.arange(60)
    for i in range(5):
        proj = ew @ Wl[:, i].conj()
        # |w_i' e_k| = |w_i' e_0| exp(Re(p_i) t_k)
        np.testing.assert_allclose(
            np.abs(proj),
            np.abs(proj[0]) * np.exp(np.log(np.abs(lam[i])) * k),
            rtol=1e-6,
            atol=1e-9 * np.max(np.abs(ew[0])),
        )
    _match(np.log(lam) / dt, poles, 1e-8)


def test_observer_based_lqr_regulates_beam():
    # the published modal-beam case: q1(0) = 0.15, LQR on tip output, reduced observer.
    A, B, C = _beam()
    dt = 0.002
    G = np.array([0, 1, 0, 0.9, 0, -0.7, 0, 0.5])  # tip velocity row
    Q = np.asarray(output_weights(C[0], G, 0.01))
    K, _, _ = lqr(A, B, Q, 0.001)
    rp = design_reduced_order(A, B, C, dt)
    ctrl = observer_based(state_feedback("x"), reduced_order_observer(("tip", "qd", "strain")))

    class Plant:
        Ad, Bd = _ct_plant_steps(A, B, dt)

        def step(self, params, x, u):
            return self.Ad @ x + self.Bd @ u

        def observe(self, params, x):
            return {"tip": C[0] @ x, "qd": x[1:2], "strain": C[2] @ x}

    step = closed_loop_step(Plant(), ctrl)
    cp = (StateFeedbackParams(K=K), rp)
    x0 = jnp.zeros(8).at[2].set(0.15)
    (x, _), (_, us) = jax.lax.scan(lambda c, _: step(None, cp, c, None), (x0, ctrl.init(cp)), None, length=2500)
    assert np.linalg.norm(x) < 1e-3 * 0.15
    assert np.all(np.isfinite(us))
