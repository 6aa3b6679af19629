"""TRPO components against independent references, and a short training run."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from flexjax.plants.arm_config import ArmConfig
from flexjax.rl.agents import networks as nets
from flexjax.rl.agents import trpo
from flexjax.rl.envs.toy import PointMassReach


def _numpy_gae(rewards, values, dones, bootstrap, gamma, lam):
    T = rewards.shape[0]
    adv = np.zeros_like(rewards)
    last = np.zeros_like(bootstrap)
    for t in reversed(range(T)):
        next_v = bootstrap if t == T - 1 else values[t + 1]
        nonterminal = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_v * nonterminal - values[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    return adv


def test_gae_matches_numpy_reverse_loop():
    rng = np.random.default_rng(0)
    T, B = 23, 4
    rewards = rng.normal(size=(T, B))
    values = rng.normal(size=(T, B))
    dones = (rng.random((T, B)) < 0.15).astype(float)
    bootstrap = rng.normal(size=B)
    got = trpo.gae(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(dones), jnp.asarray(bootstrap), 0.995, 0.97)
    want = _numpy_gae(rewards, values, dones, bootstrap, 0.995, 0.97)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12, atol=1e-12)
    # lambda = 1, no dones: advantage = discounted return + gamma^(T-t) V_T - V_t
    got1 = trpo.gae(jnp.asarray(rewards), jnp.asarray(values), jnp.zeros((T, B)), jnp.asarray(bootstrap), 0.9, 1.0)
    disc = np.array([[0.9 ** (k - t) if k >= t else 0.0 for k in range(T)] for t in range(T)])
    ret = disc @ rewards + (0.9 ** (T - np.arange(T)))[:, None] * bootstrap[None]
    np.testing.assert_allclose(np.asarray(got1), ret - values, rtol=1e-10, atol=1e-10)


@jax.jit
def _init_small_policy(key):
    return nets.init_policy(key, 3, 2, hidden=(5,), init_log_std=-0.3, output_scale=1.0)


def _small_problem(seed=0, n=40):
    key = jax.random.PRNGKey(seed)
    k_p, k_o, k_s = jax.random.split(key, 3)
    # jitted: eager, the initialiser is a compile per primitive (~6 s)
    params = _init_small_policy(k_p)
    params["log_std"] = params["log_std"] + jnp.array([0.1, -0.2])
    obs = jax.random.normal(k_o, (n, 3))
    flat0, unravel = ravel_pytree(params)
    mean0, log_std0 = nets.policy_apply(params, obs)

    def kl(flat):
        m, s = nets.policy_apply(unravel(flat), obs)
        return jnp.mean(nets.gaussian_kl(mean0, log_std0, m, s))

    return params, obs, flat0, unravel, kl


def test_fvp_equals_kl_hessian_and_fisher():
    params, obs, flat0, unravel, kl = _small_problem()
    v = jax.random.normal(jax.random.PRNGKey(7), flat0.shape)

    def outs(flat, o):
        m, s = nets.policy_apply(unravel(flat), o)
        return jnp.concatenate([m, s])

    # one jit for everything: eager, each primitive is its own small compile (25 s here)
    @jax.jit
    def products(v):
        fvp = trpo.fisher_vector_product(kl, flat0, v)
        hv = jax.hessian(kl)(flat0) @ v
        # independent reference: Gaussian Fisher J^T diag(1/sigma^2, 2) J averaged over obs
        J = jax.vmap(lambda o: jax.jacrev(outs)(flat0, o))(obs)  # [N, 2A, P]
        _, s0 = nets.policy_apply(params, obs)
        w = jnp.concatenate([jnp.exp(-2 * s0), 2 * jnp.ones_like(s0)], axis=1)  # [N, 2A]
        fv = jnp.einsum("nip,ni,niq->pq", J, w, J) @ v / obs.shape[0]
        # pytree form
        fvp_tree = trpo.fisher_vector_product(lambda p: kl(ravel_pytree(p)[0]), params, unravel(v))
        return fvp, hv, fv, ravel_pytree(fvp_tree)[0]

    fvp, hv, fv, fvp_tree = map(np.asarray, products(v))
    rel = np.linalg.norm(fvp - hv) / np.linalg.norm(hv)
    assert rel < 1e-5, rel
    rel_f = np.linalg.norm(fvp - fv) / np.linalg.norm(fv)
    assert rel_f < 1e-5, rel_f
    # pytree form gives the same vector
    np.testing.assert_allclose(fvp_tree, fvp, rtol=1e-10, atol=1e-12)


def test_conjugate_gradient_solves_damped_system():
    rng = np.random.default_rng(1)
    n = 25
    M = rng.normal(size=(n, n))
    A = M @ M.T / n  # PSD, some small eigenvalues
    b = rng.normal(size=n)
    x = trpo.conjugate_gradient(lambda p: jnp.asarray(A) @ p, jnp.asarray(b), iters=60, damping=0.1,
                                residual_tol=1e-24)
    res = np.linalg.norm((A + 0.1 * np.eye(n)) @ np.asarray(x) - b) / np.linalg.norm(b)
    assert res < 1e-8, res
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(A + 0.1 * np.eye(n), b), rtol=1e-7)
    # on a real Fisher-vector product (20 iterations, as in the published config)
    _, _, flat0, _, kl = _small_problem(seed=3)
    g = jax.random.normal(jax.random.PRNGKey(2), flat0.shape)
    s, H = jax.jit(lambda g: (
        trpo.conjugate_gradient(lambda p: trpo.fisher_vector_product(kl, flat0, p), g, iters=20, damping=0.1),
        jax.hessian(kl)(flat0)))(g)
    H = np.asarray(H)
    want = np.linalg.solve(H + 0.1 * np.eye(H.shape[0]), np.asarray(g))
    rel = np.linalg.norm(np.asarray(s) - want) / np.linalg.norm(want)
    assert rel < 1e-4, rel


def test_line_search_respects_kl_and_rejects_bad_steps():
    params, obs, flat0, unravel, kl = _small_problem(seed=4, n=64)
    rng = np.random.default_rng(4)
    actions = jnp.asarray(rng.normal(size=(obs.shape[0], 2)))
    adv = jnp.asarray(rng.normal(size=obs.shape[0]))
    m0, s0 = nets.policy_apply(params, obs)
    logp0 = nets.gaussian_log_prob(m0, s0, actions)

    def surrogate(flat):
        m, s = nets.policy_apply(unravel(flat), obs)
        return jnp.mean(jnp.exp(nets.gaussian_log_prob(m, s, actions) - logp0) * adv)

    cfg = trpo.TRPOConfig(max_kl=0.01, num_envs=1, unroll_length=64)
    # kl / surrogate evaluations and the line searches each in one jit (eager costs a compile per primitive)
    kl_j, surrogate_j = jax.jit(kl), jax.jit(surrogate)
    search = jax.jit(lambda step, backtracks: trpo.line_search(surrogate, kl, flat0, step, cfg.max_kl, backtracks),
                     static_argnums=1)
    res, _ = jax.jit(lambda f: trpo.natural_gradient_step(surrogate, kl, f, cfg))(flat0)
    assert bool(res.accepted)
    kl_new = float(kl_j(res.params))
    assert kl_new <= cfg.max_kl + 1e-12
    np.testing.assert_allclose(float(res.kl), kl_new, rtol=1e-10)
    assert float(surrogate_j(res.params) - surrogate_j(flat0)) > 0
    np.testing.assert_allclose(float(res.improvement), float(surrogate_j(res.params) - surrogate_j(flat0)), rtol=1e-10)
    # the full natural step sits near the KL boundary (quadratic model of the KL)
    step = res.params - flat0
    full = step / float(res.step_fraction)
    assert 0.3 * cfg.max_kl < float(kl_j(flat0 + full)) < 3.0 * cfg.max_kl
    # a deliberately too-large step, no backtracking: rejected, params unchanged
    big = search(100.0 * full, 0)
    assert float(kl_j(flat0 + 100.0 * full)) > cfg.max_kl
    assert not bool(big.accepted)
    np.testing.assert_array_equal(np.asarray(big.params), np.asarray(flat0))
    # with backtracking the same step is shrunk until it satisfies the KL bound
    bt = search(100.0 * full, 10)
    assert bool(bt.accepted) and float(kl_j(bt.params)) <= cfg.max_kl
    assert float(bt.step_fraction) <= 0.5**6
    # a small step that lowers the surrogate is rejected although its KL is tiny
    worse = search(-0.1 * full, 3)
    assert not bool(worse.accepted)
    np.testing.assert_array_equal(np.asarray(worse.params), np.asarray(flat0))


def test_normaliser_matches_numpy_moments():
    rng = np.random.default_rng(5)
    batches = [rng.normal(loc=[1.0, -2.0, 0.5], scale=[0.1, 3.0, 1.0], size=(n, 3)) for n in (7, 50, 1, 200)]
    st = nets.normaliser_init(3)
    for b in batches:
        st = nets.normaliser_update(st, jnp.asarray(b))
    allx = np.concatenate(batches)
    np.testing.assert_allclose(np.asarray(st.mean), allx.mean(0), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(st.std), allx.std(0), rtol=1e-10)
    assert float(st.count) == allx.shape[0]
    x = jnp.asarray(rng.normal(size=(4, 3)) * 50)
    got = nets.normalise(st, x, clip=5.0)
    np.testing.assert_allclose(np.asarray(got), np.clip((np.asarray(x) - allx.mean(0)) / allx.std(0), -5, 5),
                               rtol=1e-10)


def test_config_validation():
    with pytest.raises(ValueError, match="max_kl"):
        trpo.TRPOConfig(max_kl=0.0)
    with pytest.raises(ValueError, match="gae_lambda"):
        trpo.TRPOConfig(gae_lambda=1.5)
    with pytest.raises(ValueError, match="value_batch_size"):
        trpo.TRPOConfig(num_envs=2, unroll_length=10, value_batch_size=64)
    with pytest.raises(ValueError, match="activation"):
        trpo.TRPOConfig(activation="sigmoidish")
    cfg = trpo.default_config()
    assert cfg.batch_size == 5000 and cfg.cg_iters == 20 and cfg.cg_damping == 0.1
    assert (cfg.discount, cfg.gae_lambda, cfg.value_epochs, cfg.value_batch_size) == (0.995, 0.97, 5, 64)
    assert (cfg.max_backtracks, cfg.max_kl, cfg.entropy_coef, cfg.policy_hidden) == (10, 0.01, 0.0, (200, 200))


# The small toy config that tests/test_train_cli.py's toy run trains (seed 0) and the normaliser
# regression test below (seed 4): one compiled iteration serves the three. At max_kl 0.01 it learned
# on all of seeds 0-11 (mean return of the last 3 of 40 iterations > 30, from ~20).
TOY = dict(num_envs=16, unroll_length=50, policy_hidden=(32, 32), value_hidden=(32, 32), value_lr=3e-3)


@pytest.mark.xdist_group("trpo_toy_learn")
def test_trpo_improves_toy_return():
    env = PointMassReach()
    cfg = trpo.TRPOConfig(**TOY)
    seen = []
    snap, metrics = trpo.train(env, cfg, num_timesteps=40 * cfg.batch_size, seed=1, progress_fn=seen.append)
    hist = metrics["history"]
    assert len(seen) == len(hist) == 40
    for key in ("steps", "steps_per_sec", "episode_return", "kl", "entropy", "value_loss",
                "surrogate_improvement", "wall_time"):
        assert all(math.isfinite(m[key]) for m in hist), key
    assert [m["steps"] for m in hist] == [800 * (i + 1) for i in range(40)]
    assert all(m["kl"] <= cfg.max_kl + 1e-9 for m in hist)
    first = hist[0]["episode_return"]
    last = np.mean([m["episode_return"] for m in hist[-3:]])
    print(f"toy TRPO: episode return {first:.2f} -> {last:.2f}")
    assert last > first + 8.0, (first, last)
    # the returned snapshot gives actions inside the action box
    a = nets.deterministic_action(snap, jnp.zeros((1, 6)))
    assert a.shape == (1, 2) and bool(jnp.all(jnp.abs(a) <= 1.0))


@pytest.mark.xdist_group("trpo_toy_learn")  # tests/test_train_cli.py's toy run: the same compiled programs
def test_policy_step_uses_the_rollouts_observation_normaliser():
    # Regression: the surrogate's pi_old once saw observations normalised with statistics updated
    # by the new batch, not the policy that drew the actions; with this config and seed the
    # return then fell 24 -> 11 over 40 iterations (the mass drifted away from its targets).
    cfg = trpo.TRPOConfig(**TOY)
    assert cfg.normalize_observations
    _, metrics = trpo.train(PointMassReach(), cfg, num_timesteps=40 * cfg.batch_size, seed=4)
    ret = [m["episode_return"] for m in metrics["history"]]
    assert np.mean(ret[-3:]) > ret[0] + 8.0, ret


_MULTI_DEVICE = r"""
import json, os, sys, tempfile
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from flexjax.rl.agents import checkpoint as ck, trpo
from flexjax.rl.envs.toy import PointMassReach
assert jax.local_device_count() == 2
cfg = trpo.TRPOConfig(num_envs=8, unroll_length=50, policy_hidden=(16,), value_hidden=(16,), num_devices=2)
d = tempfile.mkdtemp()
snap, m = trpo.train(PointMassReach(), cfg, num_timesteps=2 * cfg.batch_size, seed=0, checkpoint_dir=d)
assert all(np.isfinite(h["kl"]) and h["num_episodes"] == 8 for h in m["history"]), m["history"]
path = ck.latest_checkpoint(d)
names = json.load(open(os.path.join(path, "paths.json")))
with np.load(os.path.join(path, "state.npz")) as z:
    for i, name in enumerate(names):
        x = z["leaf_%05d" % i]
        assert x.shape[0] == 2, (name, x.shape)
        if name.startswith((".policy_params", ".value_params", ".normaliser", ".value_opt_state")):
            np.testing.assert_array_equal(x[0], x[1], err_msg=name)
        if name == ".key":
            assert not np.array_equal(x[0], x[1])
print("ok")
"""


@pytest.mark.slow  # a fresh 2-device process compiles everything again (~70 s on 2 cores)
def test_data_parallel_over_two_host_devices_keeps_params_replicated():
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": root}
    out = subprocess.run([sys.executable, "-c", _MULTI_DEVICE], capture_output=True, text=True, cwd=root, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


@pytest.mark.slow
def test_reach_iteration_compiles_once(caplog):
    """The MJX reach env's state mixes committed and uncommitted arrays; train() must commit it,
    or call 2 recompiles the whole iteration (measured: 133 s -> 81 s for 3 tiny iterations)."""
    import logging

    from flexjax.rl.envs.reach import ReachConfig, ReachEnv

    env = ReachEnv(ReachConfig(arm=ArmConfig(segments=1)))
    cfg = trpo.TRPOConfig(num_envs=2, unroll_length=3, value_batch_size=6, cg_iters=2, value_epochs=1)
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        _, m = trpo.train(env, cfg, num_timesteps=3 * cfg.batch_size, seed=0)
    compiles = [r for r in caplog.records if "Compiling jit(iteration)" in r.getMessage()]
    assert len(compiles) == 1
    assert len(m["history"]) == 3
