"""C MuJoCo references for the MJX arm tests (the plant's servo law written out in numpy)."""

import mujoco
import numpy as np

from flexjax.model.mjcf import build_model


def c_mujoco_servo_run(plant, prm, targets):
    """C MuJoCo with the servo law written out in numpy (the two-link arm, docs/physics.md: PI on the motor angle with
    velocity feedback; output clipped to the torque limit, integrator frozen while saturated),
    evaluated every physics step; sensordata before each control step (as ``rollout``'s ys)."""
    m = build_model(plant.spec, prm, timestep=plant.physics_dt)
    d = mujoco.MjData(m)
    q_idx, v_idx = np.array(plant.layout.motor_qpos()), np.array(plant.layout.motor_dofs())
    kp, ki, kd, limit = (np.asarray(x) for x in (prm.servo_kp, prm.servo_ki, prm.servo_kd, prm.torque_limit))
    integral = np.zeros(len(q_idx))
    sensors, saturated = [], False
    for target in targets:
        mujoco.mj_forward(m, d)
        sensors.append(d.sensordata.copy())
        for _ in range(plant.substeps):
            error = target - d.qpos[q_idx]
            raw = kp * error + ki * (integral + error * plant.physics_dt) - kd * d.qvel[v_idx]
            d.ctrl[:] = np.clip(raw, -limit, limit)
            over = np.abs(raw) > limit
            saturated |= bool(over.any())
            integral = np.where(over, integral, integral + error * plant.physics_dt)
            mujoco.mj_step(m, d)
    return m, d, np.array(sensors), saturated


def servo_run_against_c_mujoco(plant, prm, T: int = 400):
    """A 400-step servo run of ``plant`` (three joint targets swinging at 3, 2 and 5 Hz, saturating
    the torque) held to C MuJoCo: qpos within 1e-9, qvel and ctrl within 1e-7, the same time.
    Returns the plant's final state."""
    import jax
    import jax.numpy as jnp
    import pytest

    t = np.arange(T)[:, None] * plant.control_dt
    targets = np.deg2rad([20.0, 30.0, 10.0]) * np.sin(2 * np.pi * np.array([3.0, 2.0, 5.0]) * t)
    run = jax.jit(lambda s, a: jax.lax.scan(lambda s, a: (plant.step(prm, s, a), None), s, a)[0])
    final = run(plant.init(prm), jnp.asarray(targets))
    _, d, _, saturated = c_mujoco_servo_run(plant, prm, targets)
    assert saturated and T * plant.substeps >= 2000 and np.abs(d.qpos).max() > 0.05
    np.testing.assert_allclose(np.asarray(final.data.qpos), d.qpos, atol=1e-9)
    np.testing.assert_allclose(np.asarray(final.data.qvel), d.qvel, atol=1e-7)
    np.testing.assert_allclose(np.asarray(final.data.ctrl), d.ctrl, atol=1e-7)
    assert float(final.data.time) == pytest.approx(d.time)
    return final
