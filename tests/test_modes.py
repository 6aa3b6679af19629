"""The one modal analysis (flexjax.model.modes): its numpy and JAX entry points against each other
and against scipy's generalised symmetric eigensolver."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import scipy.linalg

from flexjax.model import modes
from flexjax.model import params as P
from flexjax.model.layout import Layout
from flexjax.model.mjcf import build_model
from flexjax.model.timestep import choose_timestep

ARMS = [
    ("sasaki_two_link", dict(segments=2, calibrated=True)),
    ("sasaki_two_link", dict(segments=2, joint_type="ball")),
    ("sasaki_two_link", dict(segments=3, joint_type="hinge3", spring_layout="uniform")),
    ("abduljabbar_one_link", dict(segments=3)),
]


def _arm(name, kwargs):
    spec, prm = P.preset(name, **kwargs)
    return spec, prm, build_model(spec, prm, timestep=spec.control_dt)


def _scipy_modes(K, M):
    lam, V = scipy.linalg.eigh(K, M)
    return np.sqrt(np.clip(lam, 0.0, None)) / (2 * np.pi), V


@pytest.mark.parametrize("name, kwargs", ARMS)
def test_numpy_entry_matches_scipy_and_chooses_the_same_step(name, kwargs):
    spec, prm, model = _arm(name, kwargs)
    K, M = modes.stiffness_matrix(spec, prm, model), modes.mass_matrix(model)
    assert np.linalg.cond(M) > 1e3  # the reduction by M's Cholesky factor is exercised on an uneven M
    freqs, V = modes.modal_frequencies(spec, prm, model=model)
    ref, _ = _scipy_modes(K, M)
    np.testing.assert_allclose(freqs, ref, rtol=1e-9, atol=1e-9 * ref[-1])
    assert np.all(np.diff(freqs) >= 0)
    # mass-normalised eigenvectors of K v = omega^2 M v
    np.testing.assert_allclose(V.T @ M @ V, np.eye(len(freqs)), atol=1e-9)
    np.testing.assert_allclose(K @ V, M @ V * (2 * np.pi * freqs) ** 2, atol=1e-7 * np.abs(K).max())
    # the step from the highest mode, servo rate feedback folded in (flexjax.model.timestep)
    kd_over_armature = np.max(np.asarray(prm.servo_kd) / np.asarray(prm.armature))
    omega_ref = max(2 * np.pi * ref[-1], kd_over_armature)
    choice = choose_timestep(spec, prm, model=model)
    assert choice.omega_max == pytest.approx(omega_ref, rel=1e-12)
    assert choice.substeps == max(1, int(np.ceil(spec.control_dt / (0.5 * 2.0 / omega_ref))))


def test_the_entry_points_agree_on_the_same_linearisation():
    # every dof, no gravity stiffness, no servo: the JAX entry's arm is the numpy entry's
    spec, prm, model = _arm("sasaki_two_link", dict(segments=2, calibrated=True))
    freqs, V = modes.modal_frequencies(spec, prm, model=model, include_servo=False)
    lin = modes.linearise(spec, prm, lock_motors=False, gravity=False)
    assert lin.dofs == tuple(range(model.nv))
    m = modes.arm_modes(spec, prm, lin)
    flexible = freqs > 1e-3
    assert np.sum(~flexible) == spec.n_joints  # the free motor hinges are the rigid modes
    np.testing.assert_allclose(np.asarray(m["freq_hz"])[flexible], freqs[flexible], rtol=1e-9)
    np.testing.assert_allclose(np.asarray(m["freq_hz"])[~flexible], np.sqrt(modes.JAX_MIN_EIGENVALUE) / (2 * np.pi))
    # the same shapes up to sign (the flexible modes are distinct)
    overlap = np.abs(np.diag(V.T @ lin.M @ np.asarray(m["shapes"])))[flexible]
    np.testing.assert_allclose(overlap, 1.0, atol=1e-7)
    # the one solve in both namespaces, with damping: same numbers
    K = modes.stiffness_matrix(spec, prm, model, include_servo=False)
    D = np.diag(np.asarray(model.dof_damping))
    floor = modes.JAX_MIN_EIGENVALUE
    a = modes.solve_modes(K, lin.M, D, xp=np, min_eigenvalue=floor)
    b = modes.solve_modes(jnp.asarray(K), lin.M, jnp.asarray(D), xp=jnp, min_eigenvalue=floor)
    lam = a["eigenvalues"]
    np.testing.assert_allclose(np.asarray(b["eigenvalues"]), lam, rtol=1e-12, atol=1e-12 * lam[-1])
    for key in ("omega", "zeta"):
        np.testing.assert_allclose(np.asarray(b[key])[flexible], a[key][flexible], rtol=1e-9)
    zeta_ref = np.einsum("in,ij,jn->n", V, D, V)[flexible] / (2 * 2 * np.pi * freqs[flexible])
    np.testing.assert_allclose(a["zeta"][flexible], zeta_ref, rtol=1e-9)


def test_dof_stiffness_spreads_each_joint_over_its_dofs():
    spec, prm, model = _arm("sasaki_two_link", dict(segments=2, joint_type="ball"))
    k = modes.dof_stiffness(spec, np.asarray(model.jnt_stiffness), np.asarray(prm.servo_kp))
    assert k.shape == (model.nv,)
    joints = Layout.of(spec).joints
    assert len(joints) == model.njnt and any(model.jnt_type == mujoco.mjtJoint.mjJNT_BALL)
    for n, j in enumerate(joints):
        ndof = 3 if model.jnt_type[n] == mujoco.mjtJoint.mjJNT_BALL else 1  # C MuJoCo's count
        dofs = slice(model.jnt_dofadr[n], model.jnt_dofadr[n] + ndof)
        want = np.full(ndof, model.jnt_stiffness[n])
        if j.kind == "motor":
            want[0] += float(np.asarray(prm.servo_kp)[j.index])
        np.testing.assert_array_equal(k[dofs], want)
