"""Rayleigh chord model: energy, frequencies vs Euler-Bernoulli, conservation, power balance, gradients."""

import functools
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.optimize

from flexjax.plants.modal import ModalBeamParams, modal_analysis
from flexjax.plants.rayleigh import (
    RayleighChordPlant,
    accelerations,
    curvature,
    default_params,
    deflection,
    elastic_energy,
    kinetic_energy,
    linear_system,
    natural_frequencies,
    potential_energy,
)
from flexjax._util.xla_flags import FUSION_ON

P1 = default_params(1)
P2 = default_params(2)
EI1, RHO1 = float(P1.EI[0]), float(P1.rho[0])


def test_shape_end_conditions_and_elastic_energy():
    rng = np.random.default_rng(0)
    for _ in range(5):
        l, EI = rng.uniform(0.2, 2.0), rng.uniform(0.1, 100.0)
        phi, psi = rng.normal(size=2) * 0.1
        # independent: numpy polynomial of the published cubic, differentiated and integrated exactly
        y = np.polynomial.Polynomial([0, 1]) * np.polynomial.Polynomial([-l, 1]) * np.polynomial.Polynomial([-phi * l, phi + psi]) / l**2
        d1, d2 = y.deriv(1), y.deriv(2)
        assert abs(y(0)) < 1e-15 and abs(y(l)) < 1e-14
        np.testing.assert_allclose([d1(0), d1(l)], [phi, psi], rtol=1e-12, atol=1e-15)
        v_ref = 0.5 * EI * (d2**2).integ()(l)
        v_mat = 0.5 * np.array([phi, psi]) @ (EI / l * np.array([[4, 2], [2, 4]])) @ np.array([phi, psi])
        np.testing.assert_allclose(float(elastic_energy(EI, l, phi, psi)), v_ref, rtol=1e-12)
        np.testing.assert_allclose(v_ref, v_mat, rtol=1e-12)
        xs = np.linspace(0, l, 7)
        np.testing.assert_allclose(deflection(xs, l, phi, psi), y(xs), atol=1e-14)
        np.testing.assert_allclose(curvature(xs, l, phi, psi), d2(xs), rtol=1e-12, atol=1e-12)


def test_kinetic_energy_one_link_matches_quadrature():
    rng = np.random.default_rng(1)
    q, qd = rng.normal(size=3) * [1.0, 0.1, 0.1], rng.normal(size=3)
    l, rho, Jh, mt = 1.0, RHO1, float(P1.J_joint[0]), float(P1.tip_mass)
    th, ph, ps = q
    thd, phd, psd = qd
    y = lambda x: deflection(x, l, ph, ps)  # noqa: E731
    yd = lambda x: deflection(x, l, phd, psd)  # y is linear in (phi, psi)  # noqa: E731
    # |r_dot|^2 = thd^2 (x^2 + y^2) + 2 thd x yd + yd^2 in the chord frame
    integrand = lambda x: float(thd**2 * (x**2 + y(x) ** 2) + 2 * thd * x * yd(x) + yd(x) ** 2)  # noqa: E731
    t_ref = 0.5 * rho * scipy.integrate.quad(integrand, 0, l, epsabs=1e-15)[0] + 0.5 * Jh * (thd + phd) ** 2 + 0.5 * mt * l**2 * thd**2
    np.testing.assert_allclose(float(kinetic_energy(P1, jnp.asarray(q), jnp.asarray(qd))), t_ref, rtol=1e-12)


def _positions_np(p, q):
    """Independent numpy kinematics of the chain: dense points per link, roots, tip, tip angle."""
    base, pts, roots = np.zeros(2), [], []
    for i in range(len(p.length)):
        th, ph, ps = q[3 * i : 3 * i + 3]
        l = float(p.length[i])
        x = np.linspace(0, l, 2001)
        y = x * (x - l) * ((ph + ps) * x - ph * l) / l**2
        c, s = np.cos(th), np.sin(th)
        pts.append(base + np.stack([x * c - y * s, x * s + y * c], -1))
        roots.append(base)
        base = base + l * np.array([c, s])
    return pts, roots, base


