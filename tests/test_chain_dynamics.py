"""Chain dynamics (articulated-body Euler step): C MuJoCo's mj_step, the plant's servo loop, gradients vs FD."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from flexjax.model import params as P
from flexjax._util.mjx_import import import_mjx
from flexjax.plants import chain_dynamics
from flexjax.model.mjcf import build_model
from flexjax.plants.mjx_arm import ArmPlant, resolve_dynamics
from mujoco_reference import servo_run_against_c_mujoco


@pytest.mark.parametrize("segments, joint_type, layout", [
    (1, "hinge2", "uniform"),  # the smallest two-link arm
    (4, "hinge2", "fitted"),   # the benchmark's arm: 22 dofs, 11 bodies
    (2, "hinge3", "uniform"),  # three hinges in one body (torsion)
])
def test_one_physics_step_equals_c_mujoco(segments, joint_type, layout):
    spec, prm = P.sasaki_two_link(segments=segments, joint_type=joint_type, spring_layout=layout)
    m = ArmPlant(spec, prm, action_mode="torque").mj_model
    structure = chain_dynamics.chain_structure(m)
    model = import_mjx().put_model(m)
    rng = np.random.default_rng(segments)
    n = 4  # far from rest: large angles and rates, so every velocity-product term matters
    q0, v0, u0 = rng.uniform(-0.6, 0.6, (n, m.nq)), rng.uniform(-3, 3, (n, m.nv)), rng.uniform(-2, 2, (n, m.nu))
    step = jax.jit(jax.vmap(lambda q, v, u: chain_dynamics.euler_step(model, structure, q, v, u, jnp.zeros(()))))
    q1, v1, t1 = (np.asarray(x) for x in step(q0, v0, u0))
    d = mujoco.MjData(m)
    for i in range(n):
        d.qpos[:], d.qvel[:], d.ctrl[:], d.time = q0[i], v0[i], u0[i], 0.0
        mujoco.mj_step(m, d)
        dv = np.abs(d.qvel - v0[i]).max()
        assert dv > 1.0  # the step changes the velocities a lot, so agreement is not trivial
        np.testing.assert_allclose(v1[i], d.qvel, rtol=0, atol=1e-11 * dv)
        np.testing.assert_allclose(q1[i], d.qpos, rtol=0, atol=1e-11)
        assert t1[i] == pytest.approx(d.time)


GENERAL_CHAIN = """
<mujoco>
  <option integrator="Euler" timestep="0.001"><flag contact="disable"/></option>
  <worldbody>
    <body name="a" pos="0 0 0.1" quat="0.9 0.1 0.3 0.2">
      <joint name="j0" type="hinge" axis="0.3 0.5 0.8" pos="0.02 -0.01 0.03" stiffness="3" damping="0.2"/>
      <inertial pos="0.05 0.01 0.1" quat="0.8 0.2 0.1 0.4" mass="0.7" diaginertia="0.004 0.003 0.002"/>
      <body name="b" pos="0.1 0.02 0.2" quat="0.7 -0.3 0.2 0.1">
        <joint type="hinge" axis="1 0 0"/>
        <joint type="hinge" axis="-0.2 0.9 0.1" pos="0.01 0.02 -0.03" stiffness="5" damping="0.1"/>
        <inertial pos="0.02 -0.03 0.08" quat="0.6 0.3 -0.2 0.5" mass="0.4" diaginertia="0.002 0.0015 0.001"/>
        <site name="sb" pos="0.01 0.02 0.03" quat="0.9 0.2 -0.1 0.3"/>
        <body name="c" pos="0.03 -0.02 0.15" quat="0.8 0.1 0.5 -0.2">
          <inertial pos="0.01 0.02 0.03" mass="0.2" diaginertia="0.001 0.0008 0.0005"/>
          <site name="sc" pos="-0.02 0.01 0.02" quat="0.7 0.3 0.4 0.1"/>
        </body>
      </body>
      <site name="sa" pos="0.03 0.0 0.05"/>
    </body>
  </worldbody>
  <actuator><motor joint="j0" gear="2"/></actuator>
  <sensor>
    <force site="sa"/><torque site="sa"/><force site="sb"/><torque site="sb"/>
    <force site="sc"/><torque site="sc"/><framepos objtype="site" objname="sc"/>
    <framelinvel objtype="site" objname="sc"/>
  </sensor>
