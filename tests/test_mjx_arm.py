"""MJX arm with `mjx.step` (`dynamics="mjx"`; the chain step: test_chain_dynamics.py): agreement with C MuJoCo (target mode, servo law in numpy), vmap over params, gradients vs finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.model import params as P
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.plants.rollout import rollout, rollout_batch, stack_params
from mujoco_reference import c_mujoco_servo_run

T_SERVO = 400  # control steps (0.8 s): the 5 deg step settles, and >= 500 physics steps
STEP_TARGET = np.deg2rad([0.0, 5.0, 5.0])


def _sine_targets(t):
    """Motor-side targets [T, 3] rad: large enough that the servo saturates at times."""
    return np.deg2rad([20.0, 30.0, 10.0]) * np.sin(2 * np.pi * np.array([3.0, 2.0, 5.0]) * t)


@pytest.fixture(scope="module")
def servo_rollout():
    """One compiled program for the C-MuJoCo and servo checks: a vmapped target-mode
    rollout of the 1-segment two-link arm over three cases, sine targets with the
    arm's own tip mass and with 0.3 kg, and a constant 5 deg step."""
    spec, prm = P.sasaki_two_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="mjx")
    t = np.arange(T_SERVO)[:, None] * plant.control_dt
    sine, step = _sine_targets(t), np.tile(STEP_TARGET, (T_SERVO, 1))
    plist = [prm, prm.replace(tip_mass=np.asarray(0.3)), prm]
    targets = np.stack([sine, sine, step])
    batch = stack_params(plist)
    states = jax.jit(jax.vmap(plant.init))(batch)  # one compile; op by op it is ~150 (5 s)
    run = jax.jit(lambda p, s, a: rollout_batch(plant, p, s, a))
    final, ys = run(batch, states, jnp.asarray(targets))
    return plant, plist, targets, final, ys


