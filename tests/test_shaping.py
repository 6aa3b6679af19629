"""Input shapers: design properties, the residual-vibration formula against
simulated oscillators (analytic step responses and an exact ZOH simulation
checked against scipy), multi-mode shaping, sampled shaping, gradients against
central differences, and the robustness plot."""

import math

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest
import scipy.signal

from flexjax.control import references as R
from flexjax.control import shaping as S

W3 = 2.0 * math.pi * 3.0  # the arm's first bending mode, rad/s (the two-link arm, docs/physics.md)
DT = 0.002  # the paper's control period, s


# ----------------------------------------------------------------- independent refs


def _step_response(t, w, z):
    """Textbook unit-step response of w^2 / (s^2 + 2 z w s + w^2)."""
    t = np.asarray(t, float)
    wd = w * math.sqrt(1.0 - z * z)
    y = 1.0 - np.exp(-z * w * t) * (np.cos(wd * t) + z / math.sqrt(1.0 - z * z) * np.sin(wd * t))
    return np.where(t >= 0.0, y, 0.0)


def _residual_amplitudes(t, e, modes):
    """Least-squares amplitudes of damped sinusoids exp(-z w t)(a cos + b sin) in e(t)."""
    cols = []
    for w, z in modes:
        wd = w * math.sqrt(1.0 - z * z)
        env = np.exp(-z * w * t)
        cols += [env * np.cos(wd * t), env * np.sin(wd * t)]
    coef, *_ = np.linalg.lstsq(np.stack(cols, axis=1), e, rcond=None)
    fit_err = np.max(np.abs(np.stack(cols, axis=1) @ coef - e))
    return np.hypot(coef[0::2], coef[1::2]), fit_err


def _oscillator_zoh(w, z, dt):
    """Exact ZOH discretisation (scipy) of x'' + 2 z w x' + w^2 x = w^2 u, output x."""
    a = np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
    b = np.array([[0.0], [w * w]])
    c = np.array([[1.0, 0.0]])
    ad, bd, cd, _, _ = scipy.signal.cont2discrete((a, b, c, np.zeros((1, 1))), dt, "zoh")
    return ad, bd, cd


def _simulate(ad, bd, cd, u):
    """JAX rollout of the discrete oscillator from rest: y[n] for input u[n] held over step n."""
    ad, bd, cd = map(jnp.asarray, (ad, bd, cd))

    def body(x, un):
        return ad @ x + bd[:, 0] * un, (cd @ x)[0]

    _, y = jax.lax.scan(body, jnp.zeros(2), u)
    return y


# ------------------------------------------------------------------------- designs


@pytest.mark.parametrize("design", [S.zv, S.zvd, S.ei])
@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2])
def test_amplitudes_sum_to_one_times_ascending(design, zeta):
    sh = design(W3, zeta)
    a, t = np.asarray(sh.amplitudes), np.asarray(sh.times)
    np.testing.assert_allclose(a.sum(), 1.0, rtol=0, atol=1e-14)
    assert np.all(a > 0) and t[0] == 0.0 and np.all(np.diff(t) > 0)
    t_d = 2 * math.pi / (W3 * math.sqrt(1 - zeta**2))
    np.testing.assert_allclose(t[-1], t_d if design is not S.zv else t_d / 2, rtol=1e-14)


def test_undamped_zv_zvd_closed_form_curves():
    # Undamped: V_ZV(r) = |cos(pi r / 2)|, V_ZVD(r) = cos^2(pi r / 2), r = omega / omega_n.
    r = np.linspace(0.3, 1.7, 141)
    vz = S.robustness_curve(S.zv(W3, 0.0), W3, 0.0, r)
    vzd = S.robustness_curve(S.zvd(W3, 0.0), W3, 0.0, r)
    np.testing.assert_allclose(np.asarray(vz), np.abs(np.cos(np.pi * r / 2)), atol=1e-13)
    np.testing.assert_allclose(np.asarray(vzd), np.cos(np.pi * r / 2) ** 2, atol=1e-13)