</mujoco>
"""


def test_general_frames_equal_c_mujoco_and_the_arms_fast_path_equals_the_general_one():
    # kinematics skips products that the structure says are known (coordinate axes, joints at the body
    # origin, unrotated frames): a chain with none of those follows the general path, checked against C
    # (step and sensors, a welded body's included);
    # the arm's fast path must give what the general path gives
    m = mujoco.MjModel.from_xml_string(GENERAL_CHAIN)
    structure = chain_dynamics.chain_structure(m)
    assert structure.joint_coordinate_axis == (-1, 0, -1)
    assert structure.joint_at_body_origin == (False, True, False)
    assert not any(structure.body_quat_identity[1:]) and structure.body_iquat_identity[1:] == (False, False, True)
    model = import_mjx().put_model(m)
    rng = np.random.default_rng(0)
    q0, v0, u0 = rng.uniform(-1, 1, m.nq), rng.uniform(-3, 3, m.nv), rng.uniform(-1, 1, m.nu)
    q1, v1, _ = chain_dynamics.euler_step(model, structure, q0, v0, u0, jnp.zeros(()))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = q0, v0, u0
    mujoco.mj_step(m, d)
    dv = np.abs(d.qvel - v0).max()
    assert dv > 1e-3
    np.testing.assert_allclose(np.asarray(v1), d.qvel, rtol=0, atol=1e-11 * max(dv, 1.0))
    np.testing.assert_allclose(np.asarray(q1), d.qpos, rtol=0, atol=1e-11)
    # the sensors: sites on jointed bodies (force from the ABA) and on a welded body (subtree sums)
    sites = [m.site(n).id for n in ("sa", "sb", "sc")]
    r = chain_dynamics.site_sensors(model, structure, q0, v0, u0, sites)
    d.qpos[:], d.qvel[:], d.ctrl[:] = q0, v0, u0
    mujoco.mj_forward(m, d)
    c = d.sensordata
    scale = np.abs(c[:18]).max()
    for i in range(3):
        np.testing.assert_allclose(np.asarray(r["force"][i]), c[6 * i : 6 * i + 3], rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(np.asarray(r["torque"][i]), c[6 * i + 3 : 6 * i + 6], rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(np.asarray(r["pos"][2]), c[18:21], atol=1e-13)
    np.testing.assert_allclose(np.asarray(r["linvel"][2]), c[21:24], atol=1e-12)

    spec, prm = P.sasaki_two_link(segments=2)
    arm = ArmPlant(spec, prm, action_mode="torque").mj_model
    fast = chain_dynamics.chain_structure(arm)
    assert set(fast.joint_coordinate_axis) <= {0, 1, 2} and all(fast.joint_at_body_origin)
    general = dataclasses.replace(fast, joint_coordinate_axis=(), joint_at_body_origin=(), body_quat_identity=(),
                                  body_iquat_identity=())
    arm_model = import_mjx().put_model(arm)
    q0, v0, u0 = rng.uniform(-0.6, 0.6, arm.nq), rng.uniform(-3, 3, arm.nv), rng.uniform(-2, 2, arm.nu)
    out_fast = chain_dynamics.site_sensors(arm_model, fast, q0, v0, u0, list(range(arm.nsite)))
    out_general = chain_dynamics.site_sensors(arm_model, general, q0, v0, u0, list(range(arm.nsite)))
    for k in out_fast:
        np.testing.assert_allclose(np.asarray(out_fast[k]), np.asarray(out_general[k]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(chain_dynamics.accelerations(arm_model, fast, q0, v0, u0, 1e-4)),
                               np.asarray(chain_dynamics.accelerations(arm_model, general, q0, v0, u0, 1e-4)),
                               rtol=1e-12, atol=1e-12)


def test_plant_servo_loop_matches_c_mujoco_over_2000_physics_steps():
    # the plant's substep scan with the PI servo, against C MuJoCo with the servo in numpy;
    # the payload on the gravity-loaded arm, and targets that saturate the torque
    spec, prm = P.sasaki_two_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="chain")
    final = servo_run_against_c_mujoco(plant, prm)
    assert float(final.time) == pytest.approx(400 * plant.control_dt)


def test_gradients_match_finite_differences():
    spec, prm = P.abduljabbar_one_link(segments=2)  # a hub, gravity off: the other preset's structure
    plant = ArmPlant(spec, prm, action_mode="torque", dynamics="chain")
    actions = jnp.tile(jnp.array([0.02]), (5, 1))

    def loss(tip_mass, stiffness_scale, actions):
        p = prm.replace(tip_mass=tip_mass, youngs_modulus=prm.youngs_modulus * stiffness_scale)
        s = jax.lax.scan(lambda s, a: (plant.step(p, s, a), None), plant.init(p), actions)[0]
        return jnp.sum(s.data.qvel ** 2) + 1e3 * jnp.sum(s.data.qpos ** 2)

    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))
    x0 = (jnp.asarray(0.1), jnp.asarray(1.0), actions)
    _, grads = value_and_grad(*x0)
    f = lambda *x: value_and_grad(*x)[0]  # noqa: E731
    h = 1e-6
    e = jnp.zeros_like(actions).at[2, 0].set(1.0)
    fds = [(f(x0[0] + h, *x0[1:]) - f(x0[0] - h, *x0[1:])) / (2 * h),
           (f(x0[0], x0[1] + h, x0[2]) - f(x0[0], x0[1] - h, x0[2])) / (2 * h),
           (f(x0[0], x0[1], actions + h * e) - f(x0[0], x0[1], actions - h * e)) / (2 * h)]
    for g, fd in zip((grads[0], grads[1], grads[2][2, 0]), fds):
        assert abs(float(fd)) > 1e-8
        np.testing.assert_allclose(float(g), float(fd), rtol=1e-6)


def test_unsupported_model_names_what_is_missing():
    spec, prm = P.sasaki_two_link(segments=1, joint_type="ball")
    with pytest.raises(ValueError, match="jnt_type"):
        ArmPlant(spec, prm, action_mode="torque", dynamics="chain")
    with pytest.raises(ValueError, match="dynamics"):
        ArmPlant(spec, prm, action_mode="torque", dynamics="featherstone")


@pytest.mark.parametrize("joint_type", ["hinge2", "hinge3", "ball"])
@pytest.mark.parametrize("variant", [dict(), dict(calibrated=True), dict(segments=4, spring_layout="fitted"),
                                     dict(segments=5, spring_layout="uniform")])
def test_auto_dynamics_takes_the_chain_exactly_where_it_models_the_arm(joint_type, variant):
    """resolve_dynamics decides from the spec (no JAX backend may start); the model decides what the chain
    step supports: the two must agree on every preset variant."""
    kw = dict(segments=2, joint_type=joint_type) | variant
    if joint_type == "ball" and kw.get("spring_layout") == "fitted":
        pytest.skip("the fitted layout is a hinge layout")
    spec, prm = P.sasaki_two_link(**kw)
    supported = not chain_dynamics.unsupported(build_model(spec, prm, timestep=spec.control_dt))
    assert resolve_dynamics("auto", spec) == ("chain" if supported else "mjx")
    assert supported == (joint_type != "ball")
    assert resolve_dynamics("mjx", spec) == "mjx" and resolve_dynamics("chain", spec) == "chain"
    if kw["segments"] == 2 and not variant:
        assert ArmPlant(spec, prm).dynamics == resolve_dynamics("auto", spec)  # the plant's default, resolved


def test_observe_equals_c_mujoco_sensors():
    # observe() of the chain plant computes the force / torque / frame sensors itself
    spec, prm = P.sasaki_two_link(segments=2)
    plant = ArmPlant(spec, prm, action_mode="torque", dynamics="chain")
    m = plant.mj_model
    rng = np.random.default_rng(3)
    n = 3
    q, v, u = rng.uniform(-0.6, 0.6, (n, m.nq)), rng.uniform(-3, 3, (n, m.nv)), rng.uniform(-2, 2, (n, m.nu))
    s0 = plant.init(prm)
    states = jax.vmap(lambda q, v, u: s0.replace(data=s0.data.replace(qpos=q, qvel=v, ctrl=u)))(q, v, u)
    ys = jax.jit(jax.vmap(lambda s: plant.observe(prm, s)))(states)
    d = mujoco.MjData(m)
    nl = spec.n_links
    for i in range(n):
        d.qpos[:], d.qvel[:], d.ctrl[:] = q[i], v[i], u[i]
        mujoco.mj_forward(m, d)  # its sensor stage runs mj_rnePostConstraint for the force / torque sensors
        per_link = d.sensordata[: nl * 6].reshape(nl, 6)
        scale = np.abs(per_link).max()
        assert scale > 10.0  # far from rest: large forces
        # float64 rounding of sums over the chain: 1.0e-10 of the largest force seen with 2 fitted segments
        np.testing.assert_allclose(np.asarray(ys["force"][i]), per_link[:, :3], rtol=0, atol=3e-10 * scale)
        np.testing.assert_allclose(np.asarray(ys["torque"][i]), per_link[:, 3:], rtol=0, atol=3e-10 * scale)
        np.testing.assert_allclose(np.asarray(ys["tip"][i]), d.sensordata[nl * 6 : nl * 6 + 3], atol=1e-13)
        np.testing.assert_allclose(np.asarray(ys["tip_vel"][i]), d.sensordata[nl * 6 + 3 : nl * 6 + 6], atol=1e-12)


def test_unrolled_small_sums_give_the_same_step_and_sensors():
    """chain_sums="unrolled" (adds of slices instead of reduce ops, docs/design.md, "the chain step's small sums") is the same
    physics: a control step from a state far from rest and the sensors after it, float64."""
    spec, prm = P.sasaki_two_link(segments=2, spring_layout="fitted")
    plants = {m: ArmPlant(spec, prm, action_mode="target", dynamics="chain", chain_sums=m)
              for m in chain_dynamics.SMALL_SUMS}
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), prm)
        s0 = plants["reduce"].init(p)
        nq = s0.data.qpos.shape[0]
        s0 = s0.replace(data=s0.data.replace(qpos=s0.data.qpos + 0.05 * jnp.asarray(rng.normal(size=nq)),
                                             qvel=jnp.asarray(rng.normal(size=nq))))
        action = jnp.array([0.2, -0.3, 0.1])
        out = {}
        for mode, plant in plants.items():
            step = jax.jit(lambda s, a, plant=plant: plant.step(p, s, a))
            s1 = step(s0, action)
            obs = jax.jit(lambda s, plant=plant: plant.observe(p, s))(s1)
            out[mode] = (s1.data.qpos, s1.data.qvel, obs["strain"], obs["tip"])
    for a, b in zip(out["reduce"], out["unrolled"]):
        assert np.all(np.isfinite(np.asarray(a)))
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-12 * float(np.abs(a).max()))
    assert plants["unrolled"]._chain.sums == "unrolled"  # a static field of the plant's structure
    with pytest.raises(ValueError, match="chain_sums"):
        ArmPlant(spec, prm, dynamics="chain", chain_sums="sideways")
