"""The reach env's absolute servo-target action mode and the scripted servo baseline of ``flexjax eval``."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.plants.arm_config import ArmConfig
from flexjax.rl import evaluate as ev
from flexjax.rl.envs.reach import ReachConfig, ReachEnv
from flexjax._util.xla_flags import FUSION_ON  # the chain step compiles and runs faster fused


def _env(mode, steps=100):
    return ReachEnv(ReachConfig(arm=ArmConfig(segments=1, dynamics="chain"), episode_length=steps, action_mode=mode))


def _jit(f):
    return jax.jit(f, compiler_options=FUSION_ON)


def test_target_position_action_sets_the_servo_target_and_the_observation_carries_it():
    env = _env("target_position")
    state = _jit(env.reset)(jax.random.PRNGKey(0))  # reset traced once: eager, its static solve runs op by op
    a = jnp.array([0.5, -0.25, 2.0])  # the last one is clipped to 1
    state = _jit(env.step)(state, a)
    limit = env.config.command_limit
    np.testing.assert_allclose(state.pipeline_state.command, limit * np.array([0.5, -0.25, 1.0]), rtol=1e-12)
    np.testing.assert_allclose(state.obs[-3:], state.pipeline_state.command, rtol=1e-12)
    assert env.observation_size == _env("target_increment").observation_size


# target_increment's run is the slow set's: the same baseline through the other command mapping
@pytest.mark.parametrize("mode", ["target_position", pytest.param("target_increment", marks=pytest.mark.slow)])
def test_servo_baseline_equals_the_hand_stepped_servo_move_and_reaches(mode):
    env = _env(mode)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    traj = ev.rollout(env, None, keys, controller=ev.servo_baseline_action)
    # reference: episode 1 stepped here, the servo target moved to the target angles by hand
    reset, step = _jit(env.reset), _jit(env.step)
    state = reset(keys[1])
    angles = np.asarray(state.pipeline_state.target_angles)
    c = env.config
    command = np.zeros(3)
    for _ in range(c.episode_length):
        if mode == "target_position":
            a = angles / c.command_limit
        else:
            a = np.clip((angles - command) / c.max_increment, -1, 1)
            command = np.clip(command + c.max_increment * a, -c.command_limit, c.command_limit)
        state = step(state, jnp.asarray(a))
    # position: the target angles at once; increments: ramped by hand at the full rate
    np.testing.assert_allclose(state.pipeline_state.command, angles if mode == "target_position" else command,
                               atol=1e-12)
    np.testing.assert_allclose(traj["tip"][1, -1], np.asarray(env.plant.observe(state.info["params"],
                                                                               state.pipeline_state.arm)["tip"]),
                               atol=1e-9)
    err = np.linalg.norm(traj["tip"] - traj["target"][:, None, :], axis=-1)
    start = np.linalg.norm(np.asarray(reset(keys[0]).pipeline_state.target) - traj["tip"][0, 0])
    assert err[0, -1] < 0.8 * start  # 0.2 s in: on the way


def test_no_baseline_for_torque_actions():
    env = _env("torque")
    assert not ev.has_servo_baseline(env)
    with pytest.raises(ValueError, match="action_mode"):
        ev.servo_baseline_action(env, _jit(env.reset)(jax.random.PRNGKey(0)))
    assert ev.has_servo_baseline(_env("target_position"))
    assert math.isclose(_env("target_position").config.command_limit, math.pi / 2)


def test_job_config_action_modes_are_the_envs():
    from flexjax.rl import train

    train.TrainJobConfig(action_mode="target_position")
    with pytest.raises(ValueError, match="action_mode"):
        train.TrainJobConfig(action_mode="velocity")


def test_job_config_ppo_presets_name_the_agents():
    from flexjax.rl import train
    from flexjax.rl.agents import ppo

    assert train.PPO_PRESETS == tuple(ppo.PRESETS)  # one list (flexjax.rl.options), checked on import too
    with pytest.raises(ValueError, match="ppo_preset.*reach_episode"):
        train.TrainJobConfig(ppo_preset="reach_fast")


def test_start_box_sets_the_start_posture_and_the_default_start_is_unchanged():
    import dataclasses

    env = _env("target_position")
    key = jax.random.PRNGKey(4)
    upright = _jit(env.reset)(key)
    box = ReachEnv(dataclasses.replace(env.config, start_low=(0.3, -0.2, 0.1), start_high=(0.3, -0.2, 0.1)))
    s = _jit(box.reset)(key)
    np.testing.assert_allclose(s.pipeline_state.command, [0.3, -0.2, 0.1], rtol=1e-12)
    y = box.plant.observe(s.info["params"], s.pipeline_state.arm)
    np.testing.assert_allclose(y["q"], [0.3, -0.2, 0.1], atol=1e-12)  # links straight at the start
    np.testing.assert_allclose(y["qd"], 0.0, atol=1e-12)
    # same key, same target as the upright start; the tip starts at the rigid arm's pose
    np.testing.assert_allclose(s.pipeline_state.target, upright.pipeline_state.target, rtol=1e-12)
    np.testing.assert_allclose(y["tip"], box.forward_kinematics(box.params, jnp.array([0.3, -0.2, 0.1])), atol=1e-9)
    np.testing.assert_allclose(upright.pipeline_state.command, 0.0)
    drawn = _jit(jax.vmap(ReachEnv(dataclasses.replace(env.config, start_low=(-0.5, -0.4, -0.3),
                                                  start_high=(0.5, 0.4, 0.3))).reset))(jax.random.split(key, 64))
    c = np.asarray(drawn.pipeline_state.command)
    assert np.all(np.abs(c) <= [0.5, 0.4, 0.3]) and c.std(0).min() > 0.1
    with pytest.raises(ValueError, match="start_low"):
        dataclasses.replace(env.config, start_low=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="start_low"):
        dataclasses.replace(env.config, start_low=(0.2, 0.0, 0.0), start_high=(0.1, 0.0, 0.0))
