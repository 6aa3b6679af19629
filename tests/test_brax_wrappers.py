"""FreshAutoResetWrapper: new targets / arms per episode, brax's AutoReset contract otherwise.

Reference: brax's own ``envs.training.wrap`` on the same env and keys (same
rewards, dones and episode sums until the first reset; brax then replays the
first target, ours draws a new one)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")

from brax.envs.wrappers import training as brax_training  # noqa: E402

from flexjax import xla_flags  # noqa: E402
from flexjax.agents import brax_wrappers  # noqa: E402
from flexjax.envs.reach import ReachConfig, ReachEnv  # noqa: E402

EPISODE = 3
B = 4


def _run(wrapped, steps):
    # the chain step's env compiles and runs faster with XLA:CPU fusion on, as training jits it
    jit = functools.partial(jax.jit, compiler_options=xla_flags.compiler_options(wrapped.unwrapped.plant))
    reset, step = jit(wrapped.reset), jit(wrapped.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), B))
    states = [state]
    for _ in range(steps):
        state = step(state, jnp.full((B, 3), 0.5))
        states.append(state)
    return states


def test_new_target_and_arm_each_episode_with_brax_contract():
    env = ReachEnv(ReachConfig(segments=1, dynamics="chain", episode_length=100, randomize=True))
    ours = _run(brax_wrappers.wrap(env, episode_length=EPISODE), 2 * EPISODE)
    theirs = _run(brax_training.wrap(env, episode_length=EPISODE), 2 * EPISODE)
    target = lambda s: np.asarray(s.pipeline_state.target)  # noqa: E731
    tip_mass = lambda s: np.asarray(s.info["params"].tip_mass)  # noqa: E731

    first, end = ours[0], ours[EPISODE]
    # the first episode is brax's, step for step
    np.testing.assert_array_equal(target(first), target(theirs[0]))
    for a, b in zip(ours[1:EPISODE + 1], theirs[1:EPISODE + 1]):
        np.testing.assert_allclose(np.asarray(a.reward), np.asarray(b.reward), rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(a.done), np.asarray(b.done))
    np.testing.assert_array_equal(np.asarray(end.done), np.ones(B))
    np.testing.assert_allclose(np.asarray(end.info["episode_metrics"]["sum_reward"]),
                               np.asarray(theirs[EPISODE].info["episode_metrics"]["sum_reward"]), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(end.info["truncation"]), np.ones(B))

    # brax restarts every env at its first target and arm; ours draws new ones, all different
    np.testing.assert_array_equal(target(theirs[EPISODE]), target(first))
    assert np.all(np.linalg.norm(target(end) - target(first), axis=1) > 1e-3)
    assert np.all(tip_mass(end) != tip_mass(first))
    # the new episode starts at rest in the vertical posture, its obs is the reset's (t = 0)
    np.testing.assert_array_equal(np.asarray(end.pipeline_state.t), np.zeros(B))
    np.testing.assert_allclose(np.asarray(end.pipeline_state.arm.data.qvel), 0.0, atol=0)
    np.testing.assert_allclose(np.asarray(end.obs)[:, 13:16], target(end), rtol=1e-6)  # obs: q qd strain tip target

    # and runs on: counters restart, the second episode ends on time with yet other targets
    np.testing.assert_array_equal(np.asarray(ours[EPISODE + 1].info["steps"]), np.ones(B))
    last = ours[2 * EPISODE]
    np.testing.assert_array_equal(np.asarray(last.done), np.ones(B))
    assert np.all(np.linalg.norm(target(last) - target(end), axis=1) > 1e-3)