@pytest.mark.xdist_group("mjx_servo_rollout")  # one worker builds the module fixture once
def test_matches_c_mujoco_over_2000_physics_steps(servo_rollout):
    plant, plist, targets, final, ys = servo_rollout
    prm = plist[0]
    m, d, sensors, saturated = c_mujoco_servo_run(plant, prm, targets[0])
    assert T_SERVO * plant.substeps >= 500
    assert saturated  # the torque limit and the anti-windup branch are exercised
    # the rollout is of the arm the plant was built for
    assert m.nbody == plant.mj_model.nbody and np.allclose(m.body_mass, plant.mj_model.body_mass)
    # sizeable motion, so agreement is not trivial
    assert np.abs(d.qpos).max() > 0.05
    np.testing.assert_allclose(np.asarray(final.data.qpos[0]), d.qpos, atol=1e-6, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(final.data.qvel[0]), d.qvel, atol=1e-5, rtol=1e-5)
    # the last applied torques are C's and within the limit
    np.testing.assert_allclose(np.asarray(final.data.ctrl[0]), d.ctrl, atol=1e-4, rtol=1e-5)
    assert np.all(np.abs(np.asarray(final.data.ctrl)) <= np.asarray(prm.torque_limit) + 1e-12)
    # sensors at the last recorded state equal C MuJoCo's
    nl = plant.spec.n_links
    last = sensors[-1]
    np.testing.assert_allclose(np.asarray(ys["force"][0, -1]).ravel(), last[: nl * 6].reshape(nl, 6)[:, :3].ravel(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(ys["tip"][0, -1]), last[nl * 6 : nl * 6 + 3], atol=1e-7)
    assert np.all(np.isfinite(np.asarray(ys["strain"])))


@pytest.mark.xdist_group("mjx_servo_rollout")
def test_vmap_over_tip_mass_equals_individual_runs(servo_rollout):
    plant, plist, targets, final, _ = servo_rollout
    for b in range(2):
        _, d, _, _ = c_mujoco_servo_run(plant, plist[b], targets[b])
        np.testing.assert_allclose(np.asarray(final.data.qpos[b]), d.qpos, atol=1e-6, rtol=1e-5)
    # the heavier tip changes the motion
    assert np.abs(np.asarray(final.data.qpos[0] - final.data.qpos[1])).max() > 1e-3


@pytest.mark.xdist_group("mjx_servo_rollout")
def test_target_mode_servo_settles_on_a_step(servo_rollout):
    plant, plist, targets, final, ys = servo_rollout
    q_motor = np.asarray(ys["q_motor"][2])
    assert np.all(np.isfinite(q_motor))
    np.testing.assert_allclose(q_motor[-1], STEP_TARGET, atol=2e-3)
    assert np.abs(q_motor[0] - STEP_TARGET).max() > 0.05  # it started away from the target
    _, d, _, _ = c_mujoco_servo_run(plant, plist[2], targets[2])
    np.testing.assert_allclose(np.asarray(final.data.qpos[2]), d.qpos, atol=1e-6, rtol=1e-5)


def test_gradients_match_finite_differences():
    # Smallest chain (hub, drive, one segment spring): MJX's reverse-mode compile
    # time grows with tree depth (2 segments: 137 s of trace + compile, 1: 80 s).
    spec, prm = P.abduljabbar_one_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="torque", dynamics="mjx")
    T = 5
    base_actions = jnp.tile(jnp.array([0.02]), (T, 1))

    def loss(tip_mass, damping_scale, actions):
        p = prm.replace(
            tip_mass=tip_mass,
            joint_damping=jnp.full(1, 1e-3) * damping_scale,
            structural_damping=prm.structural_damping + 1e-3 * damping_scale,
        )
        _, ys = rollout(plant, p, plant.init(p), actions, adjoint="remat")
        return jnp.sum(ys["strain"][:, :, 0] ** 2) * 1e10 + jnp.sum(ys["q"] ** 2) * 1e3

    # One program for the gradients and for the FD loss values (a second, forward-only
    # program would cost a second MJX compile).
    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))

    def loss_j(m, c, actions):  # same argument types as x0, so no retrace
        return value_and_grad(jnp.asarray(m), jnp.asarray(c), actions)[0]

    x0 = (jnp.asarray(0.1), jnp.asarray(1.0), base_actions)
    _, (g_m, g_c, g_a) = value_and_grad(*x0)

    def fd(f, x, h):
        return (f(x + h) - f(x - h)) / (2 * h)

    fd_m = fd(lambda m: loss_j(m, x0[1], x0[2]), 0.1, 1e-5)
    fd_c = fd(lambda c: loss_j(x0[0], c, x0[2]), 1.0, 1e-5)
    e = jnp.zeros_like(base_actions).at[2, 0].set(1.0)
    fd_a = fd(lambda s: loss_j(x0[0], x0[1], base_actions + s * e), 0.0, 1e-5)
    for g, f in [(g_m, fd_m), (g_c, fd_c), (g_a[2, 0], fd_a)]:
        assert abs(float(f)) > 1e-8  # the derivative is not trivially zero
        np.testing.assert_allclose(float(g), float(f), rtol=1e-4)




def test_minimal_state_is_all_that_step_and_observe_read(saved_bytes_per_step):
    # Gradient checkpoints save ArmPlant.minimal_state per control step (flexjax.plants.rollout);
    # the state rebuilt from it must step and observe exactly as the full one.
    spec, prm = P.abduljabbar_one_link(segments=1)  # smallest chain: one compile of step + observe
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="mjx")
    step_and_observe = jax.jit(lambda s, a: (plant.step(prm, s, a), plant.observe(prm, s)))
    state = plant.init(prm)
    for _ in range(3):  # moving, torques non-zero
        state, _ = step_and_observe(state, jnp.array([0.2]))
    restored = plant.restore_state(prm, plant.minimal_state(state))
    assert float(jnp.max(jnp.abs(state.data.ctrl))) > 1e-3
    assert not np.array_equal(np.asarray(restored.data.xpos), np.asarray(state.data.xpos))  # derived fields dropped
    a = jnp.array([-0.1])
    want, got = step_and_observe(state, a), step_and_observe(restored, a)
    for (path, w), g in zip(jax.tree_util.tree_leaves_with_path(want), jax.tree_util.tree_leaves(got)):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w), err_msg=jax.tree_util.keystr(path))

    # and an adjoint="remat" rollout keeps only that (plus the action) per control step
    T = 11  # no index constant of the layout has this length
    actions = jnp.full((T, 1), 0.1)

    def loss(kp):
        p = prm.replace(servo_kp=kp)
        _, ys = rollout(plant, p, plant.init(p), actions, adjoint="remat")
        return jnp.sum(ys["strain"])

    per_step = saved_bytes_per_step(loss, jnp.asarray(prm.servo_kp), T)
    minimal = sum(x.nbytes for x in jax.tree_util.tree_leaves(plant.minimal_state(state)))
    assert per_step <= minimal + actions[0].nbytes, (per_step, minimal)  # before: ~16 kB (float32), the observation outside the checkpoint


