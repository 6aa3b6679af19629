"""``flexjax train`` / ``eval`` / ``export`` end to end on the toy env (and a slow tiny reach eval)."""

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.plants.arm_config import ArmConfig
from flexjax.cli import main as cli
from flexjax.rl.agents import checkpoint as ckpt
from flexjax.rl.agents import networks as nets
from flexjax.rl.agents import trpo
from flexjax.rl.envs.toy import PointMassReach
from flexjax.rl.export import NumpyPolicy, export_policy

# small nets so that 40 iterations visibly learn on CPU (tests/test_trpo.py's TOY: two more runs of the same
# compiled iteration); a larger trust region (max_kl 0.05) made it seed-sensitive at this batch (8 of seeds 0-11
# learned; 12 of 12 with 32 or 64 envs: docs/train.md)
AGENT = {"policy_hidden": [32, 32], "value_hidden": [32, 32], "value_lr": 3e-3}


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy_trpo")
    rc = cli.main(["train", "--algo", "trpo", "--env", "toy", "--num-envs", "16", "--timesteps", "32000",
                   "--checkpoint-every", "20", "--agent", json.dumps(AGENT), "--seed", "0", "--out", str(out),
                   "--quiet"])
    assert rc == 0
    return out


@pytest.mark.xdist_group("trpo_toy_learn")  # one worker trains toy_run once
def test_train_toy_trpo_improves_and_writes_outputs(toy_run):
    rows = _rows(toy_run / "progress.csv")
    assert [int(r["iteration"]) for r in rows] == list(range(1, 41))
    assert int(rows[-1]["steps"]) == 32000
    ret = np.array([float(r["episode_return"]) for r in rows])
    # the initial policy scores ~22 of a possible ~50; a learnt one settles on the target
    assert ret[-5:].mean() > ret[:5].mean() + 8.0, ret
    dist = np.array([float(r["distance"]) for r in rows])  # env_final/distance: where episodes ended
    assert dist[-5:].mean() < 0.5 * dist[:5].mean()
    assert all(float(r["kl"]) <= 0.01 + 1e-9 for r in rows)
    cfg = json.loads((toy_run / "config.json").read_text())
    assert cfg["job"]["algo"] == "trpo" and cfg["agent"]["max_kl"] == 0.01 and cfg["agent"]["num_envs"] == 16
    assert cfg["agent"]["unroll_length"] == 50  # the toy episode length
    pol = NumpyPolicy(toy_run / "policy.npz")
    assert pol.obs_size == 6 and pol.action_size == 2 and pol.meta["env"] == "toy" and pol.meta["steps"] == 32000
    assert [p.endswith("ckpt_0000000040") for p in ckpt.list_checkpoints(toy_run / "checkpoints")][-1]
    assert (toy_run / "progress.png").stat().st_size > 5000  # the learning curves


def test_progress_plot_refuses_rows_without_steps_or_metrics(tmp_path):
    from flexjax.viz import plots

    with pytest.raises(ValueError, match="progress: needs a 'steps' column.*got \\['kl', 'steps'\\]"):
        plots.training_progress(tmp_path / "p.png", {"steps": [1.0], "kl": [0.01]})
    assert not (tmp_path / "p.png").exists()


