"""The reach arm under brax's own tools: ``ppo.train`` with brax's ``envs.training.wrap``.

What brax's wrappers must find in the env: the episode limit left to brax's EpisodeWrapper (so
``truncation = 1`` at the limit, a time limit PPO bootstraps), a new target and a new randomised arm
after every one of brax's auto-resets (which replay the first reset's state), and ``env.sys`` /
``env.randomization_fn()`` for brax's DomainRandomizationVmapWrapper. The run is brax's own
(``brax_compat.patched()`` is the one compatibility call); a recording wrapper outside brax's
wrap reads every training step's state through ``jax.debug.callback``.

Cost: one compile of brax's training epoch around the 1-segment chain arm, with the constant
strain target (no static solve in reset or in the step's draw).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")

from brax.envs.base import Wrapper  # noqa: E402
from brax.envs.wrappers import training as brax_training  # noqa: E402

from flexjax.plants.arm_config import ArmConfig  # noqa: E402
from flexjax.rl.agents import brax_compat  # noqa: E402
from flexjax.rl.envs import randomize as rnd  # noqa: E402
from flexjax.rl.envs.reach import ReachConfig, ReachEnv  # noqa: E402
from flexjax.rl.envs.rewards import RewardConfig  # noqa: E402

EPISODE = 4
NUM_ENVS = 4
EPOCHS = 3  # one training step (one unroll of EPISODE steps per env) each: 3 episodes per env


def _env(**kw):
    kw.setdefault("randomize", True)
    return ReachEnv(ReachConfig(arm=ArmConfig(segments=1, dynamics="chain"), episode_length=EPISODE,
                                reward=RewardConfig(strain_target="constant"), **kw))


class _Record(Wrapper):
    """Outside brax's wrap: hands each training step's (batched) state to the host."""

    def __init__(self, env, rows):
        super().__init__(env)
        self._rows = rows

    def step(self, state, action):
        state = self.env.step(state, action)
        info = state.info

        def log(steps, done, trunc, target, tip_mass):
            if np.shape(done)[-1] == NUM_ENVS:  # the training envs (the evaluator's are not run)
                self._rows.append(dict(steps=np.asarray(steps), done=np.asarray(done), trunc=np.asarray(trunc),
                                       target=np.asarray(target), tip_mass=np.asarray(tip_mass)))

        jax.debug.callback(log, info["steps"], state.done, info["truncation"], state.pipeline_state.target,
                           info["params"].tip_mass)
        return state


@pytest.fixture(scope="module")
def brax_run():
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train

    env = _env()
    rows = []

    def wrap_env_fn(env, **kw):  # brax's own wrap, observed from outside
        return _Record(brax_training.wrap(env, **kw), rows)

    def factory(obs_size, action_size, preprocess_observations_fn):
        return ppo_networks.make_ppo_networks(obs_size, action_size,
                                              preprocess_observations_fn=preprocess_observations_fn,
                                              policy_hidden_layer_sizes=(8,), value_hidden_layer_sizes=(8,))

    with brax_compat.patched():
        make_policy, params, _ = ppo_train.train(
            environment=env, num_timesteps=EPOCHS * NUM_ENVS * EPISODE, num_envs=NUM_ENVS,
            episode_length=EPISODE, unroll_length=EPISODE, batch_size=NUM_ENVS, num_minibatches=1,
            num_updates_per_batch=1, num_evals=EPOCHS + 1, run_evals=False, normalize_observations=True,
            network_factory=factory, wrap_env_fn=wrap_env_fn, seed=0)
    return env, rows, make_policy, params


@pytest.mark.xdist_group("brax_run")  # one worker trains the module fixture once
def test_brax_ppo_train_flags_truncation_at_the_limit(brax_run):
    _, rows, make_policy, params = brax_run
    assert len(rows) == EPOCHS * EPISODE  # the training steps, one row per step of all envs
    for r in rows:
        at_limit = r["steps"] >= EPISODE
        # brax's EpisodeWrapper ends every episode on time and calls it a truncation, not a termination
        np.testing.assert_array_equal(r["done"], at_limit.astype(float))
        np.testing.assert_array_equal(r["trunc"], at_limit.astype(float))
    assert sum(int(r["done"].sum()) for r in rows) == EPOCHS * NUM_ENVS
    act, _ = make_policy(params, deterministic=True)(jnp.zeros((1, 22)), jax.random.PRNGKey(0))
    assert act.shape == (1, 3) and bool(jnp.all(jnp.isfinite(act)))


@pytest.mark.xdist_group("brax_run")  # one worker trains the module fixture once
def test_brax_autoresets_draw_new_targets_and_arms(brax_run):
    _, rows, _, _ = brax_run
    # each episode's target and arm, read at its first step (a replayed start is redrawn by that step)
    firsts = [r for r in rows if np.all(r["steps"] == 1)]
    assert len(firsts) == EPOCHS
    targets = np.stack([r["target"] for r in firsts])  # [episode, env, 3]
    masses = np.stack([r["tip_mass"] for r in firsts])  # [episode, env]
    # within an episode the target and arm hold still (the step that ends it returns the replayed start)
    for i, r in enumerate(rows):
        if 1 < int(r["steps"][0]) < EPISODE:
            np.testing.assert_array_equal(r["target"], targets[i // EPISODE])
            np.testing.assert_array_equal(r["tip_mass"], masses[i // EPISODE])
    # every (episode, env) has its own target and its own arm: across resets and across envs
    flat = targets.reshape(-1, 3)
    dist = np.linalg.norm(flat[:, None] - flat[None], axis=-1)
    assert np.min(dist[~np.eye(len(flat), dtype=bool)]) > 1e-3, dist
    assert len(set(masses.ravel().tolist())) == masses.size
    lo, hi = rnd.RandomizationConfig().tip_mass
    assert np.all((masses >= lo) & (masses <= hi))


def test_randomization_fn_gives_brax_one_arm_per_env():
    """``env.randomization_fn()`` under brax's DomainRandomizationVmapWrapper: each env resets on its own
    arm, the one ``randomize`` draws from that env's key (independent reference: the draw itself)."""
    env = _env(randomize=False)
    keys = jax.random.split(jax.random.PRNGKey(3), NUM_ENVS)
    fn = env.randomization_fn()
    wrapped = brax_training.wrap(env, episode_length=EPISODE, randomization_fn=lambda sys: fn(sys, keys))
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), NUM_ENVS))
    got = state.info["params"]
    for i, k in enumerate(keys):
        want = rnd.randomize(env.params, k, rnd.RandomizationConfig())
        for name in ("tip_mass", "drive_stiffness", "torque_limit"):
            np.testing.assert_allclose(np.asarray(getattr(got, name))[i], np.asarray(getattr(want, name)), rtol=1e-12)
    assert len(set(np.asarray(got.tip_mass).tolist())) == NUM_ENVS
    assert env.sys is env.params  # brax's wrapper put the nominal arm back
    with pytest.raises(ValueError, match="rng"):
        fn(env.params, keys[0])
    stiff = rnd.RandomizationConfig(tip_mass=(0.0, 0.2), drive_stiffness_scale=(1.0, 30.0))
    with pytest.raises(ValueError, match="randomization_fn"):
        env.randomization_fn(stiff)


def test_episode_limit_is_checked_and_auto_by_default():
    assert ReachConfig().episode_limit == "auto"
    with pytest.raises(ValueError, match="episode_limit"):
        ReachConfig(episode_limit="brax")
