"""Truncated modal beam plant: frequencies, modes, response and gradients vs independent references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.optimize

from flexjax.plants.modal import (
    ModalBeamParams,
    ModalBeamPlant,
    frequency_determinant,
    hub_rows,
    linear_system,
    modal_analysis,
    mode_shape,
)
from flexjax._util.xla_flags import FUSION_ON

P = ModalBeamParams()  # pinned formulation (the default)
PC = ModalBeamParams(formulation="coupled")  # beam clamped to a free hub


def _float(p):
    return {k: float(getattr(p, k)) for k in ("length", "rho", "tip_mass", "hub_inertia")} | {"EI": float(p.EI)}


# ---- independent references -------------------------------------------------------


def _det_trig(lam, mu_h, mu_t):
    """Frequency determinant in the sin/sinh/cosh basis (independent of the library's)."""
    lam = np.asarray(lam, float)
    s, c, sh, ch = np.sin(lam), np.cos(lam), np.sinh(lam), np.cosh(lam)
    g, k = mu_h * lam**3, mu_t * lam
    m = np.array(
        [
            [g, g, 2.0 + 0 * lam],
            [-s, sh, ch + c],
            [-c + k * s, ch + k * sh, sh - s + k * (ch - c)],
        ]
    )
    return np.linalg.det(np.moveaxis(m, (0, 1), (-2, -1)))


def _roots_scan(mu_h, mu_t, n, lam_max=12.0):
    grid = np.linspace(1e-3, lam_max, 20001)
    vals = _det_trig(grid, mu_h, mu_t)
    idx = np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0][:n]
    return np.array([scipy.optimize.brentq(_det_trig, grid[i], grid[i + 1], args=(mu_h, mu_t), xtol=1e-14) for i in idx])


def _fe_model(p, n_el=60):
    """Hermite-cubic FE beam pinned at x=0 with hub inertia on the root rotation and tip mass."""
    L, EI, rho = p["length"], p["EI"], p["rho"]
    h = L / n_el
    ke = EI / h**3 * np.array(
        [[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h], [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]]
    )
    me = rho * h / 420 * np.array(
        [
            [156, 22 * h, 54, -13 * h],
            [22 * h, 4 * h * h, 13 * h, -3 * h * h],
            [54, 13 * h, 156, -22 * h],
            [-13 * h, -3 * h * h, -22 * h, 4 * h * h],
        ]
    )
    nd = 2 * (n_el + 1)
    K, M = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(n_el):
        sl = slice(2 * e, 2 * e + 4)
        K[sl, sl] += ke
        M[sl, sl] += me
    M[1, 1] += p["hub_inertia"]
    M[-2, -2] += p["tip_mass"]
    keep = np.arange(1, nd)  # w(0) = 0 (pin)
    return K[np.ix_(keep, keep)], M[np.ix_(keep, keep)]


# ---- frequencies ---------------------------------------------------------------------


def test_roots_are_zeros_of_frequency_equation_and_match_scan():
    pf = _float(PC)
    mu_h, mu_t = pf["hub_inertia"] / (pf["rho"] * pf["length"] ** 3), pf["tip_mass"] / (pf["rho"] * pf["length"])
    modes = modal_analysis(PC, 3)
    lam = np.asarray(modes.lam)
    # Determinant at the roots vs its typical size between roots.
    scale = np.max(np.abs(jax.vmap(frequency_determinant, (0, None, None))(jnp.linspace(0.5, 11, 50), mu_h, mu_t)))
    for x in lam:
        assert abs(float(frequency_determinant(x, mu_h, mu_t))) < 1e-12 * scale
        assert abs(_det_trig(x, mu_h, mu_t)) < 1e-9 * abs(_det_trig(x + 1e-3, mu_h, mu_t))
    ref = _roots_scan(mu_h, mu_t, 3)
    np.testing.assert_allclose(lam, ref, rtol=1e-11)
    np.testing.assert_allclose(modes.omega, ref**2 * np.sqrt(pf["EI"] / (pf["rho"] * pf["length"] ** 4)), rtol=1e-11)


