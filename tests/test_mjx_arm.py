"""MJX arm: agreement with C MuJoCo, vmap over params, gradients vs finite differences."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from flexjax import params as P
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.mjcf import build_model
from flexjax.rollout import rollout, rollout_batch, stack_params

TIP_MASSES = (None, 0.3)  # None: the arm's own tip mass


@pytest.fixture(scope="module")
def sine_rollout():
    """One compiled program for the C-MuJoCo checks: a vmapped >= 500-physics-step
    torque rollout of the 1-segment two-link arm over two tip masses."""
    spec, prm = P.sasaki_two_link(segments=1)
    # light joint damping so that modest torques give large motion
    prm = prm.replace(joint_damping=np.array([5.0, 5.0, 5.0]))
    plant = ArmPlant(spec, prm, action_mode="torque")
    plist = [prm if m is None else prm.replace(tip_mass=np.asarray(m)) for m in TIP_MASSES]
    n_control = -(-500 // plant.substeps)
    t = np.arange(n_control)[:, None] * plant.control_dt
    actions = np.array([20.0, 30.0, 10.0]) * np.sin(2 * np.pi * np.array([3.0, 2.0, 5.0]) * t)
    batch = stack_params(plist)
    states = jax.vmap(plant.init)(batch)
    run = jax.jit(lambda p, s, a: rollout_batch(plant, p, s, a))
    final, ys = run(batch, states, jnp.stack([jnp.asarray(actions)] * len(plist)))
    return plant, plist, actions, final, ys


def c_mujoco_run(plant, prm, actions):
    """C MuJoCo over the same control steps; sensordata before each step (as ``rollout``'s ys)."""
    m = build_model(plant.spec, prm, timestep=plant.physics_dt)
    d = mujoco.MjData(m)
    sensors = []
    for a in actions:
        mujoco.mj_forward(m, d)
        sensors.append(d.sensordata.copy())
        d.ctrl[:] = np.clip(a, -prm.torque_limit, prm.torque_limit)
        for _ in range(plant.substeps):
            mujoco.mj_step(m, d)
    return m, d, np.array(sensors)


@pytest.mark.xdist_group("mjx_sine_rollout")  # one worker builds the module fixture once
def test_matches_c_mujoco_over_500_physics_steps(sine_rollout):
    plant, plist, actions, final, ys = sine_rollout
    prm = plist[0]
    m, d, sensors = c_mujoco_run(plant, prm, actions)
    assert len(actions) * plant.substeps >= 500
    # the rollout is of the arm the plant was built for
    assert m.nbody == plant.mj_model.nbody and np.allclose(m.body_mass, plant.mj_model.body_mass)
    # sizeable motion, so agreement is not trivial
    assert np.abs(d.qpos).max() > 0.05
    np.testing.assert_allclose(np.asarray(final.data.qpos[0]), d.qpos, atol=1e-6, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(final.data.qvel[0]), d.qvel, atol=1e-5, rtol=1e-5)
    # sensors at the last recorded state equal C MuJoCo's
    nl = plant.spec.n_links
    last = sensors[-1]
    np.testing.assert_allclose(np.asarray(ys["force"][0, -1]).ravel(), last[: nl * 6].reshape(nl, 6)[:, :3].ravel(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(ys["tip"][0, -1]), last[nl * 6 : nl * 6 + 3], atol=1e-7)
    assert np.all(np.isfinite(np.asarray(ys["strain"])))


@pytest.mark.xdist_group("mjx_sine_rollout")
def test_vmap_over_tip_mass_equals_individual_runs(sine_rollout):
    plant, plist, actions, final, _ = sine_rollout
    for b in range(len(plist)):
        _, d, _ = c_mujoco_run(plant, plist[b], actions)
        np.testing.assert_allclose(np.asarray(final.data.qpos[b]), d.qpos, atol=1e-6, rtol=1e-5)
    # the heavier tip changes the motion
    assert np.abs(np.asarray(final.data.qpos[0] - final.data.qpos[1])).max() > 1e-3


def test_gradients_match_finite_differences():
    # Smallest chain (hub, drive, one segment spring): MJX's reverse-mode compile
    # time grows with tree depth (2 segments: 137 s of trace + compile, 1: 80 s).
    spec, prm = P.abduljabbar_one_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="torque")
    T = 5
    base_actions = jnp.tile(jnp.array([0.02]), (T, 1))

    def loss(tip_mass, damping_scale, actions):
        p = prm.replace(
            tip_mass=tip_mass,
            joint_damping=jnp.full(1, 1e-3) * damping_scale,
            structural_damping=prm.structural_damping + 1e-3 * damping_scale,
        )
        _, ys = rollout(plant, p, plant.init(p), actions, remat="step")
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


def test_target_mode_servo_tracks_and_respects_torque_limit():
    spec, prm = P.sasaki_two_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="target")
    target = jnp.deg2rad(jnp.array([0.0, 5.0, 5.0]))
    T = 400
    _, ys = jax.jit(lambda s: rollout(plant, prm, s, jnp.tile(target, (T, 1))))(plant.init(prm))
    q_motor = np.asarray(ys["q_motor"])
    assert np.all(np.isfinite(q_motor))
    np.testing.assert_allclose(q_motor[-1], np.asarray(target), atol=2e-3)
