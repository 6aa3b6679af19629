"""The jax.device_put_replicated shim lets brax 0.14.2's ppo.train run."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")

from flexjax.rl.agents import brax_compat  # noqa: E402
from flexjax.rl.envs.toy import PointMassReach  # noqa: E402


def test_device_put_replicated_layout():
    devices = jax.local_devices()
    x = {"a": jnp.arange(3.0), "b": (np.int32(4), jnp.ones((2, 2)))}
    y = brax_compat.device_put_replicated(x, devices)
    n = len(devices)
    np.testing.assert_array_equal(np.asarray(y["a"]), np.stack([np.arange(3.0)] * n))
    assert y["b"][0].shape == (n,) and y["b"][1].shape == (n, 2, 2)
    assert [s.device for s in y["a"].addressable_shards] == list(devices)
    # pmap consumes it as a mapped input
    out = jax.pmap(lambda t: t["a"] * 2 + t["b"][0])(y)
    np.testing.assert_array_equal(np.asarray(out), np.stack([np.arange(3.0) * 2 + 4] * n))
    with pytest.raises(ValueError, match="devices"):
        brax_compat.device_put_replicated(x, [])


def test_patched_restores_jax_and_brax():
    from brax.training.agents.ppo import train as ppo_train

    had = hasattr(jax, "device_put_replicated")
    original = ppo_train._unpmap
    with brax_compat.patched():
        assert hasattr(jax, "device_put_replicated") and ppo_train._unpmap is brax_compat.unpmap
    assert hasattr(jax, "device_put_replicated") == had and ppo_train._unpmap is original


def test_install_is_idempotent():
    brax_compat.install()
    assert hasattr(jax, "device_put_replicated")
    assert brax_compat.install() is False


# slow: brax's own PPO, called directly (~50 s of compile on 2 cores); the fast
# suite runs the same brax train through the shim in tests/test_ppo.py.
@pytest.mark.slow
def test_shim_makes_brax_ppo_train_run():
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train

    brax_compat.install()
    env = PointMassReach()
    factory = lambda o, a, preprocess_observations_fn: ppo_networks.make_ppo_networks(  # noqa: E731
        o, a, preprocess_observations_fn=preprocess_observations_fn,
        policy_hidden_layer_sizes=(16, 16), value_hidden_layer_sizes=(16, 16))
    steps = []
    make_policy, params, metrics = ppo_train.train(
        environment=env, num_timesteps=2000, num_envs=8, episode_length=50, unroll_length=10, batch_size=8,
        num_minibatches=4, num_updates_per_batch=1, num_evals=1, num_eval_envs=4, network_factory=factory,
        normalize_observations=True, seed=0, progress_fn=lambda s, m: steps.append(s))
    assert steps and steps[-1] >= 2000
    assert np.isfinite(metrics["eval/episode_reward"])
    # the normaliser saw data and the policy is usable
    assert float(np.max(np.abs(np.asarray(params[0].mean)))) > 0
    act, _ = make_policy(params, deterministic=True)(jnp.zeros((2, 6)), jax.random.PRNGKey(0))
    assert act.shape == (2, 2) and bool(jnp.all(jnp.abs(act) <= 1))


def test_unpmap_gives_device_0s_slice_uncommitted_and_mesh_free():
    x = {"a": jnp.arange(3.0), "b": jnp.asarray(0.5)}
    y = brax_compat.unpmap(jax.pmap(lambda t: jax.tree.map(lambda v: v * 2, t), axis_name="i")(
        brax_compat.device_put_replicated(x, jax.local_devices())))
    np.testing.assert_array_equal(np.asarray(y["a"]), np.arange(3.0) * 2)
    assert float(y["b"]) == 1.0 and not y["b"].weak_type
    for leaf in jax.tree.leaves(y):
        # what the evaluator's own env state is like, so brax's eval unroll compiles once (module doc)
        assert not leaf.committed and leaf.aval.sharding.mesh.empty
