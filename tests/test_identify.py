"""System identification: time series, modal targets, linearised arm, calibration."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.fit import identify as idf
from flexjax.model import modes as modes_
from flexjax.model.params import abduljabbar_one_link, sasaki_two_link
from flexjax.plants.modal import ModalBeamParams, modal_analysis


@pytest.mark.slow  # ~2-3 min of compiles on a shared 2-core CPU
def test_modal_timeseries_identification_recovers_E_and_tip_mass():
    truth = dict(youngs_modulus=6.4e9, tip_mass=2.453e-2)
    sim = idf.modal_timeseries_problem(tuple(truth))
    target = jax.tree_util.tree_map(np.asarray, sim({k: jnp.asarray(v) for k, v in truth.items()}))
    loss = jax.jit(idf.timeseries_loss(sim, target, ("tip", "strain")))
    # gradient of the identification loss vs central differences (log space)
    f = jax.jit(lambda z: loss(dict(youngs_modulus=jnp.exp(z[0]), tip_mass=jnp.exp(z[1]))))
    z0 = jnp.log(jnp.array([5.8e9, 2.8e-2]))
    g = np.asarray(jax.grad(f)(z0))
    h = 1e-6
    fd = np.array([(f(z0.at[i].add(h)) - f(z0.at[i].add(-h))) / (2 * h) for i in range(2)])
    assert np.all(np.abs(g - fd) / np.abs(fd) < 1e-4), (g, fd)
    res = idf.identify_timeseries(sim, target, dict(youngs_modulus=5.5e9, tip_mass=3.0e-2), ("tip", "strain"), steps=40)
    for k, v in truth.items():
        assert abs(float(res.best_params[k]) / v - 1) < 0.02, (k, res.best_params[k])


def test_identify_modal_frequencies_and_damping():
    truth = ModalBeamParams(youngs_modulus=7.0e9, tip_mass=0.04, zeta=0.03)
    target = np.asarray(modal_analysis(truth, 3).omega) / (2 * np.pi)
    res = idf.identify_modal(target, dict(youngs_modulus=6.0e9, tip_mass=0.025, zeta=0.05), target_zeta=[0.03] * 3)
    for k in ("youngs_modulus", "tip_mass", "zeta"):
        assert abs(float(res.best_params[k]) / float(getattr(truth, k)) - 1) < 0.02, k


@pytest.fixture(scope="module")
def sasaki():
    spec, prm = sasaki_two_link(segments=3)
    return spec, prm, modes_.linearise(spec, prm)


@pytest.mark.xdist_group("identify_sasaki")  # one worker builds the module fixture once
def test_arm_mode_derivative_matches_eigenvector_formula_and_fd(sasaki):
    spec, prm, lin = sasaki
    w2 = lambda k: modes_.arm_modes(spec, prm.replace(drive_stiffness=k), lin)["omega"] ** 2  # noqa: E731
    k0 = jnp.asarray(prm.drive_stiffness, float)
    modes = modes_.arm_modes(spec, prm, lin)
    i = int(idf.select_modes(modes)[0])
    jac = np.asarray(jax.jacrev(lambda k: w2(k)[i])(k0))
    V = np.asarray(modes["shapes"])
    drive_rows = [next(r for r, (kd, jn) in enumerate(zip(lin.kind, lin.joint))
                       if kd == "drive" and jn == n) for n, j in enumerate(__import__("flexjax.model.layout", fromlist=["Layout"]).Layout.of(spec).joints) if j.kind == "drive"]
    analytic = V[drive_rows, i] ** 2  # d(omega^2)/dk_j = v_j^2 (v mass-normalised)
    h = 1e-6 * np.asarray(k0)
    fd = np.array([(w2(k0.at[j].add(h[j]))[i] - w2(k0.at[j].add(-h[j]))[i]) / (2 * h[j]) for j in range(3)])
    print(jac, analytic, fd)
    assert np.allclose(jac, analytic, rtol=1e-8, atol=1e-12)
    assert np.allclose(jac, fd, rtol=1e-4, atol=1e-9)


@pytest.mark.xdist_group("identify_sasaki")
def test_arm_modes_match_scipy_generalised_eigenproblem(sasaki):
    import scipy.linalg

    from flexjax.model.layout import model_arrays
    spec, prm, lin = sasaki
    arr = model_arrays(spec, prm)
    k = np.asarray(modes_.dof_stiffness(spec, arr["jnt_stiffness"], xp=jnp))[list(lin.dofs)]
    ref = np.sqrt(scipy.linalg.eigh(np.diag(k) + lin.Kg, lin.M, eigvals_only=True)) / (2 * np.pi)
    assert np.allclose(np.asarray(modes_.arm_modes(spec, prm, lin)["freq_hz"]), ref, rtol=1e-9)


@pytest.mark.xdist_group("identify_sasaki")
def test_calibrate_sasaki_hits_targets(sasaki):
    spec, prm, _ = sasaki
    out = idf.calibrate_sasaki(spec, prm, steps=60, progress=None)
    rep = out["report"]
    print(rep)
    assert np.allclose(rep["achieved"]["freqs_hz"], rep["targets"]["freqs_hz"], rtol=1e-3)
    assert rep["achieved"]["decay_s"] == pytest.approx(10.0, rel=1e-3)
    assert np.all(np.asarray(out["params"].drive_stiffness) > 0)


@pytest.mark.slow
def test_mjx_tip_mass_identification_from_short_strain_series():
    spec, prm = abduljabbar_one_link(segments=2)
    sim = idf.mjx_timeseries_problem(spec, prm, ("tip_mass",), T=5)
    target = jax.tree_util.tree_map(np.asarray, sim(dict(tip_mass=jnp.asarray(2.453e-2))))
    loss = idf.timeseries_loss(sim, target, ("strain", "q"))
    f = jax.jit(lambda z: loss(dict(tip_mass=jnp.exp(z))))
    vg = jax.jit(jax.value_and_grad(f))  # the one compiled gradient of this file's MJX test
    z = jnp.log(jnp.asarray(3.0e-2))
    h = 1e-5
    g = float(vg(z)[1])
    fd = float((f(z + h) - f(z - h)) / (2 * h))
    assert abs(g - fd) / abs(fd) < 1e-4, (g, fd)
    for _ in range(30):  # Newton-like 1-D steps with the compiled gradient (secant on g)
        v, g1 = vg(z)
        v2, g2 = vg(z + 1e-4)
        z = z - g1 * 1e-4 / (g2 - g1)
        if abs(float(g1)) < 1e-14:
            break
    assert abs(float(jnp.exp(z)) / 2.453e-2 - 1) < 0.02, float(jnp.exp(z))


def test_posture_linearisation_matches_c_mujoco_dynamics():
    # Reference: C MuJoCo's own forward dynamics with the motors held by very stiff joint springs
    # at the posture; at the equilibrium qacc vanishes, and the eigenvalues of -d(qacc)/dq by central
    # differences are omega^2 of the held arm (the stiff motor modes lie far above).
    import mujoco

    from flexjax.model.layout import Layout
    from flexjax.model.mjcf import build_model

    spec, prm = sasaki_two_link(segments=1, calibrated=True)
    posture = np.deg2rad([30.0, 20.0, 40.0])
    lin = modes_.linearise(spec, prm, posture=posture)
    modes = modes_.arm_modes(spec, prm, lin)
    m = build_model(spec, jax.tree_util.tree_map(np.asarray, prm), timestep=spec.control_dt)
    motor = np.array(Layout.of(spec).motor_qpos())
    m.jnt_stiffness[motor] = 1e9  # hinge joints: joint index == qpos index
    m.qpos_spring[motor] = posture
    m.dof_damping[:] = 0.0
    d = mujoco.MjData(m)

    def qacc(q):
        d.qpos[:], d.qvel[:] = q, 0.0
        mujoco.mj_forward(m, d)
        return d.qacc.copy()

    q_eq = lin.qpos
    np.testing.assert_allclose(q_eq[motor], posture, atol=1e-12)
    free = np.array(lin.dofs)
    assert np.max(np.abs(q_eq[free])) > 1e-3  # gravity deflects the drives: the equilibrium is not trivial
    qacc(q_eq)  # C's spring forces balance gravity on the free dofs
    np.testing.assert_allclose(d.qfrc_passive[free], d.qfrc_bias[free], atol=1e-9)
    # the motors' holding torques, applied, make q_eq a rest state of the whole arm
    d.qfrc_applied[motor] = d.qfrc_bias[motor] - d.qfrc_passive[motor]
    assert np.max(np.abs(qacc(q_eq))) < 1e-6
    h = 1e-7
    J = np.stack([(qacc(q_eq + h * e) - qacc(q_eq - h * e)) / (2 * h) for e in np.eye(m.nv)], axis=1)
    w2 = np.sort(np.linalg.eigvals(-J).real)[: len(free)]
    np.testing.assert_allclose(np.asarray(modes["omega"]) ** 2, w2, rtol=1e-4)
    # tilting lowers the yaw mode: the calibrated yaw spring (0.48 N m/rad) against the tilted arm's inertia
    upright = modes_.arm_modes(spec, prm, modes_.linearise(spec, prm))
    assert float(modes["freq_hz"][0]) < 0.5 * float(upright["freq_hz"][0])
    with pytest.raises(ValueError, match="posture"):
        modes_.linearise(spec, prm, posture=[0.0, 0.1])
    with pytest.raises(ValueError, match="posture"):
        modes_.linearise(spec, prm, lock_motors=False, posture=posture)
