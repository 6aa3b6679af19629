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
