"""ONNX export: the graph under onnxruntime equals NumpyPolicy and the JAX policy on random
observations, for every activation and action transform."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.rl import export
from flexjax.rl.agents import networks as nets
from test_export import _snapshot

onnxruntime = pytest.importorskip("onnxruntime")
from flexjax.rl.export_onnx import export_onnx  # noqa: E402


@pytest.mark.parametrize("activation,transform,obs_clip,out_mult", [
    ("relu", "clip", 3.0, 1), ("swish", "tanh", math.inf, 2), ("tanh", "clip", math.inf, 1), ("elu", "clip", 1.0, 1),
    ("swish", "expected_clip", 3.0, 1),
])
def test_onnx_policy_matches_numpy_and_jax(tmp_path, activation, transform, obs_clip, out_mult):
    snap = _snapshot(activation, transform, obs_clip, out_mult)
    npz = export.export_policy(tmp_path / "p.npz", snap, meta={"env": "toy"})
    path = export_onnx(npz, tmp_path / "p.onnx")
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    obs = np.random.default_rng(3).normal(loc=2.0, scale=4.0, size=(256, 5))
    got = session.run(["action"], {"obs": obs.astype(np.float32)})[0]
    assert got.shape == (256, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, export.NumpyPolicy(npz)(obs), atol=1e-5, rtol=0)
    np.testing.assert_allclose(got, np.asarray(nets.deterministic_action(snap, jnp.asarray(obs))), atol=1e-5, rtol=0)
    if transform == "clip":  # both the clipped and the interior part of the box are exercised
        assert np.any(np.abs(got) == 1.0) and np.any(np.abs(got) < 0.9)
