"""MJCF builder: assets up to date, structure, derived numbers."""

import math
import pathlib

import mujoco
import numpy as np
import pytest

from flexjax.model import params as P
from flexjax.model.layout import Layout
from flexjax.model.assets import preset_xml
from flexjax.model.mjcf import build_model, build_xml

ASSETS = pathlib.Path(__file__).resolve().parent.parent / "assets"


@pytest.mark.parametrize("name", sorted(P.PRESETS))
def test_assets_are_up_to_date_with_the_builder(name):
    on_disk = (ASSETS / f"{name}.xml").read_text()
    assert on_disk == preset_xml(name), f"assets/{name}.xml is stale: run `python -m flexjax.model.assets assets`"


def test_segment_springs_and_masses_follow_beam_properties():
    spec, prm = P.sasaki_two_link(segments=4, spring_layout="uniform")  # equal pieces, E I / l each
    m = build_model(spec, prm, timestep=1e-4)
    layout = Layout.of(spec)
    ei = 193e9 * math.pi * 0.010**4 / 64
    springs = [n for n, j in enumerate(layout.joints) if j.kind == "spring" and j.link == 0 and j.axis == "x"]
    assert len(springs) == 4
    np.testing.assert_allclose(m.jnt_stiffness[springs], ei / (0.44 / 4), rtol=1e-9)
    # total mass: links + elbow motor + payload
    total = float(prm.link_mass.sum() + prm.elbow_mass.sum() + prm.tip_mass)
    assert math.isclose(m.body_mass.sum(), total, rel_tol=1e-9)
    # drive springs where the spec asks for them, 23 N m/rad on joint 1
    drive = [n for n, j in enumerate(layout.joints) if j.kind == "drive"]
    np.testing.assert_allclose(m.jnt_stiffness[drive], prm.drive_stiffness)
    assert m.nu == 3 and m.nsensor == 2 * 2 + 2


def test_tip_site_at_the_end_of_the_arm():
    spec, prm = P.sasaki_two_link(segments=3)
    m = build_model(spec, prm, timestep=1e-4)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site("tip").xpos, [0, 0, 0.88], atol=1e-12)
    np.testing.assert_allclose(d.site("link0_gauge").xpos, [0, 0, 0.02], atol=1e-12)


def test_root_torque_sensor_balances_gravity_statics():
    # Arm tilted by a fixed shoulder angle and held still: the root moment
    # equals the weight moment of everything above the root (statics).
    spec, prm = P.sasaki_two_link(segments=3, drive_compliance=False)
    prm = prm.replace(structural_damping=np.zeros(2))
    m = build_model(spec, prm, timestep=1e-4)
    d = mujoco.MjData(m)
    d.qpos[1] = 0.3  # shoulder pitch, all springs at rest
    mujoco.mj_forward(m, d)
    d.qacc[:] = 0.0  # held still: interaction forces from statics alone
    mujoco.mj_rnePostConstraint(m, d)
    mujoco.mj_sensorAcc(m, d)
    # Weight moment about the shoulder axis (x) of all bodies above link-0 root.
    moment = sum(m.body_mass[b] * 9.81 * (d.xipos[b][1]) for b in range(1, m.nbody))
    tau = d.sensor("link0_torque").data
    # site frame = root body frame (rotated by 0.3 about x): x axes coincide
    assert abs(moment) > 0.1
    assert math.isclose(abs(tau[0]), abs(moment), rel_tol=1e-3)


@pytest.mark.parametrize("name", sorted(P.PRESETS))
def test_presets_run_without_nan_at_their_chosen_step(name):
    # Full-size presets in C MuJoCo (the MJX plant is checked against C MuJoCo
    # elsewhere): 0.5 s of a torque step at half the torque limit.
    from flexjax.model.timestep import choose_timestep

    spec, prm = P.preset(name)
    choice = choose_timestep(spec, prm, include_servo=False)
    m = build_model(spec, prm, timestep=choice.physics_dt)
    d = mujoco.MjData(m)
    d.ctrl[:] = 0.5 * np.asarray(prm.torque_limit)
    for _ in range(int(0.5 / choice.physics_dt)):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos)) and np.abs(d.qvel).max() < 1e3
