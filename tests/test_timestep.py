"""Segment model vs Euler-Bernoulli beam theory, and the stable step."""

import math

import mujoco
import numpy as np
import pytest

from flexjax.model import params as P
from flexjax.model import timestep as T
from flexjax.model.mjcf import build_model
from flexjax.model.spec import ArmSpec

RHO_AL = 2700.0
D2 = 0.008
L2 = 0.44
E2 = 72.6e9


def clamped_link2(n, tip_mass, joint_type="hinge2"):
    spec = ArmSpec(name="clamped", segments=(n,), joint_axes=(), clamped=True, drive_compliance=False, joint_type=joint_type)
    z = np.zeros(0)
    prm = P.make_params(
        link_length=[L2], section_size=[[D2, D2]], youngs_modulus=[E2], shear_modulus=[E2 / 2.66],
        link_mass=[P.solid_rod_mass(RHO_AL, D2, L2)], structural_damping=[0.0], tip_mass=tip_mass, tip_size=1e-4,
        elbow_mass=z, armature=z, joint_damping=z, drive_stiffness=z, drive_damping=z, torque_limit=z,
        servo_kp=z, servo_ki=z, servo_kd=z, gravity=[0, 0, 0], strain_lever=0.0,
    )
    return spec, prm


def reference(tip_mass):
    ei = E2 * math.pi * D2**4 / 64
    return T.cantilever_frequencies(L2, ei, P.solid_rod_mass(RHO_AL, D2, L2) / L2, tip_mass)


def test_beam_theory_reference_values():
    # DESIGN.md: link 2 clamped with 0.1 kg tip: 10.68, 135.9, 430.9 Hz
    np.testing.assert_allclose(reference(0.1), [10.68, 135.9, 430.9], rtol=2e-3)
    # no tip mass: classic beta L = 1.8751, 4.6941, 7.8548
    np.testing.assert_allclose(T.cantilever_eigenvalues(0.0), [1.87510, 4.69409, 7.85476], rtol=1e-5)


@pytest.mark.parametrize("tip_mass", [0.0, 0.1])
def test_segment_model_converges_to_beam_theory(tip_mass):
    ref = reference(tip_mass)
    errors = {}
    for n in (3, 5, 8, 16):
        errors[n] = np.abs(T.bending_frequencies(*clamped_link2(n, tip_mass)) / ref - 1)
    # second-order convergence: doubling n cuts the error by ~4 (at least 3)
    assert np.all(errors[16] < errors[8] / 3)
    # within 2% for all three modes by 8 segments, within 0.5% by 16
    assert np.all(errors[8] < 0.02) and np.all(errors[16] < 0.005)
    # 3 segments are visibly wrong in mode 2: the test can tell good from bad
    assert errors[3][1] > 0.05


def test_chosen_step_is_stable_and_forced_unstable_step_is_refused():
    spec, prm = P.sasaki_two_link(segments=3)
    choice = T.choose_timestep(spec, prm)
    assert choice.stability_number <= 1.0 + 1e-12
    assert math.isclose(choice.physics_dt * choice.substeps, spec.control_dt, rel_tol=1e-12)
    unstable = spec.replace(physics_dt=spec.control_dt / 2)
    with pytest.raises(ValueError, match="physics_dt.*unstable"):
        T.choose_timestep(unstable, prm)
    with pytest.raises(ValueError, match="divide"):
        T.choose_timestep(spec.replace(physics_dt=0.0003), prm)


def test_chosen_step_keeps_c_mujoco_bounded_where_a_coarse_step_explodes():
    # Undamped structure: implicit joint damping would widen the stable range,
    # which the (conservative) criterion does not count on.
    spec, prm = P.sasaki_two_link(segments=3)
    prm = prm.replace(structural_damping=np.zeros(2), drive_damping=np.zeros(3))
    choice = T.choose_timestep(spec, prm, include_servo=False)

    def run(dt, seconds=0.2):
        # Largest |qpos| seen; MuJoCo resets the data when qacc blows up, so
        # that warning counts as an explosion too.
        m = build_model(spec, prm, timestep=dt)
        d = mujoco.MjData(m)
        d.qpos[:] = 1e-3  # excite every mode
        biggest = 0.0
        for _ in range(int(seconds / dt)):
            mujoco.mj_step(m, d)
            biggest = max(biggest, float(np.abs(d.qpos).max()))
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0:
            return np.inf
        return biggest

    assert run(choice.physics_dt) < 0.1
    coarse = 2.5 / choice.omega_max  # omega dt = 2.5 > 2
    assert run(coarse) > 1e3