@pytest.mark.parametrize("zeta", [0.0, 0.02, 0.1, 0.3])
def test_zv_zvd_zero_at_design_and_zvd_zero_derivative(zeta):
    for design in (S.zv, S.zvd):
        assert float(S.residual_vibration(design(W3, zeta), W3, zeta)) < 1e-14
    # ZVD's defining property: d(V^2)/d omega = 0 at the design frequency; ZV has a slope.
    dv2 = lambda sh: jax.grad(lambda w: S.residual_vibration(sh, w, zeta) ** 2)(W3 * 1.0)  # noqa: E731
    assert abs(float(dv2(S.zvd(W3, zeta)))) < 1e-14
    w = jnp.asarray(W3 * 1.01)
    assert float(jax.grad(lambda x: S.residual_vibration(S.zv(W3, zeta), x, zeta))(w)) > 1e-3


@pytest.mark.parametrize("ratio", [0.8, 1.0, 1.15])
@pytest.mark.parametrize("design", [S.zv, S.zvd, S.ei])
def test_residual_vibration_formula_matches_analytic_superposition(design, ratio):
    zeta = 0.05
    sh = design(W3, zeta)
    w = ratio * W3
    t_n = float(sh.times[-1])
    t = np.linspace(t_n + 1e-3, t_n + 3.0, 3000)
    shaped = sum(float(a) * _step_response(t - float(ti), w, zeta) for a, ti in zip(sh.amplitudes, sh.times))
    amp_s, err_s = _residual_amplitudes(t, shaped - 1.0, [(w, zeta)])
    # The standard V compares with an unshaped step given at the last impulse time.
    amp_u, err_u = _residual_amplitudes(t, _step_response(t - t_n, w, zeta) - 1.0, [(w, zeta)])
    assert err_s < 1e-12 and err_u < 1e-12
    np.testing.assert_allclose(amp_s[0] / amp_u[0], float(S.residual_vibration(sh, w, zeta)), atol=1e-11)


@pytest.mark.parametrize("zeta", [0.0, 0.02])
def test_zvd_flatter_than_zv_and_ei_widest(zeta):
    r = np.linspace(0.5, 1.5, 10001)
    curves = {n: np.asarray(S.robustness_curve(f(W3, zeta), W3, zeta, r)) for n, f in
              (("zv", S.zv), ("zvd", S.zvd), ("ei", S.ei))}
    width = {n: S.insensitivity(r, v, 0.05) for n, v in curves.items()}
    # Measured: zeta=0: 0.064 / 0.287 / 0.397; zeta=0.02: 0.066 / 0.297 / 0.411.
    assert 0.05 < width["zv"] < 0.08
    assert width["zvd"] > 3.5 * width["zv"]
    assert width["ei"] > 1.3 * width["zvd"]
    for ratio in (0.8, 1.2):
        v = {n: np.interp(ratio, r, c) for n, c in curves.items()}
        assert v["zvd"] < v["zv"] / 3.0  # about 0.09 vs 0.30
        assert v["ei"] < v["zvd"]


@pytest.mark.parametrize("zeta", [0.0, 0.02, 0.1, 0.2])
def test_ei_hump_at_design_and_two_zeros(zeta):
    tol = 0.05
    sh = S.ei(W3, zeta, tol)
    # Published curve fits: V at the design frequency is the tolerance (hump),
    # not zero, to within the fit's accuracy (measured |dev| <= 1.3e-3 here).
    assert abs(float(S.residual_vibration(sh, W3, zeta)) - tol) < 2.5e-3
    r = np.linspace(0.7, 1.3, 6001)
    v = np.asarray(S.robustness_curve(sh, W3, zeta, r))
    left, right = (r > 0.75) & (r < 0.97), (r > 1.03) & (r < 1.25)
    assert v[left].min() < 2e-3 and v[right].min() < 2e-3
    assert v[(r > 0.97) & (r < 1.03)].min() > 0.04  # no zero in between: a hump