@pytest.mark.xdist_group("trpo_toy_learn")
def test_export_numpy_policy_matches_jax_action(toy_run, tmp_path, capsys):
    out = tmp_path / "exported.npz"
    assert cli.main(["export", "--checkpoint", str(toy_run / "checkpoints"), "--out", str(out)]) == 0
    assert "NumpyPolicy" in capsys.readouterr().out
    # reference: load the TRPO training state with its own template, independently of export's loader
    env = PointMassReach()
    cfg = trpo.TRPOConfig(num_envs=16, unroll_length=50, policy_hidden=(32, 32), value_hidden=(32, 32), value_lr=3e-3)
    template = trpo.init_train_state(env, cfg, jax.random.PRNGKey(0))
    ts, meta = ckpt.load_checkpoint(ckpt.latest_checkpoint(toy_run / "checkpoints"), template)
    assert meta["iteration"] == 40
    snap = nets.PolicySnapshot(params=ts.policy_params, normaliser=ts.normaliser, action_size=2, obs_clip=cfg.obs_clip)
    obs = np.random.default_rng(0).normal(scale=2.0, size=(64, 6))
    want = np.asarray(nets.deterministic_action(snap, jnp.asarray(obs)))
    np.testing.assert_allclose(NumpyPolicy(out)(obs), want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(NumpyPolicy(toy_run / "policy.npz")(obs), want, atol=1e-5, rtol=0)
    assert np.max(np.abs(want)) > 0.1  # a trained, non-trivial policy


@pytest.mark.xdist_group("trpo_toy_learn")
def test_export_onnx_runs_the_trained_policy_under_onnxruntime(toy_run, tmp_path):
    onnxruntime = pytest.importorskip("onnxruntime")
    out = tmp_path / "policy.onnx"
    assert cli.main(["export", "--checkpoint", str(toy_run), "--format", "onnx", "--out", str(out)]) == 0
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    obs = np.random.default_rng(1).normal(scale=2.0, size=(32, 6))
    got = session.run(["action"], {"obs": obs.astype(np.float32)})[0]
    np.testing.assert_allclose(got, NumpyPolicy(toy_run / "policy.npz")(obs), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="--out: must end in .onnx"):
        from flexjax.cli.commands import export as export_cmd

        export_cmd.run(cli.build_parser(load="export").parse_args(
            ["export", "--checkpoint", str(toy_run), "--format", "onnx", "--out", str(tmp_path / "p.npz")]))


@pytest.mark.xdist_group("trpo_toy_cli")  # same programs as the time-budget test: one worker compiles once
def test_resume_gives_the_uninterrupted_params(tmp_path):
    base = ["train", "--algo", "trpo", "--env", "toy", "--num-envs", "4", "--unroll-length", "10",
            "--checkpoint-every", "1", "--agent", json.dumps({"policy_hidden": [16, 16], "value_hidden": [16, 16], "value_batch_size": 16}),
            "--seed", "3", "--quiet"]
    a, b = tmp_path / "interrupted", tmp_path / "straight"
    assert cli.main(base + ["--timesteps", "80", "--out", str(a)]) == 0  # 2 iterations of 40 steps
    assert cli.main(["train", "--resume", "--timesteps", "160", "--out", str(a), "--quiet"]) == 0
    assert cli.main(base + ["--timesteps", "160", "--out", str(b)]) == 0
    assert [int(r["iteration"]) for r in _rows(a / "progress.csv")] == [1, 2, 3, 4]
    last_a, last_b = ckpt.latest_checkpoint(a / "checkpoints"), ckpt.latest_checkpoint(b / "checkpoints")
    assert last_a.endswith("ckpt_0000000004") and last_b.endswith("ckpt_0000000004")
    with np.load(f"{last_a}/state.npz") as sa, np.load(f"{last_b}/state.npz") as sb:
        assert sorted(sa.files) == sorted(sb.files)
        for k in sa.files:
            np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
    with np.load(a / "policy.npz") as pa, np.load(b / "policy.npz") as pb:
        np.testing.assert_array_equal(pa["w0"], pb["w0"])
    # and the params really moved over the two resumed iterations
    with np.load(ckpt.list_checkpoints(a / "checkpoints")[0] + "/state.npz") as s2, np.load(f"{last_a}/state.npz") as s4:
        assert any(not np.array_equal(s2[k], s4[k]) for k in s2.files if s2[k].dtype.kind == "f")
    # starting again into a folder with checkpoints, without --resume, is refused
    assert cli.main(base + ["--timesteps", "80", "--out", str(a)]) == 2


@pytest.mark.parametrize("flags, flag", [
    (["--num-envs", "-4"], "--num-envs"),
    (["--reward", "r15"], "--reward"),
    (["--beta", "5e5"], "--beta"),
    (["--beta", "5e3"], "--beta"),
    (["--timesteps", "0"], "--timesteps"),
    (["--agent", '{"max_kll": 1}'], "agent.max_kll"),
    (["--coordinator", "h:1"], "coordinator"),
])
def test_bad_flags_are_clean_errors_naming_the_flag(flags, flag, tmp_path, capsys):
    rc = cli.main(["train", "--env", "toy", "--out", str(tmp_path / "x")] + flags)
    err = capsys.readouterr().err
    assert rc == 2 and flag in err and "Traceback" not in err, err
    assert not (tmp_path / "x" / "progress.csv").exists()


def test_config_file_and_flag_precedence(tmp_path):
    from flexjax.cli.commands import train as train_cmd

    path = tmp_path / "job.json"
    path.write_text(json.dumps({"num-envs": 6, "seed": 3, "reward": "r13", "agent": {"max_kl": 0.02}}))
    args = cli.build_parser(load="train").parse_args(["train", "--config", str(path), "--seed", "5", "--env", "toy"])
    job = train_cmd.resolve(args)
    assert (job.num_envs, job.seed, job.reward, job.env, dict(job.agent)) == (6, 5, "r13", "toy", {"max_kl": 0.02})
    path.write_text(json.dumps({"num_envz": 6}))
    with pytest.raises(ValueError, match="num_envz"):
        train_cmd.resolve(cli.build_parser(load="train").parse_args(["train", "--config", str(path)]))


def _replay_first_episode(episodes: int, action) -> float:
    """Final tip error of evaluate_policy's first nominal episode (seed 0, ``episodes`` of them) on the toy env,
    stepped here with ``action(obs, t) -> numpy action``: the independent reference of the eval tests."""
    env = PointMassReach()
    key = jax.random.split(jax.random.split(jax.random.PRNGKey(0))[0], episodes)[0]
    state, step = env.reset(key), jax.jit(env.step)
    for t in range(env.config.episode_length):
        state = step(state, jnp.asarray(action(np.asarray(state.obs), t), jnp.float32))
    return float(np.linalg.norm(state.pipeline_state.pos - state.pipeline_state.target))


@pytest.mark.xdist_group("trpo_toy_learn")
def test_eval_toy_matches_an_independent_numpy_rollout(toy_run, tmp_path, capsys):
    out = tmp_path / "eval"
    assert cli.main(["eval", "--policy", str(toy_run), "--env", "toy", "--episodes", "4", "--held-out", "0",
                     "--success-tol", "0.3", "--out", str(out)]) == 0
    assert "final tip error" in capsys.readouterr().out
    res = json.loads((out / "eval.json").read_text())
    nom = res["nominal"]
    assert nom["episodes"] == 4 and res["held_out"] is None and (out / "tip_nominal.png").stat().st_size > 1000
    # episode 0 again, with the numpy policy and the env's step (same keys as evaluate_policy)
    pol = NumpyPolicy(toy_run / "policy.npz")
    err = _replay_first_episode(4, lambda obs, t: pol(obs))
    assert abs(nom["per_episode"]["final_tip_error"][0] - err) < 1e-6
    finals = np.array(nom["per_episode"]["final_tip_error"])
    assert nom["success_rate"] == pytest.approx(np.mean(finals < 0.3))
    assert nom["final_tip_error"] == pytest.approx(finals.mean())
    # the toy env has no arm to draw: flexjax render --from eval says so
    from flexjax.viz import render

    with pytest.raises(ValueError, match="kept no joint trajectories"):
        render.eval_episodes(out, ["nominal"], [0])
    # perturbed arms need the arm env
    assert cli.main(["eval", "--policy", str(toy_run), "--env", "toy", "--held-out", "2"]) == 2
    assert "--held-out" in capsys.readouterr().err


@pytest.mark.xdist_group("trpo_toy_learn")
def test_eval_action_rule_expected_runs_the_mean_sampled_action(toy_run, tmp_path, capsys):
    from flexjax.rl import evaluate as ev

    outs = {}
    for rule in ("mean", "expected"):
        outs[rule] = tmp_path / rule
        assert cli.main(["eval", "--policy", str(toy_run), "--env", "toy", "--episodes", "4", "--held-out", "0",
                         "--action-rule", rule, "--out", str(outs[rule])]) == 0
    res = {r: json.loads((o / "eval.json").read_text()) for r, o in outs.items()}
    assert res["expected"]["config"]["action_rule"] == "expected"
    # the toy policy's std is far from 0, so the rules move the point differently
    a, b = (np.array(res[r]["nominal"]["per_episode"]["final_tip_error"]) for r in ("mean", "expected"))
    assert np.abs(a - b).max() > 1e-4
    with pytest.raises(ValueError, match="action_rule"):
        ev.EvalConfig(action_rule="random")
    # a tanh-normal (PPO) policy is refused before anything compiles
    ppo_like = nets.PolicySnapshot(params={"layers": nets.mlp_init(jax.random.PRNGKey(0), [4, 8, 4])},
                                   normaliser=nets.normaliser_init(4), action_size=2, action_transform="tanh")
    for rule in ("expected", "sampled"):
        with pytest.raises(ValueError, match=f"action_rule: '{rule}' needs a clipped-Gaussian"):
            ev.evaluate_policy(ppo_like, PointMassReach(), ev.EvalConfig(action_rule=rule, held_out=0))
    # export with the same rule: the numpy policy replays the expected-rule episode 0
    npz = tmp_path / "expected.npz"
    assert cli.main(["export", "--checkpoint", str(toy_run), "--action-rule", "expected", "--out", str(npz)]) == 0
    pol = NumpyPolicy(npz)
    assert pol.action_transform == "expected_clip"
    err = _replay_first_episode(4, lambda obs, t: pol(obs))
    assert abs(res["expected"]["nominal"]["per_episode"]["final_tip_error"][0] - err) < 1e-5


@pytest.mark.xdist_group("trpo_toy_learn")
def test_eval_action_rule_sampled_replays_the_training_time_action(toy_run, tmp_path):
    # reference: episode 0 stepped here with a numpy forward pass of the exported layers and the noise the rule
    # draws (fold_in of the episode key, then of the step)
    from flexjax.rl import evaluate as ev

    snap, _ = ev.load_policy(toy_run)
    env = PointMassReach()
    cfg = ev.EvalConfig(episodes=3, held_out=0, action_rule="sampled")
    first, again = (ev.evaluate_policy(snap, env, cfg)["nominal"]["per_episode"]["final_tip_error"] for _ in range(2))
    mean_rule = ev.evaluate_policy(snap, env, ev.EvalConfig(episodes=3, held_out=0))["nominal"]
    first, again = np.asarray(first), np.asarray(again)
    assert np.array_equal(first, again)  # seeded
    assert np.abs(np.array(first) - np.array(mean_rule["per_episode"]["final_tip_error"])).max() > 1e-4
    pol = NumpyPolicy(toy_run / "policy.npz")
    key = jax.random.split(jax.random.split(jax.random.PRNGKey(0))[0], 3)[0]
    noise_key = jax.random.fold_in(key, ev.SAMPLING_STREAM)

    def sampled(obs, t):
        x = np.clip((obs.astype(np.float64) - pol.obs_mean) / pol.obs_std, -pol.obs_clip, pol.obs_clip)
        for i, (w, b) in enumerate(pol.layers):
            x = x @ w + b
            x = np.maximum(x, 0.0) if i < len(pol.layers) - 1 else x
        eps = np.asarray(jax.random.normal(jax.random.fold_in(noise_key, t), (pol.action_size,)))
        return np.clip(x + np.exp(pol.log_std) * eps, -1, 1)

    err = _replay_first_episode(3, sampled)
    assert abs(first[0] - err) < 1e-4


@pytest.mark.xdist_group("trpo_toy_learn")
def test_eval_holds_each_action_for_the_policys_action_repeat(toy_run):
    # a policy trained with action_repeat 3 acts every 3rd step in eval, as in training;
    # reference: the same episode stepped here with the numpy policy, action held by hand
    from flexjax.rl import evaluate as ev

    snap, meta = ev.load_policy(toy_run)
    assert meta["action_repeat"] == 1  # TRPO: every step
    env = PointMassReach()
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    traj = ev.rollout(env, snap, keys, action_repeat=3)
    pol = NumpyPolicy(toy_run / "policy.npz")
    state, step = env.reset(keys[1]), jax.jit(env.step)
    for t in range(env.config.episode_length):
        if t % 3 == 0:
            action = jnp.asarray(pol(np.asarray(state.obs)))
        state = step(state, action)
    np.testing.assert_allclose(traj["tip"][1, -1], np.asarray(state.pipeline_state.pos), atol=1e-5)
    every_step = ev.rollout(env, snap, keys)
    assert np.abs(every_step["tip"][1, -1] - traj["tip"][1, -1]).max() > 1e-4
    with pytest.raises(ValueError, match="action_repeat"):
        ev.EvalConfig(action_repeat=0)


@pytest.mark.xdist_group("trpo_toy_learn")
def test_policy_and_scripted_controller_share_one_program_and_each_runs_as_alone(toy_run):
    # evaluate_policy runs a policy and its scripted baseline through one compiled program
    # (evaluate._episodes, `scripted` picks the branch); each must equal its own rollout
    from flexjax.rl import evaluate as ev

    snap, _ = ev.load_policy(toy_run)
    env = PointMassReach()
    keys = jax.random.split(jax.random.PRNGKey(7), 3)

    def push(env, state):  # a scripted controller, acting every step: state feedback, so holding it differs
        return jnp.clip(-3.0 * state.obs[: env.action_size] + 0.5, -1.0, 1.0)

    both = ev._episodes(env, snap, 3, push, False, 0)
    policy_alone = ev.rollout(env, snap, keys, action_repeat=3)
    scripted_alone = ev.rollout(env, None, keys, controller=push)
    for got, want in ((both(keys), policy_alone), (both(keys, scripted=True), scripted_alone)):
        for k in ("tip", "reward", "done"):
            np.testing.assert_allclose(got[k], want[k], rtol=1e-6, atol=1e-7)
    assert np.abs(policy_alone["tip"] - scripted_alone["tip"]).max() > 1e-3
    with pytest.raises(ValueError, match="snapshot or a controller"):
        ev.rollout(env, None, keys)


def test_calibrated_flag_reaches_the_env_and_the_eval_env():
    # --calibrated -> TrainJobConfig -> ReachEnv's arm -> policy meta -> flexjax eval's env (nothing compiles)
    from flexjax.cli.commands import train as train_cmd
    from flexjax.rl.evaluate import make_eval_env
    from flexjax.model.params import CALIBRATED_DRIVE_STIFFNESS
    from flexjax.rl.train import make_env, policy_meta

    def drives(env):
        return np.asarray(env.params.drive_stiffness)

    parse = cli.build_parser(load="train").parse_args
    job = train_cmd.resolve(parse(["train", "--calibrated", "--segments", "1", "--num-envs", "2"]))
    env = make_env(job)
    assert job.arm.calibrated and env.config.arm.calibrated
    np.testing.assert_allclose(drives(env), CALIBRATED_DRIVE_STIFFNESS)
    meta = policy_meta(job, env, steps=0)
    assert meta["calibrated"] is True
    np.testing.assert_allclose(drives(make_eval_env(meta)), CALIBRATED_DRIVE_STIFFNESS)
    # default: the source's drives, also for a policy saved before the option existed
    plain = make_env(train_cmd.resolve(parse(["train", "--segments", "1", "--num-envs", "2"])))
    np.testing.assert_allclose(drives(plain), [23.0, 23.0, 23.0])
    np.testing.assert_allclose(drives(make_eval_env({k: v for k, v in meta.items() if k != "calibrated"})), 23.0)
    # a config file's "false" string or a 0 / 1 is an error naming the field, not a truthy value
    from flexjax.rl.envs.reach import ReachConfig
    from flexjax.rl.train import TrainJobConfig

    for bad in ("false", 1):
        with pytest.raises(ValueError, match="calibrated: must be True or False"):
            TrainJobConfig(arm=ArmConfig(calibrated=bad))
        with pytest.raises(ValueError, match="calibrated: must be True or False"):
            ArmConfig(calibrated=bad)



def test_strain_target_flag_reaches_the_reward_and_the_eval_env():
    # --strain-target -> TrainJobConfig -> ReachEnv's reward -> policy meta -> flexjax eval's env (nothing compiles)
    from flexjax.cli.commands import train as train_cmd
    from flexjax.rl.envs import rewards as rw
    from flexjax.rl.evaluate import make_eval_env
    from flexjax.rl.train import STRAIN_TARGETS, TrainJobConfig, make_env, policy_meta

    assert STRAIN_TARGETS == rw.STRAIN_TARGETS
    parse = cli.build_parser(load="train").parse_args
    base = ["train", "--segments", "1", "--num-envs", "2"]
    assert make_env(train_cmd.resolve(parse(base))).config.reward.strain_target == "pose"
    job = train_cmd.resolve(parse(base + ["--strain-target", "constant"]))
    env = make_env(job)
    assert env.config.reward.strain_target == "constant"
    meta = policy_meta(job, env, steps=0)
    assert meta["strain_target"] == "constant" and make_eval_env(meta).config.reward.strain_target == "constant"
    pose = policy_meta(train_cmd.resolve(parse(base)), env, steps=0)
    assert make_eval_env(pose).config.reward.strain_target == "pose"
    # a policy saved before the option existed was trained on the source's constant
    assert make_eval_env({k: v for k, v in pose.items() if k != "strain_target"}).config.reward.strain_target == "constant"
    with pytest.raises(ValueError, match="strain_target"):
        TrainJobConfig(strain_target="straight")


def test_dynamics_flag_reaches_the_plant_and_the_eval_env():
    # --dynamics chain -> TrainJobConfig -> ReachEnv's plant -> policy meta -> flexjax eval's env (nothing compiles)
    from flexjax.cli.commands import train as train_cmd
    from flexjax.rl.envs.reach import ReachConfig
    from flexjax.rl.evaluate import make_eval_env
    from flexjax.rl.train import TrainJobConfig, make_env, policy_meta

    parse = cli.build_parser(load="train").parse_args
    job = train_cmd.resolve(parse(["train", "--dynamics", "chain", "--segments", "1", "--num-envs", "2"]))
    env = make_env(job)
    assert env.plant.dynamics == "chain"
    meta = policy_meta(job, env, steps=0)
    assert make_eval_env(meta).plant.dynamics == "chain"
    # a policy saved before the option existed was trained on mjx.step
    assert make_eval_env({k: v for k, v in meta.items() if k != "dynamics"}).plant.dynamics == "mjx"
    for make in (TrainJobConfig.from_dict, lambda d: ArmConfig(**d)):
        with pytest.raises(ValueError, match="dynamics"):
            make(dict(dynamics="featherstone"))


def test_margin_flag_sets_the_physics_step_of_the_plant_and_the_eval_env():
    # --margin 0.85 -> TrainJobConfig -> ReachEnv's plant (10 instead of 17 substeps, 4 fitted segments) ->
    # policy meta -> flexjax eval's env (nothing compiles)
    from flexjax.cli.commands import train as train_cmd
    from flexjax.rl.envs.reach import ReachConfig
    from flexjax.rl.evaluate import make_eval_env
    from flexjax.rl.train import TrainJobConfig, make_env, policy_meta

    parse = cli.build_parser(load="train").parse_args
    args = ["train", "--segments", "4", "--spring-layout", "fitted", "--num-envs", "2"]
    job = train_cmd.resolve(parse(args + ["--margin", "0.85"]))
    env = make_env(job)
    assert env.plant.substeps == 10 and env.plant.margin == 0.85
    meta = policy_meta(job, env, steps=0)
    assert make_eval_env(meta).plant.substeps == 10
    # a policy saved before the option existed was trained at the default step
    assert make_eval_env({k: v for k, v in meta.items() if k != "margin"}).plant.substeps == 17
    assert make_env(train_cmd.resolve(parse(args))).plant.substeps == 17
    for make in (TrainJobConfig.from_dict, lambda d: ArmConfig(**d)):
        with pytest.raises(ValueError, match=r"margin: must be in \(0.0, 0.9\]"):
            make(dict(margin=0.95))


def test_strain_source_flag_reaches_the_reward_and_the_eval_env():
    # --strain-source -> TrainJobConfig -> the env's reward -> policy meta -> flexjax eval's env (nothing compiles)
    from flexjax.cli.commands import train as train_cmd
    from flexjax.rl.evaluate import make_eval_env
    from flexjax.rl.train import TrainJobConfig, make_env, policy_meta

    parse = cli.build_parser(load="train").parse_args
    default = train_cmd.resolve(parse(["train", "--segments", "1"]))
    assert make_env(default).config.reward.strain_source == "paper"
    job = train_cmd.resolve(parse(["train", "--strain-source", "torque", "--segments", "1"]))
    env = make_env(job)
    assert env.config.reward.strain_source == "torque"
    meta = policy_meta(job, env, steps=0)
    assert make_eval_env(meta).config.reward.strain_source == "torque"
    meta = policy_meta(default, make_env(default), steps=0)
    assert make_eval_env(meta).config.reward.strain_source == "paper"
    # a policy saved before the option existed was trained on the root moment
    assert make_eval_env({k: v for k, v in meta.items() if k != "strain_source"}).config.reward.strain_source == "torque"
    with pytest.raises(ValueError, match="strain_source"):
        TrainJobConfig(strain_source="gauge")


@pytest.mark.slow
def test_eval_reach_nominal_and_held_out_tiny(tmp_path):
    """An (untrained) policy on a 1-segment arm, 20-step episodes: exercises held-out arms + strain metrics."""
    from flexjax.rl.envs.reach import ReachConfig, ReachEnv

    env = ReachEnv(ReachConfig(arm=ArmConfig(segments=1), episode_length=20))
    layers = nets.mlp_init(jax.random.PRNGKey(1), [env.observation_size, 8, env.action_size], final_scale=0.1)
    path = export_policy(tmp_path / "policy.npz", {"layers": layers},
                         meta={"env": "reach", "segments": 1, "episode_length": 20, "reward": "r14", "beta": 2.5e5})
    out = tmp_path / "eval"
    assert cli.main(["eval", "--policy", str(path), "--episodes", "2", "--held-out", "2", "--out", str(out)]) == 0
    res = json.loads((out / "eval.json").read_text())
    for name in ("nominal", "held_out"):
        r = res[name]
        assert r["episodes"] == 2 and r["diverged"] == 0
        assert 0.0 < r["final_tip_error"] < 2.0 and np.isfinite(r["strain_rms"]) and r["strain_rms"] > 0
    assert (out / "strain_held_out.png").exists() and (out / "tip_nominal.png").exists()
    # the episode means of the reward's terms equal the published formulas on the recorded tip, target and strain
    traj = np.load(out / "trajectories.npz")
    for name in ("nominal", "held_out", "baseline"):
        r_pos = 1.0 / (1.0 + np.linalg.norm(traj[f"{name}_tip"] - traj[f"{name}_target"][:, None], axis=-1))
        r_strain = 1.0 / (1.0 + 2.5e5 * np.abs(traj[f"{name}_strain"] - res["eps_st"]))
        np.testing.assert_allclose(traj[f"{name}_reward"], r_pos * r_strain, rtol=1e-5)  # R14
        np.testing.assert_allclose(res[name]["r_pos_episode_mean"], r_pos.mean(), rtol=1e-5)
        np.testing.assert_allclose(res[name]["r_strain_episode_mean"], r_strain.mean(), rtol=1e-5)
        np.testing.assert_allclose(res[name]["tip_error_episode_mean"], np.mean(1.0 / r_pos - 1.0), rtol=1e-5)
    # the scripted servo baseline on the same nominal targets, in the report and the tip-error figure
    assert res["baseline"]["episodes"] == 2 and res["baseline"]["diverged"] == 0
    assert (out / "tip_error.png").stat().st_size > 1000 and (out / "tip_baseline.png").exists()
    # the held-out arms lie outside the training tip-mass range [0.1, 0.2] kg
    tip = np.asarray(res["held_out_arms"]["tip_mass"])
    assert np.all((tip <= 0.1 + 1e-12) | (tip >= 0.2 - 1e-12))


def test_eval_episode_means_weigh_the_whole_episode_and_skip_diverged_ones():
    """Two 4-step episodes: one that closes in on its target, one that diverged (NaN tip, ended early)."""
    from flexjax.rl import evaluate as ev

    tip = np.array([[[3.0, 0, 0], [2.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]],
                    [[1.0, 0, 0], [np.nan, 0, 0], [np.nan, 0, 0], [np.nan, 0, 0]]])
    r_strain = np.array([[0.2, 0.4, 0.6, 0.8], [0.5, 0.5, 0.5, 0.5]])
    traj = {"tip": tip, "target": np.zeros((2, 3)), "reward": np.ones((2, 4)), "done": np.array([[0, 0, 0, 1],
            [0, 1, 1, 1.0]]), "truncation": np.array([[0, 0, 0, 1], [0, 0, 0, 0.0]]),
            "r_pos": 1.0 / (1.0 + np.linalg.norm(tip, axis=-1)), "r_strain": r_strain}
    res = ev.summarize(traj, ev.EvalConfig(episodes=2, held_out=0))
    assert res["diverged"] == 1 and res["final_tip_error"] == 0.0
    assert res["tip_error_episode_mean"] == pytest.approx(1.5)  # (3 + 2 + 1 + 0) / 4; the diverged one left out
    assert res["r_strain_episode_mean"] == pytest.approx(0.5)
    assert res["r_pos_episode_mean"] == pytest.approx((1 / 4 + 1 / 3 + 1 / 2 + 1) / 4)
    line = ev.format_summary("nominal", res)
    assert "episode mean: tip error 1.5000 m, r_pos 0.521, r_strain 0.500" in line and "diverged 1" in line
    # the toy env records no reward terms: only the tip error's episode mean is reported
    del traj["r_pos"], traj["r_strain"]
    assert "r_strain_episode_mean" not in ev.summarize(traj, ev.EvalConfig(episodes=2, held_out=0))


def test_trpo_notes_a_value_fit_of_thousands_of_sequential_steps_and_its_fix():
    import re

    from flexjax.rl import train

    assert train._value_fit_note(trpo.TRPOConfig(num_envs=10)) is None  # the published 5000 samples: 390 steps
    note = train._value_fit_note(trpo.TRPOConfig(num_envs=512))
    assert "20000 Adam steps in sequence per update (5 epochs of 4000 minibatches of value_batch_size=64)" in note
    fix = json.loads(re.search(r"--agent '(.*)'", note).group(1))
    fixed = trpo.TRPOConfig(num_envs=512, **fix)
    assert train._value_fit_note(fixed) is None
    assert 0.5 * 390 < fixed.value_epochs * (fixed.batch_size // fixed.value_batch_size) < 2 * 390


def test_progress_line_says_not_yet_known_instead_of_nan():
    from flexjax.rl.train import format_progress

    line = format_progress({"iteration": 1, "steps": 500, "steps_per_sec": 1234.0, "episode_return": float("nan"),
                            "kl": 0.004}, "trpo")
    assert "ep_reward n/a" in line and "nan" not in line and "kl 4.00e-03" in line
    assert "ep_reward 12.5" in format_progress({"episode_return": 12.5}, "ppo")


@pytest.mark.xdist_group("trpo_toy_cli")
def test_time_budget_stops_cleanly_and_resume_finishes_the_run(tmp_path, capsys):
    out = tmp_path / "budget"
    base = ["train", "--algo", "trpo", "--env", "toy", "--num-envs", "4", "--unroll-length", "10",
            "--agent", json.dumps({"policy_hidden": [16, 16], "value_hidden": [16, 16], "value_batch_size": 16}),
            "--seed", "3", "--timesteps", "160", "--checkpoint-every", "100", "--out", str(out)]
    # a budget that is already spent when the first iteration ends: stop there, outputs complete
    assert cli.main(base + ["--time-budget", "1e-6"]) == 0
    printed = capsys.readouterr().out
    assert "time budget 1e-06 s reached: stopped at 40 of 160 steps" in printed
    assert [int(r["iteration"]) for r in _rows(out / "progress.csv")] == [1]
    assert ckpt.latest_checkpoint(out / "checkpoints").endswith("ckpt_0000000001")  # saved although every=100
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 40 and summary["final"]["stopped_early"] is True
    assert NumpyPolicy(out / "policy.npz").meta["steps"] == 40
    # the budget is per invocation: a resume without one runs to the end
    assert cli.main(["train", "--resume", "--out", str(out), "--quiet"]) == 0
    assert [int(r["iteration"]) for r in _rows(out / "progress.csv")] == [1, 2, 3, 4]
    assert json.loads((out / "summary.json").read_text())["final"]["stopped_early"] is False


def test_time_budget_must_be_positive(tmp_path, capsys):
    rc = cli.main(["train", "--env", "toy", "--time-budget", "0", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "--time-budget" in err and "Traceback" not in err, err


def test_job_settings_are_read_flat_from_nested_and_flat_config_files(tmp_path):
    """eval and --resume read a run's arm from config.json: nested under "arm" (as written now) and
    flat (older runs) give the same settings."""
    from flexjax.rl.train import TrainJobConfig, read_job_settings

    job = TrainJobConfig.from_dict(dict(segments=2, spring_layout="fitted", env="reach"))
    nested = tmp_path / "nested.json"
    nested.write_text(json.dumps({"job": job.to_dict()}))
    flat = tmp_path / "flat.json"
    flat.write_text(json.dumps({"job": {"env": "reach", "segments": 2, "spring_layout": "fitted"}}))
    for path in (nested, flat):
        got = read_job_settings(path, "policy")
        assert (got["env"], got["segments"], got["spring_layout"]) == ("reach", 2, "fitted")
    assert TrainJobConfig.from_dict(read_job_settings(nested, "policy")) == job
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="policy: .*bad.json is not a valid config.json"):
        read_job_settings(tmp_path / "bad.json", "policy")


def test_set_overrides_any_setting_by_its_dotted_name():
    from flexjax.cli.commands import train as train_cmd
    from flexjax.cli.config_args import apply_overrides
    from flexjax.rl.train import TrainJobConfig

    parse = cli.build_parser(load="train").parse_args
    job = train_cmd.resolve(parse(["train", "--segments", "2", "--set", "arm.margin=0.7", "--set", "seed=3",
                                   "--set", "arm.calibrated=true"]))
    assert (job.arm.segments, job.arm.margin, job.seed, job.arm.calibrated) == (2, 0.7, 3, True)
    for bad, match in (("arm.margin=abc", "arm.margin: cannot read 'abc' as float"),
                       ("arm.nope=1", "arm.nope: unknown setting"), ("seed", "expected KEY=VALUE"),
                       ("arm.margin=2.0", "margin: must be in")):
        with pytest.raises(ValueError, match=match):
            apply_overrides(TrainJobConfig(), [bad])


def test_resume_of_a_run_saved_without_strain_target_keeps_its_constant_target(tmp_path):
    """Runs written before ``strain_target`` existed centred r_strain on the source's constant eps_st
    (the RewardConfig of those runs had only ``eps_st``): a resume continues with ``'constant'``, a
    contradicting setting is refused, and no default silently switches the run to ``'pose'``."""
    from flexjax.cli.commands import train as train_cmd
    from flexjax.rl import train

    out = tmp_path / "old"
    out.mkdir()
    job = train.TrainJobConfig(env="reach", arm=ArmConfig(segments=1), out=str(out)).to_dict()
    del job["strain_target"]
    (out / "config.json").write_text(json.dumps({"job": job}))

    def resolve(*flags):
        return train_cmd.resolve(cli.build_parser(load="train").parse_args(["train", "--resume", "--out", str(out),
                                                                             *flags]))

    resumed = resolve()
    assert resumed.strain_target == "constant" and resumed.arm.segments == 1
    train._check_resume_settings(resumed, out, None)  # consistent with the run
    api = train.TrainJobConfig(env="reach", arm=ArmConfig(segments=1), out=str(out), resume=True)  # default: pose
    for config in (resolve("--strain-target", "pose"), api):
        with pytest.raises(ValueError, match="strain_target: .*'constant'.*got strain_target='pose'"):
            train._check_resume_settings(config, out, None)
    # a run that saved its strain target resumes with it
    job["strain_target"] = "joints"
    (out / "config.json").write_text(json.dumps({"job": job}))
    assert resolve().strain_target == "joints"

    # without config.json the checkpoint's record counts, read the same way
    bare = tmp_path / "bare"
    meta = {"kind": "ppo", "trainer": "ppo", "env": "reach", "seed": 0, "reward": "r14", "env_steps": 8}
    ckpt.save_checkpoint(bare / "checkpoints", 8, {"x": np.zeros(2)}, meta)
    latest = ckpt.latest_checkpoint(bare / "checkpoints")
    with pytest.raises(ValueError, match="strain_target"):
        train._check_resume_settings(train.TrainJobConfig(algo="ppo", env="reach", out=str(bare), resume=True),
                                     bare, latest)
    train._check_resume_settings(train.TrainJobConfig(algo="ppo", env="reach", out=str(bare), resume=True,
                                                      strain_target="constant"), bare, latest)


def test_resume_seed_is_the_runs_seed_at_the_start_and_its_own_per_checkpoint():
    from flexjax.rl.train import resume_seed

    assert resume_seed(7, 0) == 7
    seeds = [resume_seed(s, n) for s in (0, 7) for n in (320, 640, 960)]
    assert len(set(seeds)) == len(seeds) and all(0 <= x < 2**31 for x in seeds)
    assert resume_seed(7, 640) == resume_seed(7, 640)
    with pytest.raises(ValueError, match="steps_done"):
        resume_seed(0, -1)


@pytest.mark.xdist_group("trpo_toy_learn")
def test_training_draws_a_progress_bar_on_a_terminal_only(tmp_path, capsys, monkeypatch):
    """A bar of env steps on stderr when bars are on (FLEXJAX_PROGRESS=1 stands in for a terminal), the
    progress lines on stdout as without it; none with --quiet, none off a terminal."""
    base = ["train", "--algo", "trpo", "--env", "toy", "--num-envs", "4", "--unroll-length", "10",
            "--agent", json.dumps({"policy_hidden": [16, 16], "value_hidden": [16, 16], "value_batch_size": 16}),
            "--seed", "3", "--timesteps", "80"]  # the compiled iteration of test_resume_gives_the_uninterrupted_params
    monkeypatch.setenv("FLEXJAX_PROGRESS", "1")
    assert cli.main(base + ["--out", str(tmp_path / "bar")]) == 0
    out, err = capsys.readouterr()
    assert "TRPO toy" in err and "80/80" in err and "step" in err, err
    assert out.count("| steps ") == 2  # the two iterations' lines
    assert cli.main(base + ["--out", str(tmp_path / "quiet"), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert "TRPO toy" not in err and "| steps " not in out
    monkeypatch.delenv("FLEXJAX_PROGRESS")  # capsys's stderr is no terminal
    assert cli.main(base + ["--out", str(tmp_path / "pipe")]) == 0
    out, err = capsys.readouterr()
    assert "TRPO toy" not in err and out.count("| steps ") == 2
