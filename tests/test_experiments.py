"""Experiments (quick mode): metrics checked against independent computations."""

import json

import control
import numpy as np
import pytest
import scipy.integrate

from flexjax.cli import main as cli, experiments_registry as registry
from flexjax.plants import flexjoint as fj
from flexjax.plants import modal


@pytest.fixture(scope="module")
def modal_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("modal_lqr")
    return registry.run("modal_lqr", out, quick=True), out


@pytest.fixture(scope="module")
def fj_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("flexjoint")
    return registry.run("flexjoint_compare", out, quick=True), out


def _modal_matrices():
    prm = modal.ModalBeamParams()
    A, B, C, G, Cs = (np.asarray(m) for m in modal.linear_system(prm, 3))
    return A, B, C, G, Cs


@pytest.mark.xdist_group("modal_lqr_run")  # one worker builds the module fixture once
def test_modal_lqr_gains_and_eigs_match_python_control(modal_run):
    m, out = modal_run
    A, B, C, G, _ = _modal_matrices()
    Q = C.T @ C + 0.01 * G.T @ G
    for p in (0.1, 0.001):
        K, S, E = control.lqr(A, B, Q, p)
        reg = m["regulation"][f"lqr_p{p:g}"]
        np.testing.assert_allclose(reg["K"], K[0], rtol=1e-6, atol=1e-8)
        eig = np.array([complex(*v) for v in reg["closed_loop_eigs"]])
        np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(E), rtol=1e-6)
        x0 = np.asarray(m["x0"])
        # The sampled (2 ms) loop reaches nearly the continuous optimum x0' S x0.
        assert reg["cost_sim"] == pytest.approx(float(x0 @ S @ x0), rel=0.03)
        assert reg["sampled_spectral_radius"] < 1.0
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["regulation"]["lqr_p0.1"]["K"] == m["regulation"]["lqr_p0.1"]["K"]
    for f in ("regulation.png", "tracking.png", "observer.png", "timeseries.npz"):
        assert (out / f).stat().st_size > 0


@pytest.mark.xdist_group("modal_lqr_run")
def test_modal_lqr_beats_uncontrolled(modal_run):
    m, out = modal_run
    reg = m["regulation"]
    ts = np.load(out / "timeseries.npz")
    t = ts["t"]
    for name in ("lqr_p0.1", "lqr_p0.001"):
        # recomputed from the saved series, not taken from the metrics
        e_lqr = np.trapezoid(ts[f"{name}_tip"] ** 2, t)
        e_free = np.trapezoid(ts["uncontrolled_tip"] ** 2, t)
        assert e_lqr < 0.5 * e_free
        assert reg[name]["tip_vel_energy"] < 0.5 * reg["uncontrolled"]["tip_vel_energy"]
    # cheaper control (smaller p) uses more torque
    assert reg["lqr_p0.001"]["peak_torque"] > reg["lqr_p0.1"]["peak_torque"]


@pytest.mark.xdist_group("modal_lqr_run")
def test_modal_tracking_error_matches_continuous_solution(modal_run):
    """Riccati DE + s(t) backwards and the closed loop forwards with scipy (continuous time)."""
    m, _ = modal_run
    A, B, C, _, _ = _modal_matrices()
    n = A.shape[0]
    tr = m["tracking"]
    tf, R = tr["tf"], tr["p"]

    def r1(t):
        return 0.8 * t**2 if t < 0.5 else (0.4 - 0.8 * (1 - t) ** 2 if t < 1.0 else 0.4)

    G = B @ B.T / R

    def back(t, z):
        K = z[: n * n].reshape(n, n)
        s = z[n * n :]
        dK = -(A.T @ K + K @ A - K @ G @ K + C.T @ C)
        ds = -((A - G @ K).T @ s - C.T[:, 0] * r1(t))
        return np.concatenate([dK.ravel(), ds])

    sol_b = scipy.integrate.solve_ivp(back, (tf, 0.0), np.zeros(n * n + n), dense_output=True,
                                      rtol=1e-9, atol=1e-12, max_step=0.01)

    def fwd(t, x):
        z = sol_b.sol(t)
        K, s = z[: n * n].reshape(n, n), z[n * n :]
        u = -(B.T @ (K @ x + s)) / R
        return A @ x + B @ u

    t_eval = np.arange(0.0, tf, 0.002)
    sol_f = scipy.integrate.solve_ivp(fwd, (0.0, tf - 1e-9), np.zeros(n), t_eval=t_eval[t_eval < tf - 1e-9],
                                      rtol=1e-9, atol=1e-12, max_step=0.002)
    err = (C @ sol_f.y)[0] - np.array([r1(t) for t in sol_f.t])
    assert tr["max_abs_error"] == pytest.approx(np.max(np.abs(err)), rel=0.1)
    assert tr["rms_error"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=0.1)
    assert tr["max_abs_error"] < 0.1 * 0.4  # tracks the 0.4 m move within 10 %