def test_ei_undamped_fit_close_to_exact_undamped_ei():
    tol = 0.05
    sh = S.ei(W3, 0.0, tol)
    exact = np.array([(1 + tol) / 4, (1 - tol) / 2, (1 + tol) / 4])
    np.testing.assert_allclose(np.asarray(sh.amplitudes), exact, atol=1e-3)  # measured 6.1e-4
    t = 2 * math.pi / W3
    np.testing.assert_allclose(np.asarray(sh.times), [0.0, t / 2, t], atol=2e-4 * t)
    # The exact undamped EI reaches V = tol at the design frequency (analytic: |1 - 4 A1|).
    v_exact = S.residual_vibration(S.Shaper(jnp.asarray(exact), jnp.array([0.0, t / 2, t])), W3, 0.0)
    np.testing.assert_allclose(float(v_exact), tol, rtol=1e-12)


# ---------------------------------------------- acceptance: simulated oscillator


def test_shaped_step_residual_at_most_5_percent_of_unshaped():
    zeta, t0, n = 0.02, 0.1, 1500
    ad, bd, cd = _oscillator_zoh(W3, zeta, DT)
    t = np.arange(n) * DT
    u = R.sample(lambda s: R.step(s, 1.0, t0), DT, n)
    y_u = _simulate(ad, bd, cd, u)
    # The JAX rollout is the scipy discrete system.
    _, y_sp, _ = scipy.signal.dlsim((ad, bd, cd, np.zeros((1, 1)), DT), np.asarray(u))
    np.testing.assert_allclose(np.asarray(y_u), y_sp[:, 0], atol=1e-12)

    ratios = {}
    for name, design in (("zv", S.zv), ("zvd", S.zvd), ("ei", S.ei)):
        sh = design(W3, zeta)
        y_s = _simulate(ad, bd, cd, S.shape_sampled(sh, u, DT))
        after = t > t0 + float(sh.times[-1]) + 2 * DT
        amp_s, _ = _residual_amplitudes(t[after], np.asarray(y_s)[after] - 1.0, [(W3, zeta)])
        amp_u, _ = _residual_amplitudes(t[after], np.asarray(y_u)[after] - 1.0, [(W3, zeta)])
        ratios[name] = amp_s[0] / amp_u[0]
        # The sampled pipeline reproduces the continuous-time formula (V is
        # relative to an unshaped step at t0 + t_n; this ratio is relative to
        # one at t0, hence the decay factor).
        v = float(S.residual_vibration(sh, W3, zeta)) * math.exp(zeta * W3 * float(sh.times[-1]))
        assert abs(ratios[name] - v) < 3e-3
    # Issue acceptance criterion (measured: zv 8.3e-5, zvd 4.6e-5).
    assert ratios["zv"] <= 0.05 and ratios["zvd"] <= 0.05
    # EI is designed to leave V_tol at the design point (relative to an
    # unshaped step at t0 + t_n): measured 0.0496.
    t_n = float(S.ei(W3, zeta).times[-1])
    assert abs(ratios["ei"] * math.exp(-zeta * W3 * t_n) - 0.05) < 3e-3


@pytest.mark.parametrize("ratio", [0.8, 1.2])
def test_simulated_frequency_error_zvd_beats_zv(ratio):
    zeta, t0, n = 0.02, 0.05, 1500
    w_true = ratio * W3
    ad, bd, cd = _oscillator_zoh(w_true, zeta, DT)
    t = np.arange(n) * DT
    u = R.sample(lambda s: R.step(s, 1.0, t0), DT, n)
    res = {}
    for name, design in (("none", None), ("zv", S.zv), ("zvd", S.zvd)):
        uu = u if design is None else S.shape_sampled(design(W3, zeta), u, DT)
        y = np.asarray(_simulate(ad, bd, cd, uu))
        after = t > 0.5
        res[name] = _residual_amplitudes(t[after], y[after] - 1.0, [(w_true, zeta)])[0][0]
        if design is not None:
            sh = design(W3, zeta)
            decay = math.exp(zeta * w_true * float(sh.times[-1]))
            expect = float(S.residual_vibration(sh, w_true, zeta)) * decay
            assert abs(res[name] / res["none"] - expect) < 3e-3
    assert res["zvd"] < res["zv"] / 3.0


# ---------------------------------------------------------------------- multi-mode