@pytest.mark.parametrize("formulation", ["coupled", "pinned"])
def test_frequencies_match_finite_element_beam(formulation):
    p = P.replace(formulation=formulation)
    pf = _float(p)
    if formulation == "pinned":  # the hub's inertia is not in the flexible modes: FE beam on a bare pin
        pf["hub_inertia"] = 0.0
    K, M = _fe_model(pf)
    w2 = scipy.linalg.eigh(K, M, eigvals_only=True)
    omega_fe = np.sqrt(np.abs(w2[:4]))
    assert omega_fe[0] < 1e-3  # rigid mode
    modes = modal_analysis(p, 3)
    # consistent-mass FE converges from above as h^4; measured with 60 elements:
    # rel. error on the third mode 1.4e-7 (coupled) and 4.3e-7 (pinned), less on the others
    assert np.all(omega_fe[1:] >= np.asarray(modes.omega) * (1 - 1e-12))
    np.testing.assert_allclose(modes.omega, omega_fe[1:], rtol=3e-7 if formulation == "coupled" else 6e-7)


@pytest.mark.parametrize("tip_mass", [0.0, 2.453e-2, 0.5])
def test_infinite_hub_inertia_gives_clamped_free_with_tip_mass(tip_mass):
    p = PC.replace(hub_inertia=1e9, tip_mass=tip_mass)
    mu = tip_mass / float(P.rho * P.length)

    def f(lam):  # clamped-free beam with tip mass (standard closed form)
        return 1 + np.cos(lam) * np.cosh(lam) + mu * lam * (np.cos(lam) * np.sinh(lam) - np.sin(lam) * np.cosh(lam))

    grid = np.linspace(0.1, 10, 5000)
    v = f(grid)
    idx = np.nonzero(np.sign(v[:-1]) != np.sign(v[1:]))[0][:3]
    ref = [scipy.optimize.brentq(f, grid[i], grid[i + 1], xtol=1e-14) for i in idx]
    np.testing.assert_allclose(modal_analysis(p, 3).lam, ref, rtol=1e-8)
    if tip_mass == 0.0:
        np.testing.assert_allclose(ref, [1.8751041, 4.6940911, 7.8547574], atol=1e-6)


def test_zero_hub_and_tip_gives_pinned_free():
    # pinned-free: tan(lam) = tanh(lam)
    ref = [scipy.optimize.brentq(lambda x: np.tan(x) - np.tanh(x), (k + 0.25) * np.pi - 0.1, (k + 0.25) * np.pi + 0.01) for k in (1, 2, 3)]
    np.testing.assert_allclose(modal_analysis(PC.replace(hub_inertia=0.0, tip_mass=0.0), 3).lam, ref, rtol=1e-10)
    np.testing.assert_allclose(modal_analysis(P.replace(tip_mass=0.0), 3).lam, ref, rtol=1e-10)  # any hub_inertia


def _pinned_tip_mass_det(lam, mu_t):
    """Pinned-free beam with tip mass, phi = a sin(lam xi) + c sinh(lam xi) (so phi(0) = phi_xx(0) = 0).

    Rows: phi_xx(1) = 0 and phi_xxx(1) + mu_t lam^4 phi(1) = 0 (tip shear = tip mass
    inertia), each divided by a power of lam; the determinant is divided by cosh(lam).
    """
    s, c, sh, ch = np.sin(lam), np.cos(lam), np.sinh(lam), np.cosh(lam)
    m = np.array([[-s, sh], [-c + mu_t * lam * s, ch + mu_t * lam * sh]])
    return np.linalg.det(m) / ch