def test_kinetic_and_potential_energy_two_links_match_numpy():
    rng = np.random.default_rng(2)
    q, qd = rng.normal(size=6) * [1, 0.05, 0.05, 1, 0.05, 0.05], rng.normal(size=6)
    p = P2.replace(gravity=jnp.asarray(9.81), m_joint=jnp.array([0.3, 0.4]))
    eps = 1e-6
    pp, rp, tp = _positions_np(p, q + eps * qd)
    pm, rm, tm = _positions_np(p, q - eps * qd)
    pc, rc, tc = _positions_np(p, q)
    T = 0.0
    V = 0.0
    for i in range(2):
        v = (pp[i] - pm[i]) / (2 * eps)
        xs = np.linspace(0, float(p.length[i]), 2001)
        T += 0.5 * float(p.rho[i]) * scipy.integrate.simpson(np.sum(v**2, -1), x=xs)
        V += float(p.gravity) * float(p.rho[i]) * scipy.integrate.simpson(pc[i][:, 1], x=xs)
        vr = (rp[i] - rm[i]) / (2 * eps)
        T += 0.5 * float(p.m_joint[i]) * vr @ vr
        V += float(p.gravity) * float(p.m_joint[i]) * rc[i][1]
        V += float(elastic_energy(p.EI[i], p.length[i], q[3 * i + 1], q[3 * i + 2]))
    vt = (tp - tm) / (2 * eps)
    qj = np.array([qd[0] + qd[1], qd[3] + qd[4] - qd[0] - qd[2]])  # relative joint rates
    T += 0.5 * float(p.tip_mass) * vt @ vt + 0.5 * float(p.J_tip) * (qd[3] + qd[5]) ** 2 + 0.5 * np.sum(np.asarray(p.J_joint) * qj**2)
    V += float(p.gravity) * float(p.tip_mass) * tc[1]
    np.testing.assert_allclose(float(kinetic_energy(p, jnp.asarray(q), jnp.asarray(qd))), T, rtol=1e-8)
    np.testing.assert_allclose(float(potential_energy(p, jnp.asarray(q))), V, rtol=1e-8)


# ---- frequencies vs Euler-Bernoulli ---------------------------------------------------------


def _eb_clamped_tip_mass(mu):
    f = lambda lam: 1 + np.cos(lam) * np.cosh(lam) + mu * lam * (np.cos(lam) * np.sinh(lam) - np.sin(lam) * np.cosh(lam))  # noqa: E731
    g = np.linspace(1e-3, 3, 30000)
    v = f(g)
    i = np.nonzero(np.sign(v[:-1]) != np.sign(v[1:]))[0][0]
    lam = scipy.optimize.brentq(f, g[i], g[i + 1], xtol=1e-15)
    return lam**2 * np.sqrt(EI1 / RHO1)


@pytest.mark.parametrize(
    "mu, tol",
    # measured rel. error of the chord model's first frequency: 4.75e-3 (mu = 0: a single
    # cubic element, the textbook 3.533 vs 3.516), 1.1e-3 (0.25), 1.7e-4 (1), 3e-6 (10), 5e-6 (100)
    [(0.0, 5e-3), (0.25, 1.5e-3), (1.0, 2.5e-4), (10.0, 1e-5), (100.0, 1e-5)],
)
def test_clamped_hub_first_mode_vs_euler_bernoulli(mu, tol):
    p = P1.replace(J_joint=jnp.array([1e9]), tip_mass=jnp.asarray(mu * RHO1))
    w = natural_frequencies(p)
    assert w[0] < 1e-3  # rigid hub mode (huge inertia)
    ref = _eb_clamped_tip_mass(mu)
    assert w[1] >= ref * (1 - 1e-9)  # Rayleigh-Ritz: an upper bound
    assert abs(w[1] / ref - 1) < tol


@pytest.mark.parametrize(
    "hub_inertia, tol",
    # pinned hub, hub_inertia vs link inertia about the hub rho L^3 / 3 = 0.0327 kg m^2; measured:
    # 3.0e-4 (J = 0.032), 1.0e-3 (0.32), 1.1e-3 (3.2). With the light default hub
    # (3.2e-4) the one-element model is 9.4 % high (16.74 vs 15.31 rad/s).
    [(0.032, 5e-4), (0.32, 1.5e-3), (3.2, 1.5e-3)],
)
def test_pinned_hub_first_mode_vs_modal_euler_bernoulli(hub_inertia, tol):
    w = natural_frequencies(P1.replace(J_joint=jnp.array([hub_inertia])))
    # the exact hub-beam problem (the hub inertia in the flexible mode): the coupled formulation
    ref = float(modal_analysis(ModalBeamParams(hub_inertia=hub_inertia, formulation="coupled"), 1).omega[0])
    assert abs(w[1] / ref - 1) < tol


