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
