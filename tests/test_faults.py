"""Fault injection: damaged checkpoints, a write killed midway, NaN in observations, weights and
losses, unwritable and occupied output folders, contradicting resumes. Every failure must end in a
clear message (``flexjax CMD: error: ...``, no traceback) or a documented fallback, and lose nothing
(docs/faults.md)."""

import json
import math
import os
import shutil
import stat
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax._util import io
from flexjax._util.errors import CheckpointError, JobsFailed, NonFiniteError
from flexjax.cli import main as cli
from flexjax.rl.agents import checkpoint as ckpt
from flexjax.rl.export import NumpyPolicy, export_policy

# the toy TRPO job of tests/test_train_cli.py's resume tests: the same compiled programs
AGENT = {"policy_hidden": [16, 16], "value_hidden": [16, 16], "value_batch_size": 16}
BASE = ["train", "--algo", "trpo", "--env", "toy", "--num-envs", "4", "--unroll-length", "10",
        "--checkpoint-every", "1", "--agent", json.dumps(AGENT), "--seed", "3", "--quiet"]


def _tree(x=1.0):
    return {"a": jnp.arange(6.0).reshape(2, 3) * x, "b": [jnp.array(3, jnp.int32)], "key": jax.random.PRNGKey(1)}


def _truncate(path):
    data = open(path, "rb").read()
    open(path, "wb").write(data[: len(data) // 2])


def _bitflip(path):
    data = bytearray(open(path, "rb").read())
    data[len(data) // 2] ^= 0x10
    open(path, "wb").write(bytes(data))


def _delete(path):
    os.remove(path)


DAMAGE = {"truncate": _truncate, "bitflip": _bitflip, "delete": _delete}


def _no_traceback(err):
    assert "Traceback" not in err, err


# ------------------------------------------------------------ checkpoint files


def test_checkpoint_has_a_manifest_and_ordinary_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        path = ckpt.save_checkpoint(tmp_path / "ck", 1, _tree(), {"x": float("nan")})
        written = io.write_json(tmp_path / "out.json", {"a": 1})
    finally:
        os.umask(old)
    manifest = json.loads(open(os.path.join(path, "manifest.json")).read())
    assert set(manifest["files"]) == {"state.npz", "paths.json", "meta.json"}
    for name, rec in manifest["files"].items():
        assert rec["size"] == os.path.getsize(os.path.join(path, name)) and len(rec["sha256"]) == 64
        assert stat.S_IMODE(os.stat(os.path.join(path, name)).st_mode) == 0o644, name
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o755
    assert stat.S_IMODE(os.stat(written).st_mode) == 0o644
    # strict JSON: the NaN of the metadata is null
    assert json.loads(open(os.path.join(path, "meta.json")).read(), parse_constant=_refuse)["x"] is None


def _refuse(token):
    raise AssertionError(f"non-strict JSON token {token}")


@pytest.mark.parametrize("damage", sorted(DAMAGE))
@pytest.mark.parametrize("name", ["state.npz", "paths.json", "meta.json", "manifest.json"])
def test_a_damaged_newest_checkpoint_is_skipped_with_a_warning(tmp_path, name, damage):
    root = tmp_path / "ck"
    ckpt.save_checkpoint(root, 1, _tree(1.0))
    newest = ckpt.save_checkpoint(root, 2, _tree(2.0))
    DAMAGE[damage](os.path.join(newest, name))
    if name == "meta.json" and damage == "delete":
        # without meta.json the folder is not a checkpoint at all: nothing to warn about
        assert ckpt.latest_checkpoint(root).endswith("ckpt_0000000001")
        return
    if name == "manifest.json" and damage == "delete":
        # a checkpoint without a manifest (older format) is checked by reading it: still intact
        assert ckpt.latest_checkpoint(root) == newest
        return
    with pytest.warns(ckpt.CheckpointWarning, match="ckpt_0000000002"):
        tree, meta = ckpt.restore_latest(root, _tree())
    assert meta["step"] == 1
    np.testing.assert_array_equal(np.asarray(tree["a"]), np.asarray(_tree(1.0)["a"]))
    with pytest.raises(CheckpointError, match="ckpt_0000000002"):
        ckpt.load_checkpoint(newest, _tree())


def test_an_older_checkpoint_without_manifest_is_checked_by_its_crcs(tmp_path):
    path = ckpt.save_checkpoint(tmp_path, 1, {"a": jnp.zeros(4096)})
    os.remove(os.path.join(path, "manifest.json"))
    ckpt.verify_checkpoint(path)
    _bitflip(os.path.join(path, "state.npz"))
    with pytest.raises(CheckpointError, match="state.npz"):
        ckpt.verify_checkpoint(path)


def test_no_intact_checkpoint_is_an_error_naming_the_folder(tmp_path):
    root = tmp_path / "ck"
    for step in (1, 2):
        _truncate(os.path.join(ckpt.save_checkpoint(root, step, _tree()), "state.npz"))
    with pytest.warns(ckpt.CheckpointWarning), pytest.raises(CheckpointError, match=f"no intact checkpoint in {root}"):
        ckpt.latest_checkpoint(root)
    assert ckpt.latest_checkpoint(tmp_path / "none") is None


def test_a_write_killed_midway_keeps_the_previous_checkpoint_and_leaves_no_partial_one(tmp_path, monkeypatch):
    root = tmp_path / "ck"
    ckpt.save_checkpoint(root, 1, _tree(1.0))
    real_savez = np.savez

    def killed(f, **arrays):
        real_savez(f, **arrays)
        f.truncate(f.tell() // 2)
        raise KeyboardInterrupt("killed mid-write")

    monkeypatch.setattr(ckpt.np, "savez", killed)
    with pytest.raises(KeyboardInterrupt):
        ckpt.save_checkpoint(root, 2, _tree(2.0))
    monkeypatch.undo()
    assert [os.path.basename(p) for p in ckpt.list_checkpoints(root)] == ["ckpt_0000000001"]
    assert not [n for n in os.listdir(root) if n.startswith(".tmp")]
    # a SIGKILL leaves the temp folder behind: the next write (or run) removes it
    os.makedirs(root / ".tmp_ckpt_killed" / "sub")
    ckpt.save_checkpoint(root, 3, _tree(3.0))
    assert not (root / ".tmp_ckpt_killed").exists()
    os.makedirs(root / ".tmp_ckpt_killed2")
    assert ckpt.remove_orphans(root) == [str(root / ".tmp_ckpt_killed2")]


def test_checkpoint_files_are_fsynced(tmp_path, monkeypatch):
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    ckpt.save_checkpoint(tmp_path, 1, _tree())
    assert len(synced) >= 6  # state.npz, paths.json, meta.json, manifest.json, the folder, its parent


# ------------------------------------------------------------ the CLI's error path


@pytest.mark.parametrize("exc, code", [
    (zipfile.BadZipFile("File is not a zip file"), 2),
    (FileNotFoundError(2, "No such file or directory", "/x/policy.npz"), 1),
    (NotADirectoryError(20, "Not a directory", "/x/file/out"), 1),
    (PermissionError(13, "Permission denied", "/x/out"), 1),
    (OSError(28, "No space left on device", "/x/out"), 1),
    (json.JSONDecodeError("Expecting value", "x", 0), 2),
    (FloatingPointError("simulation produced NaN/inf"), 3),
    (NonFiniteError("training diverged at iteration 2: value loss", "value_loss", 2), 3),
    (CheckpointError("checkpoint: no intact checkpoint in /x"), 2),
    (JobsFailed("rl_rewards: 1 of 3 jobs failed: ppo_r12"), 1),
])
def test_every_anticipated_failure_is_one_line_and_an_exit_code(exc, code, monkeypatch, capsys):
    from flexjax.cli.commands import export as export_cmd

    def fail(args):
        raise exc

    monkeypatch.setattr(export_cmd, "run", fail)
    monkeypatch.delenv("FLEXJAX_DEBUG", raising=False)
    assert cli.main(["export", "--checkpoint", "x"]) == code
    err = capsys.readouterr().err
    assert err.startswith("flexjax export: error: ") and err.count("\n") == 1, err
    if getattr(exc, "filename", None):
        assert exc.filename in err
    with pytest.raises(type(exc)):
        cli.main(["--debug", "export", "--checkpoint", "x"])
    with pytest.raises(type(exc)):
        cli.main(["export", "--checkpoint", "x", "--debug"])
    monkeypatch.setenv("FLEXJAX_DEBUG", "1")
    with pytest.raises(type(exc)):
        cli.main(["export", "--checkpoint", "x"])


# ------------------------------------------------------------ output folders


def test_simulate_refuses_an_unwritable_or_occupied_out_before_compiling(tmp_path, monkeypatch, capsys):
    from flexjax.plants import simulate as sim

    monkeypatch.setattr(sim, "run_step_experiment", lambda *a, **k: pytest.fail("compiled before checking --out"))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli.main(["simulate", "--segments", "1", "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and str(blocker) in err
    _no_traceback(err)
    occupied = tmp_path / "sim"
    occupied.mkdir()
    (occupied / "summary.json").write_text("{}")
    assert cli.main(["simulate", "--segments", "1", "--out", str(occupied)]) == 2
    err = capsys.readouterr().err
    assert "already holds summary.json" in err and "--overwrite" in err
    assert (occupied / "summary.json").read_text() == "{}"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_out_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    with pytest.raises(io.OutputError, match="cannot write"):
        io.check_writable_dir(ro)


@pytest.mark.xdist_group("faults_trained")  # one worker trains the shared run once
def test_export_keeps_an_existing_policy_unless_overwrite(tmp_path, trained, capsys):
    target = tmp_path / "other" / "policy.npz"
    target.parent.mkdir()
    target.write_bytes(b"another run's policy")
    assert cli.main(["export", "--checkpoint", str(trained), "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--overwrite" in err
    assert target.read_bytes() == b"another run's policy"
    assert cli.main(["export", "--checkpoint", str(trained), "--out", str(target), "--overwrite"]) == 0
    assert NumpyPolicy(target).obs_size > 0


@pytest.mark.xdist_group("faults_trained")  # one worker trains the shared run once
def test_eval_refuses_an_occupied_out_before_compiling(tmp_path, trained, monkeypatch, capsys):
    from flexjax.rl import evaluate as ev

    monkeypatch.setattr(ev, "evaluate_policy", lambda *a, **k: pytest.fail("evaluated before checking --out"))
    out = tmp_path / "eval"
    out.mkdir()
    (out / "eval.json").write_text("{}")
    assert cli.main(["eval", "--policy", str(trained), "--env", "toy", "--out", str(out)]) == 2
    assert "already holds eval.json" in capsys.readouterr().err


def test_train_refuses_an_unwritable_out_and_another_runs_log(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli.main(BASE + ["--timesteps", "40", "--out", str(blocker / "run")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "cannot write" in err or "not a folder" in err
    _no_traceback(err)
    out = tmp_path / "run"
    out.mkdir()
    (out / "progress.csv").write_text("iteration,steps\n7,700\n8,800\n")
    assert cli.main(BASE + ["--timesteps", "40", "--out", str(out)]) == 2
    assert "progress.csv" in capsys.readouterr().err
    assert cli.main(BASE + ["--timesteps", "40", "--out", str(out), "--overwrite"]) == 0
    rows = (out / "progress.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("1,40,")  # this run's one row, not the other run's


# ------------------------------------------------------------ a trained toy run


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Two TRPO iterations on the toy env, a checkpoint after each."""
    out = tmp_path_factory.mktemp("faults") / "run"
    assert cli.main(BASE + ["--timesteps", "80", "--out", str(out)]) == 0
    return out


def _copy(trained, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(trained, dst)
    return dst


def _iterations(out):
    import csv

    with open(out / "progress.csv", newline="") as f:
        return [int(r["iteration"]) for r in csv.DictReader(f)]


@pytest.mark.parametrize("name, damage", [("state.npz", "truncate"), ("state.npz", "bitflip"),
                                          ("paths.json", "delete"), ("meta.json", "bitflip")])
@pytest.mark.xdist_group("faults_trained")  # one worker trains the shared run once
def test_export_and_resume_skip_a_damaged_newest_checkpoint(trained, tmp_path, capsys, name, damage):
    run = _copy(trained, tmp_path)
    newest = run / "checkpoints" / "ckpt_0000000002"
    DAMAGE[damage](newest / name)
    with pytest.warns(ckpt.CheckpointWarning, match="ckpt_0000000002"):
        assert cli.main(["export", "--checkpoint", str(run / "checkpoints"), "--out", str(tmp_path / "p.npz")]) == 0
    assert "ckpt_0000000001" in capsys.readouterr().out
    with pytest.warns(ckpt.CheckpointWarning, match="ckpt_0000000002"):
        assert cli.main(["train", "--resume", "--timesteps", "120", "--out", str(run), "--quiet"]) == 0
    # the log follows the checkpoint: iteration 2 is redone, not repeated
    assert _iterations(run) == [1, 2, 3]


@pytest.mark.xdist_group("faults_trained")  # one worker trains the shared run once
def test_eval_skips_a_damaged_policy_snapshot(trained, tmp_path, capsys):
    run = _copy(trained, tmp_path)
    os.remove(run / "policy.npz")
    (snap,) = ckpt.list_checkpoints(run / "policy")
    _bitflip(os.path.join(snap, "state.npz"))
    with pytest.warns(ckpt.CheckpointWarning):
        assert cli.main(["eval", "--policy", str(run), "--env", "toy", "--episodes", "2", "--held-out", "0",
                         "--out", str(tmp_path / "eval")]) == 0
    assert "ckpt_0000000002" in json.loads((tmp_path / "eval" / "eval.json").read_text(),
                                           parse_constant=_refuse)["policy_meta"]["checkpoint"]


@pytest.mark.xdist_group("faults_trained")  # one worker trains the shared run once
def test_no_intact_checkpoint_and_garbage_meta_are_clean_errors(trained, tmp_path, capsys):
    run = _copy(trained, tmp_path)
    for path in ckpt.list_checkpoints(run / "checkpoints"):
        _truncate(os.path.join(path, "state.npz"))
    with pytest.warns(ckpt.CheckpointWarning):
        assert cli.main(["export", "--checkpoint", str(run / "checkpoints"), "--out", str(tmp_path / "p.npz")]) == 2
    err = capsys.readouterr().err
    assert f"no intact checkpoint in {run / 'checkpoints'}" in err
    _no_traceback(err)
    with pytest.warns(ckpt.CheckpointWarning):
        assert cli.main(["train", "--resume", "--out", str(run), "--quiet"]) == 2
    _no_traceback(capsys.readouterr().err)
    one = tmp_path / "one"
    shutil.copytree(trained / "checkpoints" / "ckpt_0000000001", one)
    (one / "meta.json").write_text("{garbage")
    os.remove(one / "manifest.json")
    assert cli.main(["export", "--checkpoint", str(one), "--out", str(tmp_path / "q.npz")]) == 2
    err = capsys.readouterr().err
    assert str(one / "meta.json") in err and "not valid JSON" in err


@pytest.mark.xdist_group("faults_trained")  # one worker trains the shared run once
def test_resume_after_a_kill_between_row_and_checkpoint_repeats_no_row(trained, tmp_path):
    run = _copy(trained, tmp_path)
    # killed after iteration 2's progress row, before its checkpoint
    shutil.rmtree(run / "checkpoints" / "ckpt_0000000002")
    assert _iterations(run) == [1, 2]
    assert cli.main(["train", "--resume", "--timesteps", "120", "--out", str(run), "--quiet"]) == 0
    assert _iterations(run) == [1, 2, 3]


@pytest.mark.xdist_group("faults_trained")  # one worker trains the shared run once
def test_resume_refuses_contradicting_settings_and_nothing_to_resume(trained, tmp_path, capsys):
    run = _copy(trained, tmp_path)
    before = (run / "config.json").read_text()
    assert cli.main(["train", "--resume", "--seed", "9", "--timesteps", "120", "--out", str(run), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--seed" in err and "seed=3" in err
    assert cli.main(["train", "--resume", "--algo", "ppo", "--timesteps", "120", "--out", str(run), "--quiet"]) == 2
    assert "--algo" in capsys.readouterr().err
    assert (run / "config.json").read_text() == before
    assert cli.main(BASE + ["--resume", "--timesteps", "40", "--out", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint" in err and not (tmp_path / "empty" / "progress.csv").exists()


# ------------------------------------------------------------ divergence


def test_learning_rates_and_reward_scaling_have_ranges():
    from flexjax.rl.agents import ppo, trpo

    with pytest.raises(ValueError, match=r"value_lr: must be in \(0.0, 1.0\]"):
        trpo.TRPOConfig(value_lr=1e30)
    with pytest.raises(ValueError, match="reward_scaling"):
        trpo.TRPOConfig(reward_scaling=1e30)
    with pytest.raises(ValueError, match="learning_rate"):
        ppo.PPOConfig(learning_rate=2.0)
    with pytest.raises(ValueError, match="reward_scaling"):
        ppo.PPOConfig(reward_scaling=1e9)


def test_the_first_non_finite_value_of_an_update_is_named_with_its_iteration():
    from flexjax.rl.agents import trpo

    good = {"value_loss": 1.0, "grad_norm": 1.0, "surrogate_improvement": 0.0, "kl": 0.0,
            "policy_params_finite": 1.0, "value_params_finite": 1.0, "episode_return": math.nan}
    trpo._check_finite(good, 1)  # a NaN episode return (no episode ended) is not divergence
    for key in ("value_loss", "grad_norm", "kl", "policy_params_finite", "value_params_finite"):
        bad = dict(good, **{key: 0.0 if key.endswith("_finite") else math.inf})
        with pytest.raises(NonFiniteError, match=f"iteration 7.*{key}") as info:
            trpo._check_finite(bad, 7)
        assert info.value.what == key and info.value.iteration == 7


def test_ppo_params_and_losses_are_checked():
    from flexjax.rl import train

    params = ({"mean": np.zeros(2)}, {"w": np.ones(3)}, {"w": np.array([1.0, np.nan])})
    with pytest.raises(NonFiniteError, match="epoch 4: PPO value parameters"):
        train._check_ppo_params(params, 4, None)
    with pytest.raises(NonFiniteError, match="training/policy_loss"):
        train._check_ppo_losses({"training/policy_loss": math.nan, "eval/episode_reward": 1.0}, 2, None)
    train._check_ppo_losses({"eval/episode_reward": math.nan}, 2, None)


def test_training_that_goes_non_finite_stops_keeps_the_last_finite_checkpoint_and_exits_non_zero(
        tmp_path, monkeypatch, capsys):
    """NaN injected into the value network from iteration 3 on (what a far too large value_lr does)."""
    from flexjax.rl.agents import trpo

    real = trpo.make_iteration

    def poisoned(env, config, axis_name=None):
        step = real(env, config, axis_name)

        def iteration(ts):
            bad = ts.iteration >= 2
            ts = ts.replace(value_params=jax.tree.map(lambda x: jnp.where(bad, jnp.nan, x), ts.value_params))
            return step(ts)

        return iteration

    monkeypatch.setattr(trpo, "make_iteration", poisoned)
    out = tmp_path / "run"
    assert cli.main(BASE + ["--timesteps", "160", "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "training diverged at iteration 3" in err and "value" in err and "ckpt_0000000002" in err
    _no_traceback(err)
    assert [os.path.basename(p) for p in ckpt.list_checkpoints(out / "checkpoints")][-1] == "ckpt_0000000002"
    tree_paths, leaves, _ = ckpt.read_leaves(ckpt.latest_checkpoint(out / "checkpoints"))
    assert all(np.all(np.isfinite(x)) for x in leaves if x.dtype.kind == "f")
    assert not (out / "policy.npz").exists() and not (out / "summary.json").exists()


# ------------------------------------------------------------ the exported policy


def _policy_arrays(**kw):
    rng = np.random.default_rng(0)
    layers = [{"w": rng.normal(size=(3, 4)), "b": np.zeros(4)}, {"w": rng.normal(size=(4, 2)), "b": np.zeros(2)}]
    for k, v in kw.items():
        i, name = int(k[1]), k[0]
        layers[i][name] = v
    return {"layers": layers}


def test_export_refuses_non_finite_weights_and_normaliser(tmp_path):
    bad_w = np.ones((3, 4))
    bad_w[1, 2] = np.nan
    with pytest.raises(ValueError, match="w0"):
        export_policy(tmp_path / "p.npz", _policy_arrays(w0=bad_w))
    with pytest.raises(ValueError, match="normaliser: std"):
        export_policy(tmp_path / "p.npz", _policy_arrays(), {"mean": np.zeros(3), "std": np.array([1.0, np.inf, 1.0])})
    assert not (tmp_path / "p.npz").exists()


def _rewrite(src, dst, **changes):
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays.update({k: np.asarray(v) for k, v in changes.items()})
    np.savez(dst, **arrays)
    return dst


@pytest.mark.parametrize("change, match", [
    ({"w1": np.full((4, 2), np.nan)}, "w1"),
    ({"activation": "gelu"}, "activation 'gelu'"),
    ({"obs_std": np.array([1.0, 0.0, 1.0])}, "obs_std must be > 0"),
    ({"action_low": np.array([0.5, 0.5]), "action_high": np.array([-0.5, 1.0])}, "action_low must be <= action_high"),
    ({"obs_mean": np.array([0.0, np.nan, 0.0])}, "obs_mean"),
])
def test_numpy_policy_refuses_a_bad_file(tmp_path, change, match):
    good = export_policy(tmp_path / "good.npz", _policy_arrays())
    bad = _rewrite(good, tmp_path / "bad.npz", **change)
    with pytest.raises(ValueError, match=match) as info:
        NumpyPolicy(bad)
    assert str(bad) in str(info.value)


def test_numpy_policy_refuses_a_truncated_file(tmp_path):
    path = export_policy(tmp_path / "p.npz", _policy_arrays())
    _truncate(path)
    with pytest.raises(ValueError, match="p.npz"):
        NumpyPolicy(path)


def test_a_non_finite_observation_raises_or_gives_the_safe_action(tmp_path):
    path = export_policy(tmp_path / "p.npz", _policy_arrays(), meta={"action_low": -1.0, "action_high": 1.0})
    obs = np.array([[0.1, 0.2, 0.3], [0.1, np.nan, 0.3]])
    with pytest.raises(NonFiniteError, match=r"obs: non-finite value nan at index \[1, 1\]"):
        NumpyPolicy(path)(obs)
    safe = NumpyPolicy(path, nonfinite_obs="safe_action")
    out = safe(obs)
    np.testing.assert_array_equal(out[1], [0.0, 0.0])  # the middle of the box
    np.testing.assert_allclose(out[0], NumpyPolicy(path)(obs[0]))
    assert safe.nonfinite_count == 1 and np.all(np.isfinite(out))
    held = NumpyPolicy(path, nonfinite_obs="safe_action", safe_action=[0.5, -0.25])
    np.testing.assert_array_equal(held(np.full(3, np.inf)), [0.5, -0.25])
    with pytest.raises(ValueError, match="safe_action"):
        NumpyPolicy(path, nonfinite_obs="safe_action", safe_action=[2.0, 0.0])
    with pytest.raises(ValueError, match="nonfinite_obs"):
        NumpyPolicy(path, nonfinite_obs="ignore")


# ------------------------------------------------------------ experiments and tuning flags


def test_rl_rewards_exits_non_zero_naming_the_failed_jobs(tmp_path, monkeypatch, capsys):
    import flexjax.experiments.rl_rewards as rl

    monkeypatch.setattr(rl, "run_parallel", lambda commands, logs, parallel: {n: 1 for n in commands})
    assert cli.main(["experiment", "rl_rewards", "--quick", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("flexjax experiment: error: rl_rewards: 3 of 3 jobs failed")
    for name in ("ppo_r12", "ppo_r14_b2.5e+05", "trpo_r14_b2.5e+05"):
        assert name in err
    assert "training exit code 1" in err and "ppo_r12.train.log" in err
    metrics = json.loads((tmp_path / "metrics.json").read_text(), parse_constant=_refuse)  # kept, strict
    assert metrics["jobs"]["ppo_r12"]["steps"] is None


def test_experiment_options_name_the_key(tmp_path, capsys):
    assert cli.main(["experiment", "rl_rewards", "--quick", "--set", "budget_s=abc", "--out", str(tmp_path)]) == 2
    assert "budget_s: expected a finite number, got 'abc'" in capsys.readouterr().err
    assert cli.main(["experiment", "dsfb_tune_two_link", "--set", "steps=abc", "--out", str(tmp_path)]) == 2
    assert "steps: expected an integer, got 'abc'" in capsys.readouterr().err
    assert cli.main(["experiment", "dsfb_tune_two_link", "--set", "bogus=1", "--out", str(tmp_path)]) == 2
    assert "takes steps" in capsys.readouterr().err


@pytest.mark.parametrize("flags, flag", [(["--lr", "-1"], "--lr"), (["--lr", "nan"], "--lr"), (["--lr", "inf"], "--lr"),
                                         (["--horizon", "0"], "--horizon"), (["--steps", "0"], "--steps"),
                                         (["--gradient", "truncated", "--window", "0"], "--window")])
def test_bad_tuning_flags_are_refused_before_tuning(flags, flag, tmp_path, capsys, monkeypatch):
    import flexjax.fit as fit

    monkeypatch.setattr(fit, "tune_dsfb", lambda *a, **k: pytest.fail("tuned with a bad flag"))
    assert cli.main(["tune", "dsfb", "--out", str(tmp_path)] + flags) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"flexjax tune: error: {flag}:"), err


def test_tune_library_checks_its_learning_rate():
    from flexjax.fit import dsfb as tn

    with pytest.raises(ValueError, match="learning_rate"):
        tn.tune_dsfb(tn.DSFBTuneConfig(T=10), learning_rate=-1.0)
    with pytest.raises(ValueError, match="window"):
        tn.DSFBTuneConfig(T=10, window=0)


# ------------------------------------------------------------ strict JSON


def test_json_outputs_have_no_nan_tokens(tmp_path):
    path = io.write_json(tmp_path / "x.json", {"a": np.array([1.0, np.nan]), "b": np.float64(np.inf),
                                               "c": [float("nan")], "d": np.float32(2.0)})
    assert json.loads(path.read_text(), parse_constant=_refuse) == {"a": [1.0, None], "b": None, "c": [None], "d": 2.0}


# ------------------------------------------------------------ params entering a rollout


@pytest.fixture(scope="module")
def arm():
    from flexjax.model import params as P
    from flexjax.plants.mjx_arm import ArmPlant

    spec, prm = P.sasaki_two_link(segments=1, calibrated=True)
    return ArmPlant(spec, prm), prm


@pytest.mark.parametrize("change, match", [
    (lambda p: p.replace(tip_mass=np.asarray(np.nan)), "tip_mass: must be finite"),
    (lambda p: p.replace(link_mass=-np.asarray(p.link_mass)), "link_mass"),
    (lambda p: p.replace(link_length=0 * np.asarray(p.link_length)), "link_length"),
    (lambda p: p.replace(servo_kd=10 * np.asarray(p.servo_kd)), "needs 4[0-9] physics substeps .* takes 5"),
])
def test_rollout_refuses_non_physical_params_before_running(arm, change, match):
    from flexjax.plants.rollout import rollout, rollout_batch, stack_params

    plant, prm = arm
    bad = change(prm)
    actions = jnp.zeros((3, plant.action_size))
    with pytest.raises(ValueError, match=match):
        rollout(plant, bad, None, actions)
    with pytest.raises(ValueError, match=match):
        rollout_batch(plant, stack_params([prm, bad]), None, actions[None].repeat(2, 0))


def test_randomisation_ranges_are_checked_against_the_physics_step():
    from flexjax.plants.arm_config import ArmConfig
    from flexjax.rl.envs.randomize import RandomizationConfig
    from flexjax.rl.envs.reach import ReachConfig, ReachEnv

    stiff = RandomizationConfig(drive_stiffness_scale=(1.0, 10.0), tip_mass=(0.0, 0.2))
    with pytest.raises(ValueError, match="randomization: the stiffest arm.*substeps"):
        ReachEnv(ReachConfig(arm=ArmConfig(segments=1), randomize=True, randomization=stiff))


def test_simulate_measures_whether_the_arm_holds_the_move():
    """A tip mass the drives cannot carry (``--tip-mass 1000``, the allowed maximum, swings link 2 far
    past its target): the hold error is in summary.json and above 10 deg simulate warns."""
    from flexjax.cli.commands import simulate as sim_cmd
    from flexjax.plants.simulate import StepExperiment

    exp = StepExperiment(moves=(0.0, 0.2, 0.3), t_move=0.1, hold=1.0, back=0.2)
    t = np.arange(0, 1.3, 0.002)
    target = exp.targets(0.002)
    wobble = 0.1 * np.sin(40 * t)[:, None] * (target != 0)  # vibration about the target: not an error
    held = {"t": t, "target": target, "q": target + wobble}
    assert np.max(sim_cmd.hold_error_deg(held, exp)) < 2.0
    sagged = {"t": t, "target": target, "q": target + np.deg2rad([0.0, 90.0, 10.0]) * (target != 0)}
    np.testing.assert_allclose(sim_cmd.hold_error_deg(sagged, exp), [0.0, 90.0, 10.0], atol=1e-9)
    assert sim_cmd.HOLD_WARN_DEG == 10.0


def test_traced_params_are_checked_with_checkify_when_asked():
    from jax.experimental import checkify

    from flexjax.plants import flexjoint as fj
    from flexjax.plants.rollout import rollout

    plant = fj.FlexJointPlant()
    params = plant.default_params()
    state = plant.init(params, jax.random.PRNGKey(0))
    actions = jnp.zeros((5, plant.action_size))
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    name = jax.tree_util.keystr(flat[0][0]).lstrip(".")
    bad = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(params),
                                       [jnp.nan * jnp.ones_like(flat[0][1])] + [x for _, x in flat[1:]])
    with pytest.raises(ValueError, match=f"params.{name}: must be finite"):
        rollout(plant, bad, state, actions)  # concrete: refused at once
    f = checkify.checkify(jax.jit(lambda p: rollout(plant, p, state, actions, check_traced=True)[0]))
    err, _ = f(params)
    err.throw()  # finite: no error
    err, _ = f(bad)
    with pytest.raises(Exception, match=f"params.{name}: must be finite"):
        err.throw()
