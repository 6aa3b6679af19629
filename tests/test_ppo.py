"""Brax PPO wiring: runs on the toy env, and its export matches brax's inference."""

import collections
import contextlib
import logging
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")

from flexjax.rl import export  # noqa: E402
from flexjax.rl.agents import networks as nets  # noqa: E402
from flexjax.rl.agents import ppo  # noqa: E402
from flexjax.rl.envs.toy import PointMassReach  # noqa: E402


# One config for the toy PPO runs, so that they share brax's compiled programs
# (~50 s each on 2 cores) through the persistent cache.
_TOY_CONFIG = ppo.PPOConfig(num_envs=8, episode_length=50, unroll_length=10, batch_size=8, num_minibatches=4,
                            num_updates_per_batch=1, num_evals=4, num_eval_envs=4, policy_hidden=(16, 16),
                            value_hidden=(16, 16), activation="swish")


@contextlib.contextmanager
def _lowerings():
    """Count JAX's "Compiling <fn> with global shapes and types ..." messages by function and types.

    They are logged at every lowering, also when the persistent cache then has the executable, so a
    recompile shows up on a warm cache too. The shardings after "Argument mapping" are left out:
    a jit that lowers twice for the same types is compiling again for a sharding or commitment change.
    """
    seen = collections.Counter()

    class Handler(logging.Handler):
        def emit(self, record):
            m = re.match(r"Compiling (\S+) with global shapes and types (.*?)\. Argument mapping", record.getMessage())
            if m:
                seen[m.groups()] += 1

    handler = Handler()
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles(True):
            yield seen
    finally:
        logger.removeHandler(handler)


@pytest.mark.xdist_group("ppo_toy")  # one worker, one compile (README: --dist loadgroup)
def test_train_ppo_and_export_match_brax_inference(tmp_path):
    env = PointMassReach()
    cfg = _TOY_CONFIG
    seen = []
    with _lowerings() as lowered:
        snap, metrics, make_policy, params = ppo.train_ppo(env, cfg, num_timesteps=3000, seed=1,
                                                           progress_fn=seen.append, return_brax=True)
    # brax_compat: neither the training epoch (pmap) nor the evaluator's unroll is compiled again on a
    # later epoch / evaluation (4 evaluations and 3 epochs here)
    assert sum(n for (fn, _), n in lowered.items() if fn == "jit(generate_eval_unroll)") == 1, lowered
    assert all(n == 1 for (fn, _), n in lowered.items() if fn == "jit(_fun)"), lowered  # brax's pmaps
    assert seen and seen[-1]["steps"] >= 3000 and "eval/episode_reward" in metrics
    assert seen[-1]["steps"] == ppo.brax_timesteps(cfg, 3000) == 3 * 4 * 320  # 3 epochs x 4 steps of 8*10*4
    assert snap.action_transform == "tanh" and snap.action_size == 2 and snap.obs_size == 6
    path = export.export_policy(tmp_path / "ppo.npz", snap, meta={"trainer": "brax_ppo"})
    pol = export.NumpyPolicy(path)
    obs = np.random.default_rng(0).normal(scale=2.0, size=(32, 6))
    brax_act, _ = make_policy(params, deterministic=True)(jnp.asarray(obs), jax.random.PRNGKey(0))
    brax_act = np.asarray(brax_act)
    np.testing.assert_allclose(pol(obs), brax_act, atol=1e-5, rtol=0)
    np.testing.assert_allclose(np.asarray(nets.deterministic_action(snap, jnp.asarray(obs))), brax_act, atol=1e-5)
    # the normaliser is non-trivial, so the comparison checks it too
    assert np.max(np.abs(pol.obs_mean)) > 1e-3 and np.max(np.abs(pol.obs_std - 1)) > 1e-3