def test_convolved_shaper_cancels_two_modes():
    zeta = 0.02
    w1, w2 = W3, 2 * math.pi * 10.0
    sh = S.convolve(S.zv(w1, zeta), S.zvd(w2, zeta))
    a, tt = np.asarray(sh.amplitudes), np.asarray(sh.times)
    assert a.shape == (6,) and np.all(np.diff(tt) >= 0)
    np.testing.assert_allclose(a.sum(), 1.0, atol=1e-14)
    # V of a convolution is the product of the V's, at any frequency.
    for w in (5.0, w1, 40.0, w2, 90.0):
        np.testing.assert_allclose(
            float(S.residual_vibration(sh, w, zeta)),
            float(S.residual_vibration(S.zv(w1, zeta), w, zeta))
            * float(S.residual_vibration(S.zvd(w2, zeta), w, zeta)),
            atol=1e-14,
        )
    # Two-mode plant (0.7 of mode 1 + 0.3 of mode 2), analytic step responses.
    plant = lambda s: 0.7 * _step_response(s, w1, zeta) + 0.3 * _step_response(s, w2, zeta)  # noqa: E731
    t = np.linspace(tt[-1] + 1e-3, tt[-1] + 2.0, 4000)

    def residual(shaper):
        y = sum(float(ai) * plant(t - float(ti)) for ai, ti in zip(shaper.amplitudes, shaper.times))
        return _residual_amplitudes(t, y - 1.0, [(w1, zeta), (w2, zeta)])[0]

    unshaped = _residual_amplitudes(t, plant(t) - 1.0, [(w1, zeta), (w2, zeta)])[0]
    both = residual(sh) / unshaped
    one = residual(S.zv(w1, zeta)) / unshaped
    assert np.all(both < 1e-10)
    assert one[0] < 1e-10 and one[1] > 0.5  # a single-mode shaper leaves mode 2 ringing


# ------------------------------------------------------------- applying a shaper


def test_apply_shaper_and_shape_sampled_agree():
    sh = S.zvd(W3, 0.05)
    ref = lambda s: R.min_jerk(s, jnp.array([0.0, 0.1]), jnp.array([0.5, -0.3]), 0.1, 0.6)  # noqa: E731
    n = 600
    cont = R.sample(S.apply_shaper(sh, ref), DT, n)
    disc = S.shape_sampled(sh, R.sample(ref, DT, n), DT, pad="hold")
    assert cont.shape == disc.shape == (n, 2)
    # Linear interpolation error <= dt^2 / 8 * max|acc| (about 3.7 rad/s^2 here).
    np.testing.assert_allclose(np.asarray(disc), np.asarray(cont), atol=DT**2 / 8 * 4.0)
    # Exact superposition for a step (independent: numpy).
    t = np.linspace(0.0, 1.0, 37)
    got = S.apply_shaper(sh, lambda s: R.step(s, 2.0, 0.05))(t)
    expect = sum(2.0 * float(a) * (t - float(ti) >= 0.05) for a, ti in zip(sh.amplitudes, sh.times))
    np.testing.assert_allclose(np.asarray(got), expect, atol=1e-14)


def test_shape_sampled_grid_aligned_delays_and_padding():
    x = np.cos(np.arange(50) * 0.3) + 2.0
    sh = S.Shaper(jnp.array([0.25, 0.75]), jnp.array([0.0, 3 * DT]))
    y0 = np.asarray(S.shape_sampled(sh, x, DT))
    yh = np.asarray(S.shape_sampled(sh, x, DT, pad="hold"))
    shifted_zero = np.concatenate([np.zeros(3), x[:-3]])
    shifted_hold = np.concatenate([np.full(3, x[0]), x[:-3]])
    np.testing.assert_allclose(y0, 0.25 * x + 0.75 * shifted_zero, atol=1e-14)
    np.testing.assert_allclose(yh, 0.25 * x + 0.75 * shifted_hold, atol=1e-14)
    with pytest.raises(ValueError, match="pad"):
        S.shape_sampled(sh, x, DT, pad="edge")
    with pytest.raises(ValueError, match="dt"):
        S.shape_sampled(sh, x, -DT)


# ------------------------------------------------------------------------- gradients


