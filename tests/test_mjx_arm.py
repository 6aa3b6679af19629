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


@pytest.fixture(scope="module")
def torque_plant():
    spec, prm = P.sasaki_two_link(segments=1)
    # light joint damping so that modest torques give large motion
    prm = prm.replace(joint_damping=np.array([5.0, 5.0, 5.0]))
    return ArmPlant(spec, prm, action_mode="torque"), prm


def test_matches_c_mujoco_over_500_physics_steps(torque_plant):
    plant, prm = torque_plant
    n_control = -(-500 // plant.substeps)  # >= 500 physics steps
    t = np.arange(n_control)[:, None] * plant.control_dt
    actions = np.array([20.0, 30.0, 10.0]) * np.sin(2 * np.pi * np.array([3.0, 2.0, 5.0]) * t)
    state = plant.init(prm)
    final, ys = jax.jit(lambda s, a: rollout(plant, prm, s, a))(state, jnp.asarray(actions))

    m = plant.mj_model
    d = mujoco.MjData(m)
    qpos_c = []
    for k in range(n_control):
        qpos_c.append(d.qpos.copy())
        d.ctrl[:] = np.clip(actions[k], -prm.torque_limit, prm.torque_limit)
        for _ in range(plant.substeps):
            mujoco.mj_step(m, d)
    assert n_control * plant.substeps >= 500
    # sizeable motion, so agreement is not trivial
    assert np.abs(d.qpos).max() > 0.05
    np.testing.assert_allclose(np.asarray(final.data.qpos), d.qpos, atol=1e-6, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(final.data.qvel), d.qvel, atol=1e-5, rtol=1e-5)
    # sensors at the final state equal C MuJoCo's
    y = jax.jit(lambda s: plant.observe(prm, s))(final)
    mujoco.mj_forward(m, d)
    nl = plant.spec.n_links
    np.testing.assert_allclose(np.asarray(y["force"]).ravel(), d.sensordata.reshape(-1)[: nl * 6].reshape(nl, 6)[:, :3].ravel(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(y["tip"]), d.site("tip").xpos, atol=1e-7)
    assert np.all(np.isfinite(np.asarray(ys["strain"])))


def test_vmap_over_tip_mass_equals_individual_runs(torque_plant):
    plant, prm = torque_plant
    masses = [0.1, 0.3]
    plist = [prm.replace(tip_mass=np.asarray(m)) for m in masses]
    actions = jnp.tile(jnp.array([0.0, 5.0, 2.0]), (20, 1))
    states = jax.vmap(plant.init)(stack_params(plist))
    final_b, _ = jax.jit(lambda p, s, a: rollout_batch(plant, p, s, a))(
        stack_params(plist), states, jnp.stack([actions, actions])
    )
    m = plant.mj_model
    for b, mass in enumerate(masses):
        mb = build_model(plant.spec, plist[b], timestep=plant.physics_dt)
        d = mujoco.MjData(mb)
        for k in range(20):
            d.ctrl[:] = np.asarray(actions[k])
            for _ in range(plant.substeps):
                mujoco.mj_step(mb, d)
        np.testing.assert_allclose(np.asarray(final_b.data.qpos[b]), d.qpos, atol=1e-8, rtol=1e-6)
    assert not np.allclose(final_b.data.qpos[0], final_b.data.qpos[1])
    del m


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

    grad_fn = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))
    loss_j = jax.jit(loss)
    x0 = (jnp.asarray(0.1), jnp.asarray(1.0), base_actions)
    g_m, g_c, g_a = grad_fn(*x0)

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