def _pinned_tip_mass_roots(mu_t, n=3):
    grid = np.linspace(0.5, 14.0, 27001)
    vals = np.array([_pinned_tip_mass_det(x, mu_t) for x in grid])
    idx = np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0][:n]
    return np.array([scipy.optimize.brentq(_pinned_tip_mass_det, grid[i], grid[i + 1], args=(mu_t,), xtol=1e-14) for i in idx])


def _clamped_tip_mass_roots(mu, n=3):
    def f(lam):  # clamped-free beam with tip mass, scaled by cosh
        return (1 + np.cos(lam) * np.cosh(lam) + mu * lam * (np.cos(lam) * np.sinh(lam) - np.sin(lam) * np.cosh(lam))) / np.cosh(lam)

    grid = np.linspace(0.1, 12.0, 12001)
    v = f(grid)
    idx = np.nonzero(np.sign(v[:-1]) != np.sign(v[1:]))[0][:n]
    return np.array([scipy.optimize.brentq(f, grid[i], grid[i + 1], xtol=1e-14) for i in idx])


@pytest.mark.parametrize("tip_mass", [0.0, 2.453e-2, 0.5])
def test_pinned_frequencies_are_pinned_free_tip_mass_roots_for_any_hub_inertia(tip_mass):
    pf = _float(P)
    mu_t = tip_mass / (pf["rho"] * pf["length"])
    ref = _pinned_tip_mass_roots(mu_t)
    scale = np.sqrt(pf["EI"] / (pf["rho"] * pf["length"] ** 4))
    for hub_inertia in (0.0, 3.2063e-4, 1e-2, 10.0):
        modes = modal_analysis(P.replace(tip_mass=tip_mass, hub_inertia=hub_inertia), 3)
        np.testing.assert_allclose(modes.lam, ref, rtol=1e-10)
        np.testing.assert_allclose(modes.omega, ref**2 * scale, rtol=1e-10)
        np.testing.assert_allclose(modes.J_total, hub_inertia + pf["rho"] * pf["length"] ** 3 / 3 + tip_mass * pf["length"] ** 2)
    if tip_mass == 2.453e-2:  # the published beam: 15.88, 55.30, 120.00 rad/s
        np.testing.assert_allclose(ref**2 * scale, [15.8806, 55.3005, 120.0018], rtol=2e-5)
    # the flexible frequencies carry no gradient in hub_inertia
    g = jax.grad(lambda j: jnp.sum(modal_analysis(P.replace(tip_mass=tip_mass, hub_inertia=j), 3).omega))(jnp.asarray(3.2063e-4))
    assert float(g) == 0.0


def test_coupled_tends_to_pinned_as_hub_inertia_vanishes_and_to_clamped_as_it_grows():
    pf = _float(PC)
    mu_t = pf["tip_mass"] / (pf["rho"] * pf["length"])
    pinned, clamped = _pinned_tip_mass_roots(mu_t), _clamped_tip_mass_roots(mu_t)
    hub = np.array([1e-10, 1e-8, 1e-6, 1e-4, 1e-2, 1.0, 1e2, 1e4, 1e6])
    lam = np.array([np.asarray(modal_analysis(PC.replace(hub_inertia=j), 3).lam) for j in hub])
    assert np.all(np.diff(lam, axis=0) <= 1e-12)  # more hub inertia, lower flexible roots
    assert np.all(lam <= pinned * (1 + 1e-12)) and np.all(lam >= clamped * (1 - 1e-12))
    err_pinned = np.max(np.abs(lam / pinned - 1), axis=1)
    err_clamped = np.max(np.abs(lam / clamped - 1), axis=1)
    assert np.all(np.diff(err_pinned) > 0) and np.all(np.diff(err_clamped) < 0)
    assert err_pinned[0] < 1e-6 and err_clamped[-1] < 1e-5, (err_pinned, err_clamped)
    # the published hub (mu_h = 3.3e-3) sits well between: 15.31, 47.24, 87.00 rad/s
    np.testing.assert_allclose(modal_analysis(PC, 3).omega, [15.3086, 47.2393, 86.9955], rtol=2e-5)