def test_massless_link_is_exact():
    # rho -> 0: the cubic is the exact static shape, so the chord model equals the
    # condensed Hermite beam (hub inertia on the root slope, tip mass, moment-free tip)
    Jh, mt, l = 3.2063e-4, 2.453e-2, 1.0
    p = P1.replace(rho=jnp.array([1e-9]))
    w = natural_frequencies(p)
    K = EI1 / l**3 * np.array([[4 * l * l, -6 * l, 2 * l * l], [-6 * l, 12, -6 * l], [2 * l * l, -6 * l, 4 * l * l]])  # (theta0, w1, theta1)
    Kc = K[:2, :2] - np.outer(K[:2, 2], K[2, :2]) / K[2, 2]
    w_ref = np.sqrt(np.max(scipy.linalg.eigh(Kc, np.diag([Jh, mt]), eigvals_only=True)))
    np.testing.assert_allclose(w[1], w_ref, rtol=1e-6)


def test_linear_system_eigenvalues_match_natural_frequencies():
    A, B = linear_system(P2)
    ev = np.linalg.eigvals(np.asarray(A))
    np.testing.assert_allclose(np.sort(np.abs(ev.imag))[::2], natural_frequencies(P2), rtol=1e-8, atol=1e-6)
    assert A.shape == (12, 12) and B.shape == (12, 2)


# ---- dynamics -------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_links", [1, 2])
def test_power_balance(n_links):
    # dE/dt = tau . qj_dot - b qj_dot^2 - c e_dot^T K e_dot, exactly, at any state
    rng = np.random.default_rng(3)
    p = default_params(n_links).replace(gravity=jnp.asarray(9.81))
    p = p.replace(b_joint=jnp.full(n_links, 0.3), c_struct=jnp.full(n_links, 1e-3))
    q = jnp.asarray(rng.normal(size=3 * n_links) * 0.3)
    qd = jnp.asarray(rng.normal(size=3 * n_links))
    tau = jnp.asarray(rng.normal(size=n_links))

    @functools.partial(jax.jit, compiler_options=FUSION_ON)
    def dE_dt(p, q, qd, tau):
        qdd = accelerations(p, q, qd, tau)
        E = lambda q_, qd_: kinetic_energy(p, q_, qd_) + potential_energy(p, q_)  # noqa: E731
        return jax.jvp(E, (q, qd), (qd, qdd))[1]

    dE = dE_dt(p, q, qd, tau)
    qdn = np.asarray(qd)
    qj = np.array([qdn[0] + qdn[1]] + [qdn[3 * i] + qdn[3 * i + 1] - qdn[3 * i - 3] - qdn[3 * i - 1] for i in range(1, n_links)])
    power = np.dot(np.asarray(tau), qj) - 0.3 * np.sum(qj**2)
    for i in range(n_links):
        e = qdn[3 * i + 1 : 3 * i + 3]
        power -= 1e-3 * e @ (float(p.EI[i] / p.length[i]) * np.array([[4, 2], [2, 4]])) @ e
    np.testing.assert_allclose(float(dE), power, rtol=1e-10, atol=1e-12)


def _energy_rollout(plant, p, st, n):
    def body(s, _):
        s = plant.step(p, s, jnp.zeros(plant.n_links))
        T, V = plant.energy(p, s)
        return s, T + V

    return sum(plant.energy(p, st)), jax.lax.scan(body, st, None, length=n)[1]


