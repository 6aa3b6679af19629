"""Reach env, rewards and randomisation.

References: the RL reward formulas evaluated by hand in numpy; C MuJoCo's
``mj_forward`` tip site for the rigid forward kinematics of the targets; the
documented ranges / held-out bands for randomisation. The MJX part compiles
one vmapped reset and one vmapped step (segments=1) and reuses them.
"""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from flexjax.plants.arm_config import ArmConfig
from flexjax.rl.envs import randomize as rnd
from flexjax.rl.envs import rewards as rw
from flexjax.rl.envs.reach import ReachConfig, ReachEnv
from flexjax.model.params import sasaki_two_link

B = 2  # one batch size for every MJX call: each new shape is another ~20-60 s compile on CPU
EPISODE = 100  # 500 physics steps; vmapped MJX is slow on a CPU (see rollout_batch)


# ---------------------------------------------------------------- rewards (no MJX)


def test_rewards_equal_spec_formulas():
    tip = np.array([0.1, -0.2, 0.7])
    target = np.array([0.4, 0.2, 0.7])  # |e - g| = 0.5 exactly (3-4-5)
    eps, beta, eps_st = 1.0e-5, 2.5e5, -2.982e-6
    r_pos = 1 / 1.5
    r_eps = 1 / (1 + 2.5e5 * (1.0e-5 + 2.982e-6))  # = 1 / 4.2455
    np.testing.assert_allclose(rw.r12(tip, target), r_pos, rtol=1e-14)
    np.testing.assert_allclose(rw.r13(tip, target, eps, beta, eps_st), r_pos + r_eps, rtol=1e-14)
    np.testing.assert_allclose(rw.r14(tip, target, eps, beta, eps_st), r_pos * r_eps, rtol=1e-14)
    np.testing.assert_allclose(r_eps, 1 / 4.2455, rtol=1e-14)
    # at the steady strain the strain term is exactly 1: R14 == R12, R13 == R12 + 1
    np.testing.assert_allclose(rw.r14(tip, target, eps_st, beta, eps_st), r_pos, rtol=1e-14)
    for kind, want in [("r12", r_pos), ("r13", r_pos + r_eps), ("r14", r_pos * r_eps)]:
        r, terms = rw.reward(rw.RewardConfig(kind=kind, beta=beta), jnp.asarray(tip), jnp.asarray(target), eps)
        np.testing.assert_allclose(r, want, rtol=1e-14)
        np.testing.assert_allclose(terms["r_pos"], r_pos, rtol=1e-14)
        np.testing.assert_allclose(terms["r_strain"], r_eps, rtol=1e-14)
    # batched: [4, 3] tips
    tips = np.stack([target + np.array([d, 0, 0]) for d in (0.0, 1.0, 2.0, 3.0)])
    np.testing.assert_allclose(rw.r12(tips, target), [1, 1 / 2, 1 / 3, 1 / 4], rtol=1e-14)
    # strain channel: the paper's formula at link 0 by default; the root moment (link, axis) on request
    y = {"strain": jnp.array([[1.0, 2.0], [3.0, 4.0]]), "strain_paper": jnp.array([5.0, 6.0])}
    assert float(rw.strain_channel(rw.RewardConfig(), y)) == 5.0
    assert float(rw.strain_channel(rw.RewardConfig(strain_source="torque"), y)) == 1.0
    assert float(rw.strain_channel(rw.RewardConfig(strain_source="torque", strain_link=1, strain_axis=1), y)) == 4.0


def test_reward_config_checks():
    assert rw.default_config().kind == "r14" and rw.default_config().beta == 2.5e5
    with pytest.raises(ValueError, match="beta"):
        rw.RewardConfig(beta=4e5)
    with pytest.raises(ValueError, match="beta"):
        rw.RewardConfig(beta=5e3)
    with pytest.raises(ValueError, match="kind"):
        rw.RewardConfig(kind="r15")
    with pytest.raises(ValueError, match="strain_axis"):
        rw.RewardConfig(strain_axis=2)
    with pytest.raises(ValueError, match="strain_source"):
        rw.RewardConfig(strain_source="gauge")
    from flexjax.rl import train
    from flexjax.rl.envs.reach import ReachConfig

    assert train.TrainJobConfig().arm == ReachConfig().arm
    assert train.TrainJobConfig().strain_source == rw.default_config().strain_source