# ---- modes -------------------------------------------------------------------------------


@pytest.mark.parametrize("formulation", ["coupled", "pinned"])
def test_mode_orthogonality_and_normalisation(formulation):
    p = P.replace(formulation=formulation)
    pf = _float(p)
    modes = modal_analysis(p, 3)
    J_flex = pf["hub_inertia"] if formulation == "coupled" else 0.0  # pinned: the hub's inertia is in the rigid mode only
    L = pf["length"]
    slopes0 = [1.0] + list(np.asarray(modes.dphi_root))
    tips = [L] + list(np.asarray(modes.phi_tip))
    # dense-sample the shapes once, integrate with scipy's Simpson on a fine grid
    xs = np.linspace(0, L, 4001)
    shapes = np.vstack([xs, np.asarray(mode_shape(p, modes, jnp.asarray(xs)))])
    gm = np.zeros((4, 4))
    for a in range(4):
        for b in range(4):
            gm[a, b] = (
                J_flex * slopes0[a] * slopes0[b]
                + pf["rho"] * scipy.integrate.simpson(shapes[a] * shapes[b], x=xs)
                + pf["tip_mass"] * tips[a] * tips[b]
            )
    expect = np.diag([float(modes.J_total) - pf["hub_inertia"] + J_flex, 1, 1, 1])
    np.testing.assert_allclose(gm, expect, atol=1e-9)
    np.testing.assert_allclose(shapes[1:, -1], tips[1:], rtol=1e-12)