def test_ppo_config_checks_and_presets():
    with pytest.raises(ValueError, match="num_envs"):
        ppo.PPOConfig(num_envs=3, batch_size=8, num_minibatches=4)
    with pytest.raises(ValueError, match="learning_rate"):
        ppo.PPOConfig(learning_rate=-1.0)
    with pytest.raises(ValueError, match="preset"):
        ppo.preset("nope")
    assert ppo.preset("reach").episode_length == 500
    rep = ppo.preset("reach_rep10")  # 500-step episodes of 50 decisions; 10 * 10 * batch * minibatches per SGD pass
    assert (rep.action_repeat, rep.episode_length % rep.action_repeat) == (10, 0)
    assert ppo.env_steps_per_training_step(rep) == 256 * 10 * 32 * 10
    # whole episodes, one unroll of every env per SGD pass, also at other env counts
    from flexjax.rl import train
    from flexjax.rl.envs.toy import PointMassConfig

    env = PointMassReach(PointMassConfig(episode_length=500))
    for n in (64, 1024, 4096):
        job = train.TrainJobConfig(algo="ppo", env="toy", num_envs=n, ppo_preset="reach_episode")
        cfg = train.make_agent_config(job, env)
        assert cfg.unroll_length * cfg.action_repeat == cfg.episode_length == 500
        assert cfg.batch_size * cfg.num_minibatches == n, n
        assert cfg.batch_size == 16, n  # the preset's minibatch: as many gradient steps per env step
    # a minibatch count of the user's own is kept, the batch fitted to it
    job = train.TrainJobConfig(algo="ppo", env="toy", num_envs=1024, ppo_preset="reach_episode",
                               agent={"num_minibatches": 8})
    cfg = train.make_agent_config(job, env)
    assert (cfg.batch_size, cfg.num_minibatches) == (128, 8)
    # a preset batch that already fits is left alone (reach_rep10: 256 x 32 rows)
    job = train.TrainJobConfig(algo="ppo", env="toy", num_envs=1024, ppo_preset="reach_rep10")
    cfg = train.make_agent_config(job, env)
    assert (cfg.batch_size, cfg.num_minibatches) == (256, 32)


def test_start_line_states_the_sgd_shape():
    from flexjax.rl import train
    from flexjax.rl.envs.toy import PointMassConfig

    env = PointMassReach(PointMassConfig(episode_length=500))
    job = train.TrainJobConfig(algo="ppo", env="toy", num_envs=1024, ppo_preset="reach_episode")
    line = train._start_line(job, env, train.make_agent_config(job, env))
    # 1024 unrolls of 50 decisions x 10 repeats
    assert "1024 envs (per training step 512,000 env steps, 8 epochs of 64 minibatches of 16 unrolls)" in line