def test_default_strain_channel_is_on_the_scale_of_eps_st():
    """eps_st (-2.98e-6, docs/train.md) is the steady strain after a 20 deg move, measured with the
    paper's force-sensor formula: the reward's default channel must give strains of that size
    there. The root-moment channel carries the gravity moment of the tilted arm, 20x more,
    which would make R14's strain term punish every tilted target."""
    from flexjax.plants.mjx_arm import ArmPlant

    spec, params = sasaki_two_link(segments=1)
    plant = ArmPlant(spec, params, action_mode="target", dynamics="chain")
    cfg = rw.default_config()

    @jax.jit
    def held(command):
        def body(s, _):
            s = plant.step(params, s, command)
            y = plant.observe(params, s)
            return s, (rw.strain_channel(cfg, y), rw.strain_channel(rw.RewardConfig(strain_source="torque"), y))
        return jax.lax.scan(body, plant.init(params), None, length=1500)[1]

    for command in ([0.0, math.radians(20), 0.0], [0.0, math.radians(-20), math.radians(-20)]):
        paper, torque = (float(np.mean(np.asarray(x)[-250:])) for x in held(jnp.asarray(command)))
        assert 0.4 < abs(paper) / abs(rw.EPS_ST) < 2.5, (command, paper)
        assert abs(torque) > 10 * abs(rw.EPS_ST), (command, torque)


# ---------------------------------------------------------------- randomisation (no MJX)


def _bounds(cfg, params, name):
    field, mode = rnd.FACTORS[name]
    nominal = np.asarray(getattr(params, field))
    lo, hi = getattr(cfg, name)
    return (lo, hi) if mode == "absolute" else (lo * nominal, hi * nominal)


def test_randomize_pure_in_range_and_vmaps():
    _, params = sasaki_two_link(segments=1)
    cfg = rnd.default_config()
    key = jax.random.PRNGKey(3)
    a, b = rnd.randomize(params, key, cfg), rnd.randomize(params, key, cfg)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)
    batch = jax.jit(jax.vmap(rnd.randomize, in_axes=(None, 0, None)), static_argnums=2)(
        params, jax.random.split(key, 256), cfg)
    assert batch.tip_mass.shape == (256,) and batch.torque_limit.shape == (256, 3)
    for name, (field, _) in rnd.FACTORS.items():
        lo, hi = _bounds(cfg, params, name)
        v = np.asarray(getattr(batch, field))
        assert np.all(v >= lo - 1e-12) and np.all(v <= hi + 1e-12), name
        # the draws fill the range (uniform, 256 samples): not stuck at one value
        assert np.all(v.max(0) - v.min(0) > 0.8 * (np.asarray(hi) - np.asarray(lo))), name
    # per-joint draws are independent
    assert not np.allclose(batch.joint_damping[:, 0], batch.joint_damping[:, 1])
    # untouched fields stay nominal
    np.testing.assert_array_equal(batch.youngs_modulus, np.broadcast_to(params.youngs_modulus, (256, 2)))
    # a fixed range (lo == hi) pins the factor
    fixed = rnd.randomize(params, key, rnd.RandomizationConfig(tip_mass=(0.15, 0.15)))
    assert float(fixed.tip_mass) == 0.15
    with pytest.raises(ValueError, match="torque_limit_scale"):
        rnd.RandomizationConfig(torque_limit_scale=(0.0, 1.0))
    with pytest.raises(ValueError, match="tip_mass"):
        rnd.RandomizationConfig(tip_mass=(0.3, 0.2))


def test_held_out_set_lies_outside_training_ranges():
    _, params = sasaki_two_link(segments=1)
    cfg = rnd.default_config()
    held = rnd.held_out_set(params, cfg, n=200, seed=1)
    again = rnd.held_out_set(params, cfg, n=200, seed=1)
    np.testing.assert_array_equal(held.tip_mass, again.tip_mass)
    bands = rnd.held_out_bands(cfg)
    # tip mass 0.1..0.2 kg, margin 0.5: bands [0.05, 0.1] and [0.2, 0.25] (by hand)
    np.testing.assert_allclose(bands["tip_mass"], ((0.05, 0.1), (0.2, 0.25)), rtol=1e-12)
    assert held.tip_mass.shape == (200,) and held.link_length.shape == (200, 2)
    for name, (field, mode) in rnd.FACTORS.items():
        (l0, l1), (h0, h1) = bands[name]
        nominal = 1.0 if mode == "absolute" else np.asarray(getattr(params, field))
        v = np.asarray(getattr(held, field)) / nominal
        lo, hi = getattr(cfg, name)
        tol = 1e-9
        # never strictly inside the training range ...
        assert not np.any((v > lo + tol) & (v < hi - tol)), name
        # ... always inside one of the documented bands, and both bands are used
        low = (v >= l0 - tol) & (v <= l1 + tol)
        high = (v >= h0 - tol) & (v <= h1 + tol)
        assert np.all(low | high), name
        assert np.mean(low) > 0.3 and np.mean(high) > 0.3, name
    np.testing.assert_allclose(rnd.held_out_noise(cfg), 2.0 * rnd.noise_std(cfg), rtol=1e-14)


