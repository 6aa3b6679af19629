"""Checkpoint save / load and TRPO resume."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.rl.agents import checkpoint as ckpt
from flexjax.rl.agents import trpo
from flexjax.rl.envs.toy import PointMassReach


def _tree(x=1.0):
    return {
        "a": jnp.arange(6.0).reshape(2, 3) * x,
        "b": [jnp.array(3, jnp.int32), jnp.ones(2, jnp.float32) * x],
        "key": jax.random.PRNGKey(42),
    }


def test_roundtrip_latest_and_pruning(tmp_path):
    root = tmp_path / "ck"
    for step in (3, 10, 7):
        ckpt.save_checkpoint(root, step, _tree(step), {"note": "s", "tup": (1, 2)}, keep=2)
    paths = ckpt.list_checkpoints(root)
    assert [os.path.basename(p) for p in paths] == ["ckpt_0000000007", "ckpt_0000000010"]
    assert ckpt.latest_checkpoint(root).endswith("ckpt_0000000010")
    tree, meta = ckpt.restore_latest(root, _tree())
    want = _tree(10)
    for got, exp in zip(jax.tree_util.tree_leaves(tree), jax.tree_util.tree_leaves(want)):
        assert got.dtype == exp.dtype
        np.testing.assert_array_equal(np.asarray(got), np.asarray(exp))
    assert meta["step"] == 10 and meta["note"] == "s" and meta["tup"] == [1, 2]
    # incomplete checkpoints (no meta.json) and temp dirs are ignored
    os.makedirs(root / "ckpt_0000000099")
    os.makedirs(root / ".tmp_ckpt_xyz")
    assert ckpt.latest_checkpoint(root).endswith("ckpt_0000000010")
    assert ckpt.restore_latest(tmp_path / "empty", _tree()) is None
    # no leftover temp dirs from the writes
    assert not [n for n in os.listdir(root) if n.startswith(".tmp") and n != ".tmp_ckpt_xyz"]


def test_structure_mismatch_and_bad_input(tmp_path):
    path = ckpt.save_checkpoint(tmp_path, 1, _tree())
    with pytest.raises(ValueError, match="structure"):
        ckpt.load_checkpoint(path, {"a": jnp.zeros((2, 3))})
    wrong_shape = _tree()
    wrong_shape["a"] = jnp.zeros((3, 2))
    with pytest.raises(ValueError, match="shape"):
        ckpt.load_checkpoint(path, wrong_shape)
    with pytest.raises(ValueError, match="step"):
        ckpt.save_checkpoint(tmp_path, -1, _tree())
    with pytest.raises(ValueError, match="keep"):
        ckpt.save_checkpoint(tmp_path, 2, _tree(), keep=0)


def _cfg(**kw):
    # the config of the CLI's resume / time-budget tests (tests/test_train_cli.py): the same compiled programs
    base = dict(num_envs=4, unroll_length=10, policy_hidden=(16, 16), value_hidden=(16, 16), value_batch_size=16,
                checkpoint_every=1)
    base.update(kw)
    return trpo.TRPOConfig(**base)


@pytest.mark.xdist_group("trpo_toy_cli")
def test_resume_gives_identical_params(tmp_path):
    env = PointMassReach()
    cfg = _cfg()
    n = 4 * cfg.batch_size
    snap_a, _ = trpo.train(env, cfg, num_timesteps=n, seed=3, checkpoint_dir=tmp_path / "a")
    _, m_half = trpo.train(env, cfg, num_timesteps=n // 2, seed=3, checkpoint_dir=tmp_path / "b")
    assert m_half["iteration"] == 2
    snap_b, m_b = trpo.train(env, cfg, num_timesteps=n, seed=3, checkpoint_dir=tmp_path / "b", resume=True)
    assert [m["iteration"] for m in m_b["history"]] == [3, 4]
    for x, y in zip(jax.tree_util.tree_leaves(snap_a), jax.tree_util.tree_leaves(snap_b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-9)
    # the full training state (value params, Adam moments, env states, key) matches too
    pa, pb = ckpt.latest_checkpoint(tmp_path / "a"), ckpt.latest_checkpoint(tmp_path / "b")
    with np.load(os.path.join(pa, "state.npz")) as da, np.load(os.path.join(pb, "state.npz")) as db:
        assert sorted(da.files) == sorted(db.files)
        for k in da.files:
            np.testing.assert_allclose(da[k], db[k], rtol=1e-6, atol=1e-9, err_msg=k)
    meta = json.load(open(os.path.join(pb, "meta.json")))
    assert meta["iteration"] == 4 and meta["env_steps"] == n and meta["config"]["num_envs"] == 4
    # params did change during training (the comparison is not vacuous)
    init = trpo.init_train_state(env, cfg, jax.random.PRNGKey(3))
    moved = jnp.max(jnp.abs(snap_a.params["layers"][0]["w"] - init.policy_params["layers"][0]["w"]))
    assert float(moved) > 1e-4
    # resuming with a structurally different config fails clearly
    with pytest.raises(ValueError, match="num_envs"):
        trpo.train(env, _cfg(num_envs=8), num_timesteps=n, seed=3, checkpoint_dir=tmp_path / "b", resume=True)