# ---- where each mode's energy sits ------------------------------------------------------


def test_energy_breakdown_of_uncoupled_dofs_is_exact():
    # seven decoupled oscillators: every mode's energy is all in its own dof
    spec, _ = P.sasaki_two_link(segments=1, drive_compliance=False)  # 3 motors + 4 spring dofs = 7 dofs
    groups = T.dof_groups(spec)  # in the body chain's dof order
    assert groups == [("joint 1 motor (z)", "drive"), ("joint 2 motor (x)", "drive"),
                      ("link 1 bending in plane", "bend_in"), ("link 1 bending out of plane", "bend_out"),
                      ("joint 3 motor (x)", "drive"),
                      ("link 2 bending in plane", "bend_in"), ("link 2 bending out of plane", "bend_out")]
    m = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    k = np.diag([7.0, 1.0, 5.0, 3.0, 2.0, 40.0, 9.0])
    w2, v = np.linalg.eigh(np.linalg.solve(np.sqrt(m), np.linalg.solve(np.sqrt(m), k).T))
    v = np.linalg.solve(np.sqrt(m), v)
    out = T.mode_energy_breakdown(spec, m, k, v)
    dof = np.argmax(np.abs(v), axis=0)
    for i, d in enumerate(dof):
        assert out["label"][i] == groups[d][0]
        assert out["label_share"][i] == pytest.approx(1.0)
    np.testing.assert_allclose(out["kinetic"].sum(axis=1), 1.0)
    np.testing.assert_allclose(out["elastic_category"].sum(axis=1), 1.0)


def test_clamped_link_bending_modes_are_labelled_bending():
    # clamped rectangular link (2.5 x 5 mm, hinge3 springs): the lowest modes bend, in the two planes
    # apart (the section's two stiffnesses differ 4:1), torsion comes far higher; no drives at all
    spec1, prm1 = P.abduljabbar_one_link(segments=3)
    from flexjax.model.convergence import clamped_link

    spec, prm = clamped_link(spec1, prm1, 0, 4, 0.0, joint_type="hinge3")
    out = T.modal_energy(spec, prm, include_servo=False)
    f = out["freqs_hz"]
    cat = dict(zip(out["categories"], out["kinetic_category"].T))
    assert np.all(cat["drive"] == 0.0)
    bend = [i for i, lab in enumerate(out["label"]) if "bending" in lab]
    assert bend[:4] == [0, 1, 2, 3]  # the four lowest modes bend
    for i in bend:
        assert max(cat["bend_in"][i], cat["bend_out"][i]) > 0.999
    in_plane = [f[i] for i in range(len(f)) if out["label"][i] == "link 1 bending in plane"]
    np.testing.assert_allclose(in_plane[:3], T.bending_frequencies(spec, prm, 3), rtol=1e-12)
    torsion = [i for i, lab in enumerate(out["label"]) if lab == "link 1 torsion"]
    assert torsion and all(cat["torsion"][i] > 0.999 for i in torsion) and f[torsion[0]] > f[3]
    np.testing.assert_allclose(out["kinetic"], out["elastic"], atol=1e-8)  # K v = w^2 M v


def test_motor_mode_is_labelled_drive():
    # the source drives: joint 1's rotor (armature 10.5 kg m^2) swings on its servo's kp (+ the 23 N m/rad
    # drive spring to a light arm): a mode at sqrt(kp / armature) whose energy is all in joint 1's motor
    spec, prm = P.sasaki_two_link(segments=2)
    out = T.modal_energy(spec, prm)
    i = out["label"].index("joint 1 motor (z)")
    kp, arm = float(prm.servo_kp[0]), float(prm.armature[0])
    assert out["freqs_hz"][i] == pytest.approx(math.sqrt(kp / arm) / (2 * math.pi), rel=0.01)
    assert out["label_share"][i] > 0.99
    assert out["kinetic_category"][i, out["categories"].index("drive")] > 0.999
    # and link 1's out-of-plane bending mode near 6.5 Hz (the drives cannot move it upright)
    j = out["label"].index("link 1 bending out of plane")
    assert 6.0 < out["freqs_hz"][j] < 7.0 and out["label_share"][j] > 0.6