@pytest.mark.parametrize("formulation", ["coupled", "pinned"])
def test_mode_shape_derivatives_and_boundary_conditions(formulation):
    P = PC.replace(formulation=formulation)  # noqa: N806
    pf = _float(P)
    pf["gauge_x"] = float(P.gauge_x)
    J_flex = pf["hub_inertia"] if formulation == "coupled" else 0.0
    modes = modal_analysis(P, 3)
    L, EI, h = pf["length"], pf["EI"], 1e-4
    xs = jnp.linspace(0.1, 0.9, 9)
    for d in (1, 2, 3):
        fd = (mode_shape(P, modes, xs + h, d - 1) - mode_shape(P, modes, xs - h, d - 1)) / (2 * h)
        np.testing.assert_allclose(mode_shape(P, modes, xs, d), fd, rtol=1e-6, atol=1e-6)
    w2 = np.asarray(modes.omega) ** 2
    at = lambda x, d: np.asarray(mode_shape(P, modes, jnp.array([x]), d))[:, 0]  # noqa: E731
    np.testing.assert_allclose(at(0.0, 0), 0.0, atol=1e-12)
    np.testing.assert_allclose(EI * at(0.0, 2), -J_flex * w2 * at(0.0, 1), rtol=1e-9, atol=1e-9 * EI)
    np.testing.assert_allclose(at(L, 2), 0.0, atol=1e-9)
    np.testing.assert_allclose(EI * at(L, 3), -pf["tip_mass"] * w2 * at(L, 0), rtol=1e-9)
    np.testing.assert_allclose(at(0.0, 1), modes.dphi_root, rtol=1e-12)
    np.testing.assert_allclose(at(0.0, 2), modes.ddphi_root, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(at(pf["gauge_x"], 2), modes.ddphi_gauge, rtol=1e-12)


def test_mass_normalised_modes_match_finite_element_eigenvectors():
    pf = _float(PC)
    K, M = _fe_model(pf)
    w2, V = scipy.linalg.eigh(K, M)  # eigh normalises V^T M V = I
    modes = modal_analysis(PC, 3)
    for i in range(3):
        v = V[:, i + 1]
        v = v * np.sign(v[-2])  # same sign rule: phi(L) > 0
        np.testing.assert_allclose(v[-2], modes.phi_tip[i], rtol=1e-6)  # tip displacement
        np.testing.assert_allclose(v[0], modes.dphi_root[i], rtol=1e-6)  # root rotation
    # rigid mode: x / sqrt(J_total)
    v0 = V[:, 0] * np.sign(V[-2, 0])
    np.testing.assert_allclose(v0[-2], pf["length"] / np.sqrt(float(modes.J_total)), rtol=1e-8)


# ---- state space and plant -------------------------------------------------------------


def test_state_space_structure():
    A, B, C, G, Cs = linear_system(P, 3)
    modes = modal_analysis(P, 3)
    assert A.shape == (8, 8) and B.shape == (8, 1) and C.shape == G.shape == Cs.shape == (1, 8)
    ev = np.sort_complex(np.linalg.eigvals(np.asarray(A)))
    w, z = np.asarray(modes.omega), float(P.zeta)
    expect = np.concatenate([[0, 0], -z * w + 1j * w * np.sqrt(1 - z * z), -z * w - 1j * w * np.sqrt(1 - z * z)])
    np.testing.assert_allclose(ev, np.sort_complex(expect), atol=1e-8)
    # static check: tip C row is L theta + phi(L) q; strain row is (h/2) phi''(0)
    np.testing.assert_allclose(C[0, 2::2], modes.phi_tip)
    np.testing.assert_allclose(Cs[0, 2::2], 0.5 * float(P.thickness) * np.asarray(modes.ddphi_gauge))
    curv = np.asarray(mode_shape(P, modes, jnp.array([float(P.gauge_x)]), 2))[:, 0]
    np.testing.assert_allclose(Cs[0, 2::2], 0.5 * float(P.thickness) * curv, rtol=1e-12)
    assert np.all(np.abs(curv) > 1.0)  # off the pin the gauge sees every mode (on it, pinned: 0)
    np.testing.assert_allclose(B[1, 0], 1.0 / float(modes.J_total))
    np.testing.assert_allclose(G[0, 1::2], C[0, 0::2])


def _rollout(plant, params, us, x0=None):
    st = plant.init(params, jax.random.PRNGKey(0), x0=x0)

    def body(s, u):
        s = plant.step(params, s, u)
        return s, s.x

    return jax.lax.scan(body, st, us)[1]


def test_rollout_matches_solve_ivp():
    plant = ModalBeamPlant()
    A, B, *_ = [np.asarray(m) for m in linear_system(P, 3)]
    dt, n = plant.control_dt, 150
    t = np.arange(n) * dt
    us = (1e-3 * (t < 0.1) + 5e-4 * np.sin(40 * t))[:, None]
    x0 = np.zeros(8)
    x0[2] = 0.15  # first mode excited (the published initial condition)
    roll = jax.jit(lambda u: _rollout(plant, P, u, jnp.asarray(x0)), compiler_options=FUSION_ON)
    xs = np.asarray(roll(jnp.asarray(us)))
    ref, x = [], x0
    for k in range(n):
        sol = scipy.integrate.solve_ivp(lambda _, y: A @ y + B[:, 0] * us[k, 0], (0, dt), x, method="DOP853", rtol=1e-13, atol=1e-15)
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    err = np.max(np.abs(xs - ref)) / np.max(np.abs(ref))
    assert err < 1e-8, err


def test_observe_consistent_with_rows():
    plant = ModalBeamPlant()
    x = jnp.asarray(np.random.default_rng(0).normal(size=8))
    st = plant.init(P, None, x0=x)
    y = plant.observe(P, st)
    _, _, C, G, Cs = linear_system(P, 3)
    H, Hd = hub_rows(P, 3)
    modes = modal_analysis(P, 3)
    np.testing.assert_allclose(y["tip"], float(P.length) * x[0] + jnp.dot(modes.phi_tip, x[2::2]))
    np.testing.assert_allclose(y["hub_angle"], x[0] + jnp.dot(modes.dphi_root, x[2::2]))
    np.testing.assert_allclose(y["hub_rate"], x[1] + jnp.dot(modes.dphi_root, x[3::2]))
    np.testing.assert_allclose(y["strain"], (Cs @ x)[0])
    np.testing.assert_allclose(y["tip_vel"], (G @ x)[0])


@pytest.mark.parametrize("formulation", ["pinned", "coupled"])
def test_gradients_match_central_differences(formulation):
    plant = ModalBeamPlant()
    n = 100
    us = jnp.asarray(1e-3 * np.random.default_rng(1).normal(size=(n, 1)))

    def loss(tip_mass, hub_inertia, us):
        p = P.replace(tip_mass=tip_mass, hub_inertia=hub_inertia, formulation=formulation)
        xs = _rollout(plant, p, us)
        _, _, C, _, Cs = linear_system(p, 3)
        return jnp.sum((xs @ C[0]) ** 2) + 1e6 * jnp.sum((xs @ Cs[0]) ** 2)

    f = jax.jit(loss, compiler_options=FUSION_ON)
    g = jax.jit(jax.grad(loss, argnums=(0, 1, 2)), compiler_options=FUSION_ON)
    m0, j0 = jnp.asarray(2.453e-2), jnp.asarray(3.2063e-4)
    gm, gj, gu = g(m0, j0, us)
    for val, grad, which in ((m0, gm, 0), (j0, gj, 1)):
        eps = 1e-5 * float(val)
        args_p = [m0, j0]
        args_m = [m0, j0]
        args_p[which] = val + eps
        args_m[which] = val - eps
        fd = (f(*args_p, us) - f(*args_m, us)) / (2 * eps)
        assert abs(float(grad) - float(fd)) < 1e-5 * abs(float(fd)), (which, grad, fd)
    direction = jnp.asarray(np.random.default_rng(2).normal(size=(n, 1)))
    eps = 1e-6
    fd = (f(m0, j0, us + eps * direction) - f(m0, j0, us - eps * direction)) / (2 * eps)
    assert abs(float(jnp.sum(gu * direction)) - float(fd)) < 1e-6 * abs(float(fd))
    for k in (0, 37, 99):
        e = jnp.zeros_like(us).at[k, 0].set(eps)
        fd = (f(m0, j0, us + e) - f(m0, j0, us - e)) / (2 * eps)
        assert abs(float(gu[k, 0]) - float(fd)) < 1e-5 * abs(float(fd)) + 1e-12


def test_vmap_over_params():
    mt = jnp.array([0.0, 0.02453, 0.1])
    om = jax.vmap(lambda m: modal_analysis(P.replace(tip_mass=m), 3).omega)(mt)
    for i, m in enumerate(mt):
        np.testing.assert_allclose(om[i], modal_analysis(P.replace(tip_mass=m), 3).omega, rtol=1e-12)
    assert np.all(np.diff(np.asarray(om[:, 0])) < 0)  # more tip mass, lower first mode


def test_bad_input_raises():
    with pytest.raises(ValueError, match="n_modes"):
        ModalBeamPlant(n_modes=0)
    with pytest.raises(ValueError, match="control_dt"):
        ModalBeamPlant(control_dt=-1.0)
    with pytest.raises(ValueError, match="integrator"):
        ModalBeamPlant(integrator="euler")
    plant = ModalBeamPlant()
    with pytest.raises(ValueError, match="length"):
        plant.init(P.replace(length=0.0), None)
    with pytest.raises(ValueError, match="tip_mass"):
        plant.init(P.replace(tip_mass=-1.0), None)
    with pytest.raises(ValueError, match="x0"):
        plant.init(P, None, x0=jnp.zeros(3))
    with pytest.raises(ValueError, match="formulation"):
        modal_analysis(P.replace(formulation="clamped"), 3)
    with pytest.raises(ValueError, match="gauge_x"):
        plant.init(P.replace(gauge_x=2.0), None)
