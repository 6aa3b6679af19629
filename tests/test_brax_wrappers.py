"""FreshAutoResetWrapper: new targets / arms per episode, brax's AutoReset contract otherwise.

Reference: brax's own ``envs.training.wrap`` on the same env and keys (same
rewards, dones and episode sums until the first reset; brax then replays the
first target, ours draws a new one). The step-for-step comparison runs on the
toy point mass (a compile of seconds); the reach arm is wrapped by ours alone
(one compile of the chain step), for what only it has: a randomised arm
(``info['params']``) drawn anew per episode and its upright start.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")

from brax.envs.wrappers import training as brax_training  # noqa: E402

from flexjax.plants.arm_config import ArmConfig
from flexjax._util import xla_flags  # noqa: E402
from flexjax.rl.agents import brax_wrappers  # noqa: E402
from flexjax.rl.envs.reach import ReachConfig, ReachEnv  # noqa: E402
from flexjax.rl.envs.toy import PointMassReach  # noqa: E402

EPISODE = 3
B = 4


def _run(wrapped, steps):
    # the chain step's env compiles and runs faster with XLA:CPU fusion on, as training jits it
    plant = getattr(wrapped.unwrapped, "plant", None)
    jit = functools.partial(jax.jit, compiler_options=xla_flags.compiler_options(plant))
    reset, step = jit(wrapped.reset), jit(wrapped.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), B))
    states = [state]
    for _ in range(steps):
        state = step(state, jnp.full((B, wrapped.action_size), 0.5))
        states.append(state)
    return states


def _target(s):
    return np.asarray(s.pipeline_state.target)


def test_first_episode_is_brax_then_new_targets_each_episode():
    env = PointMassReach()
    ours = _run(brax_wrappers.wrap(env, episode_length=EPISODE), 2 * EPISODE)
    theirs = _run(brax_training.wrap(env, episode_length=EPISODE), 2 * EPISODE)

    first, end = ours[0], ours[EPISODE]
    # the first episode is brax's, step for step
    np.testing.assert_array_equal(_target(first), _target(theirs[0]))
    for a, b in zip(ours[1:EPISODE + 1], theirs[1:EPISODE + 1]):
        np.testing.assert_allclose(np.asarray(a.reward), np.asarray(b.reward), rtol=1e-12)
        np.testing.assert_array_equal(np.asarray(a.done), np.asarray(b.done))
    np.testing.assert_array_equal(np.asarray(end.done), np.ones(B))
    np.testing.assert_allclose(np.asarray(end.info["episode_metrics"]["sum_reward"]),
                               np.asarray(theirs[EPISODE].info["episode_metrics"]["sum_reward"]), rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(end.info["truncation"]), np.ones(B))

    # brax restarts every env at its first target; ours draws new ones, all different
    np.testing.assert_array_equal(_target(theirs[EPISODE]), _target(first))
    assert np.all(np.linalg.norm(_target(end) - _target(first), axis=1) > 1e-3)
    # the new episode is a reset's: t = 0, at rest, its obs from its own start
    np.testing.assert_array_equal(np.asarray(end.pipeline_state.t), np.zeros(B))
    np.testing.assert_array_equal(np.asarray(end.pipeline_state.vel), np.zeros((B, 2)))
    np.testing.assert_allclose(np.asarray(end.obs)[:, 4:6], _target(end) - np.asarray(end.pipeline_state.pos),
                               rtol=1e-12)

    # and runs on: counters restart, the second episode ends on time with yet other targets
    np.testing.assert_array_equal(np.asarray(ours[EPISODE + 1].info["steps"]), np.ones(B))
    last = ours[2 * EPISODE]
    np.testing.assert_array_equal(np.asarray(last.done), np.ones(B))
    assert np.all(np.linalg.norm(_target(last) - _target(end), axis=1) > 1e-3)
    np.testing.assert_allclose(np.asarray(last.info["episode_metrics"]["sum_reward"]),
                               sum(np.asarray(s.reward) for s in ours[EPISODE + 1:]), rtol=1e-12)


def test_reach_arm_new_target_and_randomised_arm_each_episode():
    env = ReachEnv(ReachConfig(arm=ArmConfig(segments=1, dynamics="chain"), episode_length=100, randomize=True))
    ours = _run(brax_wrappers.wrap(env, episode_length=EPISODE), EPISODE)
    tip_mass = lambda s: np.asarray(s.info["params"].tip_mass)  # noqa: E731
    first, end = ours[0], ours[EPISODE]
    # the episode ends on time: new targets and new arms, all different
    assert np.all(np.asarray(end.done) == 1) and np.all(np.asarray(ours[EPISODE - 1].done) == 0)
    assert np.all(np.linalg.norm(_target(end) - _target(first), axis=1) > 1e-3)
    assert np.all(tip_mass(end) != tip_mass(first)) and len(set(tip_mass(end))) == B
    # the new episode starts at rest in the vertical posture, its obs is the reset's (t = 0)
    np.testing.assert_array_equal(np.asarray(end.pipeline_state.t), np.zeros(B))
    np.testing.assert_allclose(np.asarray(end.pipeline_state.arm.data.qvel), 0.0, atol=0)
    np.testing.assert_allclose(np.asarray(end.pipeline_state.command), 0.0, atol=0)
    np.testing.assert_allclose(np.asarray(end.obs)[:, 13:16], _target(end), rtol=1e-6)  # obs: q qd strain tip target
    np.testing.assert_allclose(np.asarray(end.obs)[:, 10:13], np.tile([0, 0, 0.88], (B, 1)), atol=1e-6)


@pytest.mark.parametrize("env_limit", [EPISODE, 10 * EPISODE])
def test_a_time_limit_is_a_truncation_whichever_wrapper_sets_it(env_limit):
    """brax's EpisodeWrapper writes ``truncation = 1 - done`` at its limit, so an env that ends its own
    episode on time (the reach arm and the toy, ``done = truncation = 1``) got truncation 0 there, and PPO
    took every time limit for a termination (no bootstrap). flexjax's wrap keeps the env's truncation."""
    from flexjax.rl.envs.toy import PointMassConfig

    env = PointMassReach(PointMassConfig(episode_length=env_limit))
    for fresh in (True, False):
        states = _run(brax_wrappers.wrap(env, episode_length=EPISODE, fresh_resets=fresh), EPISODE)
        for s in states[1:EPISODE]:
            np.testing.assert_array_equal(np.asarray(s.info["truncation"]), np.zeros(B))
        np.testing.assert_array_equal(np.asarray(states[EPISODE].done), np.ones(B))
        np.testing.assert_array_equal(np.asarray(states[EPISODE].info["truncation"]), np.ones(B))
    if env_limit == EPISODE:  # what brax's own wrap gives there
        theirs = _run(brax_training.wrap(env, episode_length=EPISODE), EPISODE)
        np.testing.assert_array_equal(np.asarray(theirs[EPISODE].info["truncation"]), np.zeros(B))