# ---------------------------------------------------------------- env (MJX, segments=1)


@pytest.fixture(scope="module")
def env():
    return ReachEnv(ReachConfig(arm=ArmConfig(segments=1), episode_length=EPISODE, randomize=True))


def _numpy_fk(q, l1=0.44, l2=0.44):
    """Closed-form tip of the rigid arm: yaw q0 about z, pitches q1, q2 about x."""
    r = -(l1 * np.sin(q[1]) + l2 * np.sin(q[1] + q[2]))  # y in the pitch plane
    z = l1 * np.cos(q[1]) + l2 * np.cos(q[1] + q[2])
    return np.array([-r * np.sin(q[0]), r * np.cos(q[0]), z])


def test_targets_are_reachable(env):
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    angles, targets = jax.vmap(env.sample_target)(keys)
    angles, targets = np.asarray(angles), np.asarray(targets)
    c = env.config
    assert np.all(angles >= np.array(c.target_low)) and np.all(angles <= np.array(c.target_high))
    assert np.all(np.linalg.norm(targets, axis=1) <= 0.88 + 1e-12)
    # closed form agrees
    for q, g in zip(angles[:8], targets[:8]):
        np.testing.assert_allclose(g, _numpy_fk(q), atol=1e-14)
    # C MuJoCo: the arm placed at those joint angles (undeformed) has its tip site at g
    m = env.plant.mj_model
    d = mujoco.MjData(m)
    motor = np.array(env.plant.layout.motor_qpos())
    errs = []
    for q, g in zip(angles[:8], targets[:8]):
        d.qpos[:] = 0
        d.qpos[motor] = q
        mujoco.mj_forward(m, d)
        errs.append(np.linalg.norm(d.site("tip").xpos - g))
    assert max(errs) < 1e-10, errs
    # the box is not degenerate: targets spread over the workspace
    assert np.ptp(targets[:, 0]) > 0.5 and np.ptp(targets[:, 2]) > 0.2


