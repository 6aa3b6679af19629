"""Arm description: validation errors, presets, section properties."""

import math

import numpy as np
import pytest

from flexjax.model import params as P
from flexjax.model.spec import ArmSpec


def test_presets_validate_and_have_documented_masses():
    spec, prm = P.sasaki_two_link()
    assert spec.n_joints == 3 and spec.n_links == 2
    assert math.isclose(float(prm.link_mass[0]), 8000 * math.pi * 0.005**2 * 0.44, rel_tol=1e-12)
    _, paper = P.sasaki_two_link(link1_mass="paper")
    assert float(paper.link_mass[0]) == 0.027
    for name in P.PRESETS:
        spec, prm = P.preset(name)
        P.validate_params(spec, prm)


def test_section_modulus_matches_paper_formula():
    spec, prm = P.sasaki_two_link()
    z = np.asarray(P.section_moduli(spec, prm))
    np.testing.assert_allclose(z[:, 0], math.pi * np.array([0.010, 0.008]) ** 3 / 32, rtol=1e-12)
    spec4, prm4 = P.abduljabbar_one_link()
    i4 = np.asarray(P.second_moments(spec4, prm4))
    assert math.isclose(i4[0, 0], 2.5e-3 * (5e-3) ** 3 / 12, rel_tol=1e-12)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("link_length", [0.0, 0.44], "link_length"),
        ("youngs_modulus", [-1.0, 72e9], "youngs_modulus"),
        ("tip_mass", float("nan"), "tip_mass"),
        ("joint_damping", [1.0, -2.0, 0.0], "joint_damping"),
        ("armature", [1.0, 1.0], r"armature: expected shape \(3,\)"),
        ("torque_limit", [0.0, 1.0, 1.0], "torque_limit"),
        ("strain_lever", 0.3, "strain_lever"),
    ],
)
def test_invalid_params_raise_named_errors(field, value, match):
    spec, prm = P.sasaki_two_link()
    bad = prm.replace(**{field: np.asarray(value, dtype=float)})
    with pytest.raises(ValueError, match=match):
        P.validate_params(spec, bad)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(segments=(0, 5)), r"segments\[0\]"),
        (dict(joint_type="spring"), "joint_type"),
        (dict(joint_axes=(("q",), ("x",))), r"joint_axes\[0\]"),
        (dict(control_dt=-1.0), "control_dt"),
        (dict(physics_dt=0.01), "physics_dt"),
        (dict(segments=(5,)), "joint_axes"),
    ],
)
def test_invalid_spec_raises_named_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ArmSpec(**kwargs)


def test_calibrated_preset_reproduces_published_modes_within_10_percent():
    # Independent of the fit's own linearisation: C MuJoCo mass matrix, joint
    # springs, motors held by a very stiff servo, gravity stiffness left out.
    from flexjax.model import modes

    spec, prm = P.sasaki_two_link(calibrated=True)
    locked = prm.replace(servo_kp=prm.servo_kp * 1e3)
    freqs, _ = modes.modal_frequencies(spec, locked, include_servo=True)
    for target in (3.0, 10.0, 20.0):
        nearest = freqs[np.argmin(np.abs(freqs - target))]
        assert abs(nearest / target - 1) < 0.10, (target, nearest)
    # the uncalibrated defaults do not: the test can tell
    _, raw = P.sasaki_two_link()
    f_raw, _ = modes.modal_frequencies(spec, raw.replace(servo_kp=raw.servo_kp * 1e3), include_servo=True)
    assert abs(f_raw[np.argmin(np.abs(f_raw - 10.0))] / 10.0 - 1) > 0.10
