"""The reach env in MuJoCo Playground's shape, run by Playground's own wrappers and renderer.

Playground's ``wrap_for_brax_training`` (brax's Vmap and Episode wrappers, Playground's auto-reset,
which swaps ``state.data`` back to the first reset's) drives the 1-segment arm over two short
episodes: the time limit is a truncation, each auto-reset gives a new target and arm, and
Playground's ``render_array`` draws the episode from ``state.data``. One compile of the chain arm's
step (constant strain target: no static solve).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("ml_collections")  # the config (the playground extra); Playground itself: per test

from flexjax.rl.envs.playground import PlaygroundReachEnv, default_config  # noqa: E402
from flexjax.viz import render  # noqa: E402

EPISODE = 3
B = 2
OVERRIDES = {"arm.segments": 1, "arm.dynamics": "chain", "episode_length": EPISODE, "randomize": True,
             "reward.strain_target": "constant"}


@pytest.fixture(scope="module")
def run():
    pytest.importorskip("mujoco_playground")  # not in the dev extra (pyproject.toml says why)
    from mujoco_playground import wrapper

    env = PlaygroundReachEnv(config_overrides=OVERRIDES)
    wrapped = wrapper.wrap_for_brax_training(env, episode_length=EPISODE)
    reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), B))
    states = [state]
    for _ in range(2 * EPISODE + 1):
        state = step(state, jnp.full((B, env.action_size), 0.6))
        states.append(state)
    return env, states


def test_config_is_a_configdict_with_overrides():
    from ml_collections import config_dict

    cfg = default_config()
    assert isinstance(cfg, config_dict.ConfigDict)
    assert (cfg.episode_length, cfg.arm.segments, cfg.reward.strain_target, cfg.ctrl_dt) == (500, 4, "pose", 0.002)
    env = PlaygroundReachEnv(config_overrides={"arm.segments": 1, "episode_length": 7})
    assert (env.reach.config.episode_length, env.reach.spec.n_joints, env.config.arm.segments) == (7, 3, 1)
    assert env.dt == 0.002 and env.sim_dt * env.n_substeps == pytest.approx(env.dt)
    assert env.observation_size == env.reach.observation_size and env.action_size == 3
    with pytest.raises(ValueError, match="config_overrides"):
        PlaygroundReachEnv(config_overrides={"arm.nope": 1})
    with pytest.raises(ValueError, match="ctrl_dt"):
        PlaygroundReachEnv(config_overrides={"arm.segments": 1, "ctrl_dt": 0.01})
    # the MJCF file is the model's: the same bodies and joints
    import mujoco

    m = mujoco.MjModel.from_xml_path(env.xml_path)
    assert (m.nq, m.nbody) == (env.mj_model.nq, env.mj_model.nbody)
    assert env.mjx_model.nq == env.mj_model.nq


@pytest.mark.xdist_group("playground_run")  # one worker builds the module fixture once
def test_playground_wrappers_truncate_and_redraw(run):
    _, states = run
    done = [np.asarray(s.done) for s in states]
    trunc = [np.asarray(s.info["truncation"]) for s in states]
    for i, (d, t) in enumerate(zip(done, trunc)):
        want = float(i > 0 and i % EPISODE == 0)
        np.testing.assert_array_equal(d, np.full(B, want))
        np.testing.assert_array_equal(t, np.full(B, want))
    target = lambda i: np.asarray(states[i].data.target)  # noqa: E731
    mass = lambda i: np.asarray(states[i].info["params"].tip_mass)  # noqa: E731
    # the step that ends an episode returns Playground's replayed first state; the next step draws anew
    np.testing.assert_array_equal(target(EPISODE), target(0))
    for first in (1, EPISODE + 1, 2 * EPISODE + 1):
        np.testing.assert_array_equal(np.asarray(states[first].data.t), np.ones(B))
    episodes = np.stack([target(1), target(EPISODE + 1), target(2 * EPISODE + 1)]).reshape(-1, 3)
    dist = np.linalg.norm(episodes[:, None] - episodes[None], axis=-1)
    assert np.min(dist[~np.eye(len(episodes), dtype=bool)]) > 1e-3
    masses = np.stack([mass(1), mass(EPISODE + 1), mass(2 * EPISODE + 1)])
    assert len(set(masses.ravel().tolist())) == masses.size


@pytest.mark.xdist_group("playground_run")  # one worker builds the module fixture once
def test_playground_render_array_draws_the_episode(run):
    env, states = run
    try:
        render.check_gl()
    except render.RenderBackendError as exc:
        pytest.skip(str(exc))
    # one env's states, unbatched, as Playground's rollouts hand them to render_array
    traj = [jax.tree_util.tree_map(lambda x: x[0], s) for s in states[1:EPISODE]]
    import mujoco_playground

    frames = mujoco_playground.render_array(env.mj_model, traj, height=64, width=80)
    ours = env.render(traj, height=64, width=80)
    assert len(frames) == len(ours) == len(traj) and frames[0].shape == (64, 80, 3)
    assert all(f.std() > 1.0 for f in [*frames, *ours])  # not blank
    # the same scene (env.render draws with flexjax's lighting, so not bit for bit)
    assert np.mean(np.abs(frames[-1].astype(float) - ours[-1].astype(float))) < 8.0
    # the arm moves between the first and the last state, and so do the pictures
    assert np.max(np.abs(np.asarray(traj[-1].data.qpos) - np.asarray(traj[0].data.qpos))) > 1e-4
    assert np.mean(np.abs(frames[-1].astype(float) - frames[0].astype(float))) > 0.0
