"""Flexible-joint servo link: A, B from an independent Lagrangian, modes, rollout vs solve_ivp."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

from flexjax.plants.flexjoint import FlexJointParams, FlexJointPlant, link_frequencies, linear_system
from flexjax._util.xla_flags import FUSION_ON

P = FlexJointParams()


def _lagrangian_eom(p):
    """xdot(x, V) from T, U and generalised forces, written in absolute link angle."""

    def T(qd):  # q = [theta, beta], beta = theta + alpha (absolute link angle)
        return 0.5 * p.J_eq * qd[0] ** 2 + 0.5 * p.J_link * qd[1] ** 2

    def U(q):
        return 0.5 * p.K_stiff / (1.0 + p.kc) * (q[1] - q[0]) ** 2

    def f(x, V):
        theta, alpha, thd, ald = x
        q = jnp.array([theta, theta + alpha])
        qd = jnp.array([thd, thd + ald])
        M = jax.hessian(T)(qd)
        current = (V - p.Kg * p.km * thd) / p.Rm
        tau = p.eta_g * p.Kg * p.eta_m * p.kt * current
        Q = jnp.array([tau - p.B_eq * thd + p.B_link * ald, -p.B_link * ald])
        qdd = jnp.linalg.solve(M, Q - jax.grad(U)(q))
        return jnp.array([thd, ald, qdd[0], qdd[1] - qdd[0]])

    return f


@pytest.mark.parametrize("kc", [0.0, 1.0, 5.0])
@pytest.mark.parametrize("B_link", [0.0, 0.01])
def test_A_B_match_lagrangian_jacobian(kc, B_link):
    p = P.replace(kc=kc, B_link=B_link)
    f = _lagrangian_eom(p)
    x0, V0 = jnp.zeros(4), jnp.zeros(())
    A_ref = jax.jacobian(f, 0)(x0, V0)
    B_ref = jax.jacobian(f, 1)(x0, V0)[:, None]
    A, B = linear_system(p)
    np.testing.assert_allclose(A, A_ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(B, B_ref, rtol=1e-13, atol=1e-13)
    # the model is linear: A x + B V equals f(x, V) anywhere
    x = jnp.array([0.3, -0.1, 2.0, -1.5])
    np.testing.assert_allclose(A @ x + B[:, 0] * 1.7, f(x, 1.7), rtol=1e-12)


@pytest.mark.parametrize("kc", [0.0, 1.0, 5.0])
def test_undamped_link_mode_frequencies(kc):
    # no viscous or back-EMF damping: eigenvalues 0, 0, +-i omega_free
    p = P.replace(kc=kc, B_eq=0.0, km=0.0)
    ev = np.linalg.eigvals(np.asarray(linear_system(p)[0]))
    K = 0.7883 / (1 + kc)
    w_free = np.sqrt(K * (1 / 2.08e-3 + 1 / 0.06751))
    np.testing.assert_allclose(np.sort(np.abs(ev.imag))[-1], w_free, rtol=1e-10)
    np.testing.assert_allclose(2 * np.pi * float(link_frequencies(p)[1]), w_free, rtol=1e-12)
    # hub held by a huge inertia: link mode sqrt(K / J_link)
    ev = np.linalg.eigvals(np.asarray(linear_system(p.replace(J_eq=1e12))[0]))
    np.testing.assert_allclose(np.sort(np.abs(ev.imag))[-1], np.sqrt(K / 0.06751), rtol=1e-8)
    if kc == 0.0:
        # The source's 3.2 Hz is the free-hub mode (3.145 Hz with J_eq = 2.08e-3); clamped 0.544 Hz
        np.testing.assert_allclose(w_free / (2 * np.pi), 3.145, atol=1e-3)
        np.testing.assert_allclose(float(link_frequencies(p)[0]), 0.5439, atol=1e-4)


def test_damped_eigenvalues_match_characteristic_polynomial():
    p = P.replace(kc=1.0, B_link=0.003)
    K, Je, Jl, Bl = 0.7883 / 2, 2.08e-3, 0.06751, 0.003
    Be = 0.199 + 0.9 * 70**2 * 0.69 * 7.67e-3**2 / 2.6
    # coordinates (theta, beta = theta + alpha): det(s^2 M + s D + Kmat) = 0
    P11 = np.array([Je, Be + Bl, K])  # s^2 Je + s (Be + Bl) + K  (alpha = beta - theta)
    P22 = np.array([Jl, Bl, K])
    P12 = np.array([0.0, -Bl, -K])
    char = np.polysub(np.polymul(P11, P22), np.polymul(P12, P12))
    ref = np.roots(char).astype(complex)
    ref = np.sort_complex(ref[np.abs(ref) > 1e-9])  # drop the rigid-body root s = 0
    ev = np.linalg.eigvals(np.asarray(linear_system(p)[0]))
    ev = np.sort_complex(ev[np.abs(ev) > 1e-9])
    np.testing.assert_allclose(ev, ref, rtol=1e-9)


def test_rollout_matches_solve_ivp_and_gradient():
    plant = FlexJointPlant()
    A, B = (np.asarray(m) for m in linear_system(P.replace(kc=1.0)))
    n, dt = 200, plant.control_dt
    t = np.arange(n) * dt
    us = (2.0 * (t < 0.15) - 1.0 * np.sin(25 * t))[:, None]

    def roll(K, us):
        p = P.replace(kc=1.0, K_stiff=K)
        st = plant.init(p, None, x0=jnp.array([0.0, 0.05, 0.0, 0.0]))

        def body(s, u):
            s = plant.step(p, s, u)
            return s, s.x

        return jax.lax.scan(body, st, us)[1]

    xs = np.asarray(jax.jit(roll, compiler_options=FUSION_ON)(0.7883, jnp.asarray(us)))
    x, ref = np.array([0.0, 0.05, 0.0, 0.0]), []
    for k in range(n):
        sol = scipy.integrate.solve_ivp(lambda _, y: A @ y + B[:, 0] * us[k, 0], (0, dt), x, method="DOP853", rtol=1e-13, atol=1e-15)
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    assert np.max(np.abs(xs - ref)) / np.max(np.abs(ref)) < 1e-9

    cost = lambda K: jnp.sum(roll(K, jnp.asarray(us))[:, 1] ** 2)  # noqa: E731
    loss = jax.jit(cost, compiler_options=FUSION_ON)
    g = jax.jit(jax.grad(cost), compiler_options=FUSION_ON)(0.7883)
    eps = 1e-6
    fd = (loss(0.7883 + eps) - loss(0.7883 - eps)) / (2 * eps)
    assert abs(float(g) - float(fd)) < 1e-6 * abs(float(fd))


def test_observe_current_and_torque():
    plant = FlexJointPlant()
    st = plant.init(P, None, x0=jnp.array([0.1, 0.02, 1.5, -0.3]))
    y = plant.observe(P, st, action=jnp.array([3.0]))
    current = (3.0 - 70 * 7.67e-3 * 1.5) / 2.6
    np.testing.assert_allclose(y["current"], current, rtol=1e-12)
    np.testing.assert_allclose(y["torque"], 0.9 * 70 * 0.69 * 7.67e-3 * current, rtol=1e-12)
    np.testing.assert_allclose(y["link_angle"], 0.12, rtol=1e-12)
    # torque is consistent with the model: J_eq theta_dd = torque - B_eq theta_dot + K alpha
    A, B = linear_system(P)
    xdot = A @ st.x + B[:, 0] * 3.0
    np.testing.assert_allclose(2.08e-3 * xdot[2], y["torque"] - 0.199 * 1.5 + 0.7883 * 0.02, rtol=1e-12)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="control_dt"):
        FlexJointPlant(control_dt=0.0)
    plant = FlexJointPlant()
    with pytest.raises(ValueError, match="kc"):
        plant.init(P.replace(kc=-1.0), None)
    with pytest.raises(ValueError, match="eta_g"):
        plant.init(P.replace(eta_g=1.5), None)
    with pytest.raises(ValueError, match="J_link"):
        plant.init(P.replace(J_link=0.0), None)