@pytest.mark.xdist_group("modal_lqr_run")
def test_modal_observer_fast_and_close_to_full_state(modal_run):
    m, _ = modal_run
    A, *_ = _modal_matrices()
    obs = m["observer"]
    w_max = np.max(np.abs(np.linalg.eigvals(A)))
    poles = np.array([complex(*v) for v in obs["observer_poles"]])
    assert np.all(np.abs(poles) >= 5.0 * w_max * (1 - 1e-6))
    assert np.all(poles.real < 0)
    # the observer starts without knowing q1(0): a real difference. Its size is set by the
    # reduced-order error transient (poles at 5x the 120 rad/s third mode): measured 0.138 m
    # (torque kick 37 N m in the first 20 ms) on the pinned beam, 0.0064 m on the coupled one
    assert 1e-5 < obs["max_abs_tip_difference"] < 0.35 * 0.443
    assert obs["estimation_error_1pct_s"] < 0.2
    assert obs["cost_observer"] >= obs["cost_full_state"] * 0.99


@pytest.mark.xdist_group("flexjoint_run")  # one worker builds the module fixture once
def test_flexjoint_metrics_match_python_control(fj_run):
    m, out = fj_run
    STEP = np.deg2rad(m["step_deg"])
    t = np.arange(0.0, m["horizon_s"], 0.0005)
    for kc in (0, 1, 5):
        case = m["cases"][f"kc{kc}"]
        A, B = (np.asarray(v) for v in fj.linear_system(fj.FlexJointParams(kc=float(kc))))
        # placed poles are where they were asked to be (python-control's eigenvalues)
        K_pp = np.asarray([case["designs"]["pole placement"]["K"]])
        want = np.array([complex(*p) for p in case["designs"]["pole placement"]["poles"]])
        np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A - B @ K_pp)), np.sort_complex(want), rtol=1e-6)
        # LQR gain equals python-control's for the reported weights
        d = case["designs"]["LQR"]
        K_ref, _, _ = control.lqr(A, B, np.diag([d["q_theta"], d["q_alpha"], 0.0, d["q_alpha_dot"]]), d["R"])
        np.testing.assert_allclose(d["K"], K_ref[0], rtol=1e-6)
        for name, K in (("pole placement", K_pp), ("LQR", K_ref)):
            sys = control.ss(A - B @ K, B @ K @ np.array([[1.0], [0], [0], [0]]), np.eye(4)[:2], 0)
            y = control.forced_response(sys, t, np.full_like(t, STEP)).outputs
            th, al = y[0], y[1]
            met = case["metrics"][name]
            os_ref = max(0.0, (th.max() - STEP) / STEP * 100)
            assert met["overshoot_pct"] == pytest.approx(os_ref, abs=1.0)
            out_band = np.nonzero(np.abs(th + al - STEP) > 0.02 * STEP)[0]
            ts_ref = t[out_band[-1] + 1]
            # 2 ms sampling shifts the continuous-time answer a little
            assert met["tip_settling_s"] == pytest.approx(ts_ref, rel=0.05, abs=0.05)
            assert met["max_deflection_deg"] == pytest.approx(np.rad2deg(np.abs(al).max()), rel=0.05)
    assert (out / "step_kc0.png").stat().st_size > 0


