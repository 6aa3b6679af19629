"""numpy export of policies: equality with the JAX policy, and no JAX at import."""

import math
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.rl import export
from flexjax.rl.agents import networks as nets


def _snapshot(activation="relu", transform="clip", obs_clip=3.0, out_mult=1):
    key = jax.random.PRNGKey(0)
    k_p, k_n = jax.random.split(key)
    params = nets.init_policy(k_p, 5, 3, hidden=(16, 8), output_scale=2.0)
    if out_mult > 1:  # a brax-like head with [loc, scale] outputs
        params = {"layers": nets.mlp_init(k_p, [5, 16, 8, 3 * out_mult], final_scale=2.0)}
    st = nets.normaliser_init(5)
    rng = np.random.default_rng(1)
    st = nets.normaliser_update(st, jnp.asarray(rng.normal(loc=2.0, scale=[0.5, 1, 2, 3, 4], size=(300, 5))))
    return nets.PolicySnapshot(params=params, normaliser=st, action_size=3, activation=activation,
                               action_transform=transform, obs_clip=obs_clip)


@pytest.mark.parametrize("activation,transform,obs_clip,out_mult", [
    ("relu", "clip", 3.0, 1), ("swish", "tanh", math.inf, 2), ("tanh", "clip", math.inf, 1), ("elu", "clip", 1.0, 1),
    ("swish", "expected_clip", 3.0, 1),
])
def test_numpy_policy_matches_jax(tmp_path, activation, transform, obs_clip, out_mult):
    snap = _snapshot(activation, transform, obs_clip, out_mult)
    path = export.export_policy(tmp_path / "p.npz", snap, meta={"env": "toy", "arr": np.arange(2)})
    pol = export.NumpyPolicy(path)
    rng = np.random.default_rng(2)
    obs = rng.normal(loc=2.0, scale=4.0, size=(64, 5))
    want = np.asarray(nets.deterministic_action(snap, jnp.asarray(obs)))
    got = pol(obs)
    assert got.shape == (64, 3)
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(pol(obs[3]), want[3], atol=1e-5, rtol=0)
    assert pol.meta == {"env": "toy", "arr": [0, 1]}
    assert (pol.obs_size, pol.action_size, pol.activation, pol.action_transform) == (5, 3, activation, transform)
    # the comparison exercises both the clipped and the interior part of the action box
    if transform == "clip":
        assert np.any(np.abs(want) == 1.0) and np.any(np.abs(want) < 0.9)
    # independent numpy reference written out by hand for the relu case
    if activation == "relu":
        x = np.clip((obs - np.asarray(snap.normaliser.mean)) / np.asarray(snap.normaliser.std), -3, 3)
        L = snap.params["layers"]
        h = np.maximum(x @ np.asarray(L[0]["w"]) + np.asarray(L[0]["b"]), 0)
        h = np.maximum(h @ np.asarray(L[1]["w"]) + np.asarray(L[1]["b"]), 0)
        np.testing.assert_allclose(got, np.clip(h @ np.asarray(L[2]["w"]) + np.asarray(L[2]["b"]), -1, 1), atol=1e-12)


def test_expected_clipped_action_is_the_mean_of_the_clipped_sampled_action():
    # reference: Monte Carlo over the TRPO sampling rule, clip(mean + std * noise, -1, 1)
    snap = _snapshot()
    snap = snap.replace(params=dict(snap.params, log_std=jnp.log(jnp.array([0.2, 0.7, 1.5]))))
    obs = jnp.asarray(np.random.default_rng(3).normal(loc=2.0, scale=4.0, size=(6, 5)))
    mean = np.asarray(nets.mlp_apply(snap.params["layers"], nets.normalise(snap.normaliser, obs, 3.0))[:, :3])
    assert np.abs(mean).max() > 1.0 and np.abs(mean).min() < 1.0  # both sides of the bounds are exercised
    noise = np.random.default_rng(4).standard_normal((400_000, 1, 3))
    mc = np.clip(mean + np.array([0.2, 0.7, 1.5]) * noise, -1, 1).mean(axis=0)
    expected = nets.with_action_rule(snap, "expected")
    assert expected.action_transform == "expected_clip" and nets.with_action_rule(snap, "mean") is snap
    got = np.asarray(nets.deterministic_action(expected, obs))
    np.testing.assert_allclose(got, mc, atol=6e-3)  # MC standard error <= 1 / sqrt(4e5) = 1.6e-3
    np.testing.assert_allclose(export.expected_clip(mean, np.array([0.2, 0.7, 1.5])), got, atol=1e-5)  # numpy twin
    # a vanishing std gives the deterministic action back
    sharp = snap.replace(params=dict(snap.params, log_std=jnp.full(3, -12.0)))
    np.testing.assert_allclose(np.asarray(nets.deterministic_action(nets.with_action_rule(sharp, "expected"), obs)),
                               np.asarray(nets.deterministic_action(sharp, obs)), atol=1e-5)
    with pytest.raises(ValueError, match="action_rule: 'expected' needs a clipped-Gaussian"):
        nets.with_action_rule(_snapshot(transform="tanh", out_mult=2), "expected")
    with pytest.raises(ValueError, match="action_rule"):
        nets.with_action_rule(snap, "sampled")