def test_residual_vibration_cost_gradients_match_fd():
    """d/d(rise, width, omega_n, zeta) of a rollout cost: both shaping paths."""
    zeta_p, n = 0.02, 1250
    ad, bd, cd = _oscillator_zoh(W3, zeta_p, DT)
    after = np.arange(n) * DT > 1.3  # every move (incl. perturbations) is over by then

    def cost(p, sampled):
        rise, width, omega_n, zeta = p
        sh = S.zv(omega_n, zeta)
        trap = lambda s: R.trapezoid(s, 1.0, rise, width, 0.2, delay=0.05)  # noqa: E731
        if sampled:
            u = S.shape_sampled(sh, R.sample(trap, DT, n), DT)
        else:
            u = R.sample(S.apply_shaper(sh, trap), DT, n)
        y = _simulate(ad, bd, cd, u)
        return jnp.sum(jnp.where(after, y, 0.0) ** 2)

    # Corners and impulse delays sit away from grid points (no kinks within h).
    p0 = np.array([0.3137, 0.4221, 1.1 * W3, 0.03])
    for sampled in (True, False):
        f = jax.jit(lambda p: cost(p, sampled))
        g, fd = _gradient_and_fd(f, p0)
        rel = np.abs(g - fd) / np.abs(fd)
        assert np.all(rel < 1e-4), (sampled, g, fd, rel)


def _gradient_and_fd(f, p0):
    """``jax.grad(f)`` at ``p0`` and central differences with a step of 1e-6 of each entry."""
    g = np.asarray(jax.grad(f)(jnp.asarray(p0)))
    fd = np.empty(len(p0))
    for k in range(len(p0)):
        e = np.zeros(len(p0))
        e[k] = h = 1e-6 * abs(p0[k])
        fd[k] = (float(f(p0 + e)) - float(f(p0 - e))) / (2 * h)
    return g, fd


def test_residual_vibration_gradients_match_fd():
    def v(p):
        omega_n, zeta_d, omega, zeta = p
        return S.residual_vibration(S.ei(omega_n, zeta_d), omega, zeta) + S.residual_vibration(
            S.zvd(omega_n, zeta_d), omega, zeta
        )

    p0 = np.array([W3, 0.04, 1.13 * W3, 0.06])
    g, fd = _gradient_and_fd(v, p0)
    assert np.all(np.abs(g - fd) <= 1e-6 * np.abs(fd)), (g, fd)
    # At an exact zero of V the gradient is defined (0), not NaN.
    g0 = jax.grad(lambda w: S.residual_vibration(S.zv(W3, 0.0), w, 0.0))(W3)
    assert np.isfinite(float(g0))


# ------------------------------------------------------------------------ validation


def test_design_input_checks():
    with pytest.raises(ValueError, match="omega_n"):
        S.zv(-1.0, 0.0)
    with pytest.raises(ValueError, match="zeta"):
        S.zvd(W3, 1.0)
    with pytest.raises(ValueError, match="zeta"):
        S.ei(W3, 0.4)
    with pytest.raises(ValueError, match="V"):
        S.ei(W3, 0.0, 0.2)
    # Under jit the designs trace without concrete checks.
    amps = jax.jit(lambda w, z: S.zvd(w, z).amplitudes)(W3, 0.1)
    np.testing.assert_allclose(np.asarray(amps), np.asarray(S.zvd(W3, 0.1).amplitudes), rtol=1e-15)


# ------------------------------------------------------------------------------ plot


def test_plot_robustness_writes_png(tmp_path):
    backend = matplotlib.get_backend()
    r = np.linspace(0.5, 1.5, 201)
    curves = {n: (r, S.robustness_curve(f(W3, 0.02), W3, 0.02, r)) for n, f in
              (("ZV", S.zv), ("ZVD", S.zvd), ("EI", S.ei))}
    path = S.plot_robustness(curves, str(tmp_path / "robust.png"))
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    img = matplotlib.image.imread(path)
    assert img.shape[:2] == (400, 600)
    assert matplotlib.get_backend() == backend
    with pytest.raises(ValueError, match="curves"):
        S.plot_robustness({}, str(tmp_path / "x.png"))