def test_the_mujoco_model_is_built_once_per_plant(monkeypatch):
    """The modal analysis that chooses the physics step reads the plant's own model."""
    from flexjax.model import mjcf, timestep
    from flexjax.plants import mjx_arm

    calls = []
    real = mjcf.build_model

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(mjx_arm, "build_model", counting)
    monkeypatch.setattr(timestep, "build_model", counting)
    spec, prm = P.sasaki_two_link(segments=1)
    plant = mjx_arm.ArmPlant(spec, prm, dynamics="chain")
    assert len(calls) == 1
    assert plant.mj_model.opt.timestep == pytest.approx(plant.physics_dt)


def test_the_params_to_model_mapping_is_traced_once_per_rollout(monkeypatch):
    """A rollout and a closed loop bind the params before their scan (ArmPlant.bind): one trace of
    the params -> model mapping for the observe and the step of every control step; a bound model
    is the mapped one, sensors off for step, on for observe."""
    from flexjax.control.closed_loop import closed_loop
    from flexjax.control.servo import ServoConfig, pid_servo, servo_params
    from flexjax.plants import mjx_arm

    calls = []
    real = mjx_arm.model_arrays

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    spec, prm = P.abduljabbar_one_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="torque", dynamics="chain")
    state = jax.eval_shape(plant.init, prm)  # traced only: nothing here runs the arm
    monkeypatch.setattr(mjx_arm, "model_arrays", counting)

    def traced(f, *args):
        calls.clear()
        jax.make_jaxpr(f)(*args)
        return len(calls)

    actions = jnp.full((4, 1), 0.01)
    assert traced(lambda p: rollout(plant, p, state, actions), prm) == 1
    assert traced(lambda p: rollout(plant, p, state, lambda y: -y["q"], T=4), prm) == 1
    assert traced(lambda p: rollout(plant, p, state, actions, adjoint="remat"), prm) == 1
    servo = pid_servo(ServoConfig(dt=plant.control_dt, n_joints=1))
    refs = jnp.zeros((4, 1))
    assert traced(lambda p: closed_loop(plant, p, servo, servo_params(1.0, 0.1, 0.01), state, refs), prm) == 1
    # the step API itself: plain params map in step and in observe, bound ones not again
    step_observe = lambda p, s: (plant.step(p, s, actions[0]), plant.observe(p, s))  # noqa: E731
    assert traced(step_observe, prm, state) == 2
    assert traced(lambda p, s: step_observe(plant.bind(p), s), prm, state) == 1
    bound = plant.bind(prm)
    assert plant.bind(bound) is bound
    for with_sensors in (False, True):
        want, got = plant.model(prm, with_sensors), plant.model(bound, with_sensors)
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)  # static options too
        assert got.opt.disableflags == want.opt.disableflags
        for (path, w), g in zip(jax.tree_util.tree_leaves_with_path(want), jax.tree_util.tree_leaves(got)):
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w), err_msg=jax.tree_util.keystr(path))
    assert plant.model(prm).opt.disableflags != plant.model(prm, with_sensors=True).opt.disableflags