def test_expected_clip_export_needs_log_std_and_marks_its_format(tmp_path):
    snap = _snapshot()
    with pytest.raises(ValueError, match="action_transform: 'expected_clip' needs the policy's log_std"):
        export.export_policy(tmp_path / "p.npz", {"layers": snap.params["layers"]}, snap.normaliser,
                             meta={"action_transform": "expected_clip"})
    with pytest.raises(ValueError, match="needs the policy's log_std"):
        nets.PolicySnapshot(params={"layers": snap.params["layers"]}, normaliser=snap.normaliser, action_size=3,
                            action_transform="expected_clip")
    # a reader that knows only clip / tanh (format 1) must refuse the file, not read it as clip
    v2 = np.load(export.export_policy(tmp_path / "e.npz", nets.with_action_rule(snap, "expected")))
    v1 = np.load(export.export_policy(tmp_path / "c.npz", snap))
    assert int(v2["format_version"]) == 2 and int(v1["format_version"]) == 1


def test_params_to_numpy_and_raw_export(tmp_path):
    snap = _snapshot()
    d = nets.policy_params_to_numpy(snap.params)
    assert sorted(d) == ["b0", "b1", "b2", "log_std", "w0", "w1", "w2"]
    assert all(isinstance(v, np.ndarray) for v in d.values())
    # raw params + normaliser + meta gives the same file content as the snapshot form
    p1 = export.export_policy(tmp_path / "a.npz", snap)
    p2 = export.export_policy(tmp_path / "b.npz", snap.params, snap.normaliser, snap.meta())
    obs = np.random.default_rng(3).normal(size=(10, 5))
    np.testing.assert_array_equal(export.NumpyPolicy(p1)(obs), export.NumpyPolicy(p2)(obs))
    np.testing.assert_array_equal(export.NumpyPolicy(p1).log_std, d["log_std"])


def test_export_rejects_bad_input(tmp_path):
    snap = _snapshot()
    with pytest.raises(ValueError, match="activation"):
        export.export_policy(tmp_path / "x.npz", snap.params, None, {"activation": "gelu"})
    with pytest.raises(ValueError, match="normaliser"):
        export.export_policy(tmp_path / "x.npz", snap.params, {"mean": np.zeros(4), "std": np.ones(4)})
    with pytest.raises(ValueError, match="action_size"):
        export.export_policy(tmp_path / "x.npz", snap.params, None, {"action_size": 7})
    pol = export.NumpyPolicy(export.export_policy(tmp_path / "ok.npz", snap))
    with pytest.raises(ValueError, match="obs"):
        pol(np.zeros(4))
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".tmp")]


def test_numpy_policy_does_not_import_jax(tmp_path):
    snap = _snapshot()
    path = export.export_policy(tmp_path / "p.npz", snap)
    want = np.asarray(nets.deterministic_action(snap, jnp.ones((2, 5))))
    np.save(tmp_path / "want.npy", want)
    code = (
        "import sys, numpy as np\n"
        "import flexjax.rl.export as ex\n"
        f"p = ex.NumpyPolicy({str(path)!r})\n"
        "a = p(np.ones((2, 5)))\n"
        f"assert np.allclose(a, np.load({str(tmp_path / 'want.npy')!r}), atol=1e-5, rtol=0), a\n"
        "bad = sorted(m for m in sys.modules if m == 'jax' or m.startswith('jax.') or m == 'jaxlib')\n"
        "assert not bad, bad\n"
        "print('ok')\n"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root,
                         env={**os.environ, "PYTHONPATH": root})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