@pytest.mark.xdist_group("ppo_toy")
def test_stop_fn_ends_training_after_that_evaluation_with_its_params():
    env = PointMassReach()
    cfg = _TOY_CONFIG
    seen, hooked = [], []
    snap, metrics = ppo.train_ppo(env, cfg, num_timesteps=3000, seed=0, progress_fn=seen.append,
                                  policy_params_fn=lambda step, mp, params: hooked.append((step, params)),
                                  stop_fn=lambda row: True)
    # brax's initial eval (step 0) never stops; the first training epoch's evaluation does
    assert [r["steps"] for r in seen][0] == 0 and len(seen) == 2 and 0 < seen[-1]["steps"] < 3000
    assert metrics["stopped_early"] is True and metrics["steps"] == seen[-1]["steps"]
    step, params = hooked[-1]
    assert step == seen[-1]["steps"]
    want = ppo.brax_params_to_snapshot(params, 2, cfg)
    for a, b in zip(jax.tree.leaves(snap.params), jax.tree.leaves(want.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("action_repeat", [1, 3])
def test_progress_row_metric_is_the_mean_over_policy_steps(action_repeat):
    """flexjax train's PPO row divides brax's summed eval metric by the policy steps, not the env steps.

    Reference: brax's own Eval / Episode wrappers on the toy env, and the mean of
    the metric over the policy steps computed here from the same states."""
    from brax.envs.wrappers import training as brax_training

    from flexjax.rl.envs.toy import PointMassConfig, PointMassReach
    from flexjax.rl.train import _standard_row

    length, n = 12, 2
    env = brax_training.EvalWrapper(brax_training.wrap(PointMassReach(PointMassConfig(episode_length=100)),
                                                       episode_length=length, action_repeat=action_repeat))
    state = env.reset(jax.random.split(jax.random.PRNGKey(0), n))
    seen = []
    for _ in range(length // action_repeat):
        state = env.step(state, jnp.full((n, 2), 0.3))
        seen.append(np.asarray(state.metrics["distance"]))
    ev = state.info["eval_metrics"]
    m = {"eval/episode_distance": float(np.mean(ev.episode_metrics["distance"])),
         "eval/avg_episode_length": float(np.mean(ev.episode_steps)), "steps": 1}
    row = _standard_row(m, "ppo", episode_length=length, action_repeat=action_repeat)
    np.testing.assert_allclose(row["distance"], np.mean(seen), rtol=1e-5)


def test_normal_distribution_and_obs_clip_export_brax_action_and_resume(tmp_path):
    """``distribution: normal`` (state-independent std, as TRPO's) and ``obs_clip`` through ``flexjax
    train``: the exported policy is brax's deterministic action (on clipped normalised observations)
    clipped to the env's box, and the PPO checkpoint of that network loads for ``--resume``.

    Reference: brax's own inference function on the checkpoint's raw params."""
    import dataclasses
    import json
    import math

    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    from flexjax.cli import main as cli
    from flexjax.rl import train
    from flexjax.rl.agents import checkpoint as ckpt

    out = tmp_path / "normal"
    agent = {f: getattr(_TOY_CONFIG, f) for f in ("unroll_length", "batch_size", "num_minibatches",
                                                   "num_updates_per_batch", "num_eval_envs", "activation")}
    agent.update(num_evals=2, policy_hidden=[16, 16], value_hidden=[16, 16], distribution="normal", obs_clip=1.5)
    base = ["train", "--algo", "ppo", "--env", "toy", "--num-envs", "8", "--agent", json.dumps(agent),
            "--checkpoint-every", "1", "--out", str(out), "--quiet"]
    assert cli.main(base + ["--timesteps", "320"]) == 0
    policy = export.NumpyPolicy(out / "policy.npz")
    assert policy.action_transform == "clip" and policy.log_std is not None and policy.obs_clip == 1.5

    job = train.TrainJobConfig.from_dict(json.loads((out / "config.json").read_text())["job"])
    env = train.make_env(job)
    cfg = train.make_agent_config(job, env)
    latest = ckpt.latest_checkpoint(out / "checkpoints")
    template, _ = train._ppo_checkpoint_tree(env, cfg, train._ppo_template(env, cfg))
    tree, meta = ckpt.load_checkpoint(latest, template)
    assert meta["env_steps"] == 320
    log_std = np.asarray(tree["brax"][1]["params"]["std_logparam"]["log_value"])
    np.testing.assert_allclose(np.asarray(tree["policy"]["log_std"]), log_std, rtol=1e-6)

    networks = ppo.make_networks(cfg, 6, 2, running_statistics.normalize)
    obs = np.random.default_rng(1).normal(scale=3.0, size=(64, 6))
    brax_act, _ = ppo_networks.make_inference_fn(networks)(tree["brax"][:2], deterministic=True)(
        jnp.asarray(obs), jax.random.PRNGKey(0))
    np.testing.assert_allclose(policy(obs), np.clip(np.asarray(brax_act), -1, 1), atol=1e-5, rtol=0)
    # the clip is in force: these observations reach it, and without it brax's action differs
    assert np.mean(np.abs((obs - policy.obs_mean) / policy.obs_std) > 1.5) > 0.1
    unclipped = ppo.make_networks(dataclasses.replace(cfg, obs_clip=math.inf), 6, 2, running_statistics.normalize)
    free_act, _ = ppo_networks.make_inference_fn(unclipped)(tree["brax"][:2], deterministic=True)(
        jnp.asarray(obs), jax.random.PRNGKey(0))
    assert np.max(np.abs(np.asarray(free_act) - np.asarray(brax_act))) > 1e-4

    # a warm start (brax's ppo.train restores no Adam state), but a reproducible one: the same checkpoint
    # resumed twice gives the same policy, with a PRNG stream of its own (flexjax.rl.train.resume_seed)
    import shutil

    twin = tmp_path / "twin"
    shutil.copytree(out, twin)
    assert cli.main(base + ["--timesteps", "640", "--resume"]) == 0
    assert ckpt.read_metadata(ckpt.latest_checkpoint(out / "checkpoints"))["env_steps"] == 640
    assert cli.main(base[:-3] + ["--out", str(twin), "--quiet", "--timesteps", "640", "--resume"]) == 0
    with np.load(out / "policy.npz") as a, np.load(twin / "policy.npz") as b:
        for k in a.files:
            if a[k].dtype.kind == "f":
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert train.resume_seed(0, 320) != 0