def test_reset_step_jit_vmap_rollout(env):
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    s = reset(jax.random.split(jax.random.PRNGKey(1), B))
    n_obs = env.observation_size
    assert n_obs == 22 and env.action_size == 3
    assert s.obs.shape == (B, n_obs) and s.obs.dtype == jnp.float64
    assert s.reward.shape == (B,) and s.done.shape == (B,) and s.reward.dtype == jnp.float64
    assert set(s.metrics) == {"tip_error", "strain_abs", "strain_dev", "r_pos", "r_strain"}
    # each env's strain target: its own arm's static strain at rest on its own target
    ps = s.pipeline_state
    want = jax.jit(jax.vmap(env.static_strain))(s.info["params"], ps.target_angles, ps.target)
    np.testing.assert_allclose(ps.strain_target, want, rtol=1e-9, atol=1e-15)
    assert ps.strain_target[0] != ps.strain_target[1]
    # randomised arms: each env has its own tip mass, inside the training range
    tm = np.asarray(s.info["params"].tip_mass)
    assert tm.shape == (B,) and tm[0] != tm[1] and np.all((tm >= 0.1) & (tm <= 0.2))
    # reset obs: vertical arm at rest, tip at (0, 0, 0.88), target and offset in place
    np.testing.assert_allclose(s.obs[:, 10:13], np.tile([0, 0, 0.88], (B, 1)), atol=1e-6)
    np.testing.assert_allclose(s.obs[:, 16:19], s.pipeline_state.target - s.obs[:, 10:13], atol=1e-12)
    np.testing.assert_allclose(s.metrics["tip_error"], np.linalg.norm(s.obs[:, 16:19], axis=1), rtol=1e-9)

    rng = np.random.default_rng(0)
    rewards, dones, truncs = [], [], []
    for i in range(EPISODE):
        # uniformly random actions in [-1, 1]
        a = rng.uniform(-1, 1, size=(B, 3))
        s = step(s, jnp.asarray(a))
        rewards.append(np.asarray(s.reward))
        dones.append(np.asarray(s.done))
        truncs.append(np.asarray(s.info["truncation"]))
        assert np.all(np.isfinite(np.asarray(s.obs))), i
    rewards, dones, truncs = map(np.array, (rewards, dones, truncs))
    assert np.all(np.isfinite(rewards)) and np.all((rewards > 0) & (rewards <= 1))
    # done only at the time limit, as truncation
    assert np.all(dones[:-1] == 0) and np.all(dones[-1] == 1) and np.all(truncs[-1] == 1)
    assert np.all(np.asarray(s.pipeline_state.t) == EPISODE)
    # reward is R14 of the logged terms, r_pos is 1/(1+tip_error)
    np.testing.assert_allclose(s.reward, s.metrics["r_pos"] * s.metrics["r_strain"], rtol=1e-12)
    np.testing.assert_allclose(s.metrics["r_pos"], 1 / (1 + s.metrics["tip_error"]), rtol=1e-12)
    # the arm moved (random servo targets), and the command stays within its limit
    assert np.all(np.abs(np.asarray(s.pipeline_state.command)) <= env.config.command_limit)
    assert np.max(np.abs(np.asarray(s.obs[:, 0:3]))) > 1e-3

    # increments: one step of a = [1, -1, 0.5] moves the command by max_increment * a exactly
    cmd0 = np.asarray(s.pipeline_state.command)
    s1 = step(s, jnp.tile(jnp.array([1.0, -1.0, 0.5]), (B, 1)))
    np.testing.assert_allclose(np.asarray(s1.pipeline_state.command) - cmd0,
                               np.tile([0.005, -0.005, 0.0025], (B, 1)), atol=1e-15)

    # a non-finite state terminates with zero reward and a clean observation
    bad_data = s.pipeline_state.arm.data.replace(qvel=s.pipeline_state.arm.data.qvel.at[0].set(jnp.nan))
    bad = s.replace(pipeline_state=s.pipeline_state.replace(arm=s.pipeline_state.arm.replace(data=bad_data)))
    nb = step(bad, jnp.zeros((B, 3)))
    assert float(nb.done[0]) == 1.0 and float(nb.reward[0]) == 0.0 and float(nb.info["truncation"][0]) == 0.0
    assert np.all(np.asarray(nb.obs[0]) == 0) and np.all(np.isfinite(np.asarray(nb.obs)))
    assert float(nb.reward[1]) > 0  # the other env is unaffected


def test_reach_config_checks():
    with pytest.raises(ValueError, match="action_mode"):
        ReachConfig(action_mode="velocity")
    with pytest.raises(ValueError, match="target_low"):
        ReachConfig(target_low=(0.5, 0.0, 0.0), target_high=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="max_increment"):
        ReachConfig(max_increment=0.0)
    with pytest.raises(ValueError, match="beta"):
        ReachConfig(reward=rw.RewardConfig(beta=1e6))
    assert (ReachConfig().arm.segments, ReachConfig().arm.spring_layout) == (4, "fitted")
    assert ReachConfig().episode_length == 500
    assert math.isclose(ReachConfig().target_high[1], math.radians(45))


def test_brax_training_wrappers_accept_env(env):
    # abstract evaluation only (traces, never compiles): the wrapped step maps a state to one of the same structure
    from brax.envs.wrappers import training

    wrapped = training.wrap(env, episode_length=EPISODE)
    s = jax.eval_shape(wrapped.reset, jax.random.split(jax.random.PRNGKey(0), B))
    s2 = jax.eval_shape(wrapped.step, s, jax.ShapeDtypeStruct((B, 3), jnp.float64))
    assert jax.tree_util.tree_structure(s2) == jax.tree_util.tree_structure(s)
    for a, b in zip(jax.tree_util.tree_leaves(s), jax.tree_util.tree_leaves(s2)):
        assert a.shape == b.shape and a.dtype == b.dtype
    assert s2.obs.shape == (B, env.observation_size) and "first_pipeline_state" in s2.info