@pytest.mark.parametrize("n_links", [1, 2])
def test_energy_conserved_undamped(n_links):
    # one link: the auto-chosen substeps (1); two links: a tighter accuracy target than
    # the default 0.2 (32 instead of 16 substeps; the default measured 1.6e-6 here)
    plant = RayleighChordPlant(n_links=n_links, max_omega_dt=0.2 if n_links == 1 else 0.1)
    p = plant.default_params().replace(gravity=jnp.asarray(9.81 if n_links == 2 else 0.0))
    # initial deflection excites the fast psi modes, the ones RK4 integrates least well
    q0 = jnp.asarray(np.tile([0.3, 0.02, -0.01], n_links))
    qd0 = jnp.asarray(np.tile([3.0, 0.0, 0.0], n_links))
    st = plant.init(p, None, q0=q0, qd0=qd0)
    n_steps = int(round(1.0 / plant.control_dt))
    E0, E = jax.jit(lambda s: _energy_rollout(plant, p, s, n_steps), compiler_options=FUSION_ON)(st)
    drift = float(jnp.max(jnp.abs(E - E0)) / E0)
    # measured over 1 s: 7.8e-10 (one link), 5.0e-8 (two links, gravity on)
    assert drift < 1e-6, drift


def test_gradient_matches_central_differences():
    plant = RayleighChordPlant(n_links=1)
    us = jnp.asarray(0.02 * np.sin(np.arange(100) * 0.1))[:, None]

    def loss(EI, tip_mass):
        p = P1.replace(EI=jnp.reshape(EI, (1,)), tip_mass=tip_mass)
        st = plant.init(p, None)

        def body(s, u):
            s = plant.step(p, s, u)
            y = plant.observe(p, s)
            return s, y["tip"][1] ** 2 + 1e4 * y["strain"][0] ** 2

        return jnp.sum(jax.lax.scan(body, st, us)[1])

    f = jax.jit(loss, compiler_options=FUSION_ON)
    g = jax.jit(jax.grad(loss, argnums=(0, 1)), compiler_options=FUSION_ON)(EI1, 2.453e-2)
    for k, x0 in enumerate((EI1, 2.453e-2)):
        eps = 1e-5 * x0
        args_p, args_m = [EI1, 2.453e-2], [EI1, 2.453e-2]
        args_p[k] += eps
        args_m[k] -= eps
        fd = (f(*args_p) - f(*args_m)) / (2 * eps)
        assert abs(float(g[k]) - float(fd)) < 1e-5 * abs(float(fd)), (k, g[k], fd)


def test_observe_strain_and_tip():
    plant = RayleighChordPlant(n_links=2)
    q = jnp.array([0.2, 0.01, -0.015, -0.4, 0.03, 0.01])
    y = plant.observe(P2, plant.init(P2, None, q0=q))
    _, _, tip = _positions_np(P2, np.asarray(q))
    np.testing.assert_allclose(y["tip"], tip, rtol=1e-12)
    # strain = (h/2) y''(0), from a central difference of the shape
    for i in range(2):
        l, h = float(P2.length[i]), 1e-4
        ph, ps = float(q[3 * i + 1]), float(q[3 * i + 2])
        ypp = (deflection(2 * h, l, ph, ps) - 2 * deflection(h, l, ph, ps) + deflection(0.0, l, ph, ps)) / h**2
        np.testing.assert_allclose(y["strain"][i], 0.5 * float(P2.thickness[i]) * ypp, rtol=1e-3)
    np.testing.assert_allclose(y["joint_angle"], [0.21, -0.4 + 0.03 - 0.2 + 0.015], rtol=1e-12)


def test_substeps_chosen_and_forced_unstable_raises():
    plant = RayleighChordPlant(n_links=2)
    w_max = natural_frequencies(P2)[-1]
    assert w_max * plant.control_dt / plant.substeps <= plant.max_omega_dt + 1e-12
    assert w_max * plant.control_dt / (plant.substeps - 1) > plant.max_omega_dt
    with pytest.raises(ValueError, match="substeps"):
        RayleighChordPlant(n_links=2, substeps=1).init(P2, None)
    stiff = P2.replace(EI=P2.EI * 1000)  # 31x faster modes: |lambda| h = 6.2
    with pytest.raises(ValueError, match="substeps"):
        plant.init(stiff, None)
    assert RayleighChordPlant.for_params(stiff).substeps > plant.substeps
    with pytest.raises(ValueError, match="rho"):
        plant.init(P2.replace(rho=jnp.array([0.1, -1.0])), None)
    with pytest.raises(ValueError, match="length"):
        plant.init(P2.replace(length=jnp.array([0.44])), None)
    with pytest.raises(ValueError, match="n_links"):
        RayleighChordPlant(n_links=0)