@pytest.mark.xdist_group("flexjoint_run")
def test_flexjoint_lqr_settles_faster_than_pid(fj_run):
    m, _ = fj_run
    for kc in (0, 1, 5):
        met = m["cases"][f"kc{kc}"]["metrics"]
        pid = met["PID"]["tip_settling_s"]
        assert met["LQR"]["tip_settling_s"] < pid  # pid may be inf (not settled in the horizon)
        assert met["LQR"]["max_deflection_deg"] < met["PID"]["max_deflection_deg"]
        # every design starts the step with the same voltage
        assert met["PID"]["peak_voltage"] == pytest.approx(10.0, rel=1e-6)


def test_cli_lists_and_rejects_unknown(capsys):
    assert cli.main(["experiment", "--list"]) == 0
    listed = capsys.readouterr().out
    for name in ("modal_lqr", "flexjoint_compare", "dsfb_two_link"):
        assert name in listed
    assert cli.main(["experiment", "no_such_experiment"]) == 2
    err = capsys.readouterr().err
    assert "unknown name 'no_such_experiment'" in err and "modal_lqr" in err
    with pytest.raises(ValueError, match="unknown name"):
        registry.load("bogus")


@pytest.mark.slow  # ~2 min cold on 2 cores; the DSFB laws themselves: tests/test_servo_dsfb.py, tests/test_tune.py
def test_dsfb_quick(tmp_path):
    # the reduced DSFB experiment (1 segment per link)
    m = registry.run("dsfb_two_link", tmp_path, quick=True)
    rms = lambda c: m["cases"][c]["link1"]["strain_rms_after_move_ue"]  # noqa: E731
    for load in ("nominal", "+100g"):
        a, f, n = (m["cases"][f"{c}/{load}"] for c in ("adaptive", "fixed", "none"))
        for li in ("link1", "link2"):
            assert a[li]["strain_rms_after_move_ue"] < f[li]["strain_rms_after_move_ue"]
            assert a[li]["strain_rms_after_move_ue"] < n[li]["strain_rms_after_move_ue"]
        for c in ("none", "fixed", "adaptive"):
            # no static bias from the strain feedback
            assert np.max(np.abs(m["cases"][f"{c}/{load}"]["joint_final_error_deg"])) < 2.0
    # the fixed 0.45 damps at the nominal load; at +100 g it is about neutral (measured +1.5 %)
    assert rms("fixed/nominal") < rms("none/nominal")
    assert rms("fixed/+100g") < 1.1 * rms("none/+100g")
    # the wrong sign pumps energy in
    assert rms("fixed_wrong_sign/nominal") > rms("none/nominal")
    d = m["drift"]
    # under a sensor offset the pure integral law ends above the leaky one
    assert np.all(np.asarray(d["integral_final_gain"]) > np.asarray(d["leaky_final_gain"]))
    assert (tmp_path / "strains.png").stat().st_size > 0


@pytest.mark.slow
def test_dsfb_tune_loss_gradient_matches_finite_differences(monkeypatch):
    """The tuning loss of flexjax.experiments.dsfb_tune_two_link: d/d(alpha, beta, k0) vs central FD (float64)."""
    import jax
    import jax.numpy as jnp

    from flexjax.experiments import dsfb_tune_two_link as E
    from flexjax.model import params as P
    from flexjax.plants.mjx_arm import ArmPlant

    monkeypatch.setattr(E, "TUNE_HOLD_S", 0.7)  # short (run time); the tracking window starts at 0.5 s
    spec, prm = P.sasaki_two_link(segments=1, calibrated=True)
    loss = jax.jit(E.make_loss(ArmPlant(spec, prm, action_mode="torque"), prm, (0.05, 0.25)))
    g0 = E._untuned()
    grad = jax.grad(loss)(g0)
    for key, index in (("alpha", 1), ("beta", None), ("k0", None)):
        h = 1e-5 * (float(g0[key][index]) if index is not None else float(g0[key]))
        bump = lambda s: {**g0, key: (g0[key].at[index].add(s) if index is not None else g0[key] + s)}  # noqa: E731
        fd = (float(loss(bump(h))) - float(loss(bump(-h)))) / (2 * h)
        ad = float(grad[key][index]) if index is not None else float(grad[key])
        assert ad == pytest.approx(fd, rel=1e-4), key
    assert float(jnp.abs(grad["k0"])) > 0
