"""The arm at rest (flexjax.plants.static), the strain channels' signs, the reward's pose-dependent strain
target and the evaluation's strain deviation.

References: a long simulated hold of the closed-loop plant (float64) for the static solve; the geometry of
the first segment spring (which face of link 1 opens) for the signs; the published formulas for the reward.
One segment per link throughout (the chain step compiles in seconds on a CPU).
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.model.params import sasaki_two_link
from flexjax.plants import static
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.rl import evaluate as ev
from flexjax.rl.envs import rewards as rw
from flexjax.plants.arm_config import ArmConfig
from flexjax.rl.envs.reach import STATIC_HESSIAN, STATIC_ITERATIONS, ReachConfig, ReachEnv, rigid_forward_kinematics
from flexjax._util.xla_flags import FUSION_ON

SPEC, PARAMS = sasaki_two_link(segments=1)
# leaning toward -y (shoulder pitch > 0) and toward +y: both sides of vertical
POSES = ((0.3, 0.5, 0.4), (-0.2, -0.6, 0.3))
HOLD = 3000  # 6 s: the slowest mode (1.5 Hz) has decayed to ~0.2 % of the step's first swing


@pytest.fixture(scope="module")
def plant():
    return ArmPlant(SPEC, PARAMS, action_mode="target", dynamics="chain")


def _jit(f):
    return jax.jit(f, compiler_options=FUSION_ON)


def test_static_strain_equals_the_settled_strain_of_a_long_hold(plant):
    motor = jnp.array(plant.layout.motor_qpos())

    def hold(m, steps):
        """The plant from straight links at motor angles m, the servo holding m for ``steps``."""
        s = plant.init(PARAMS)
        s = s.replace(data=s.data.replace(qpos=s.data.qpos.at[motor].set(m)))
        s = jax.lax.fori_loop(0, steps, lambda _, s: plant.step(PARAMS, s, m), s)
        return plant.observe(PARAMS, s)

    def case(m):
        target = rigid_forward_kinematics(SPEC, jnp.asarray(PARAMS.link_length), m)
        q_on, _ = static.rest_qpos(plant, PARAMS, m, target)
        ms = jnp.stack([m, q_on[motor]])  # motors at the pose's angles / where the tip rests on the target
        rest = jax.vmap(lambda mm: static.rest_sensors(plant, PARAMS, mm))(ms)
        settled = jax.vmap(lambda mm: hold(mm, HOLD))(ms)
        on_target = static.rest_sensors(plant, PARAMS, m, target)
        # the rest state is a rest state of the closed-loop plant: 100 steps from it move nothing
        s0 = static.rest_state(plant, PARAMS, m)
        s1 = jax.lax.fori_loop(0, 100, lambda _, s: plant.step(PARAMS, s, m), s0)
        drift = jnp.max(jnp.abs(s1.data.qpos - s0.data.qpos))
        return rest, settled, on_target, target, drift

    rest, settled, on_target, target, drift = _jit(jax.vmap(case))(jnp.array(POSES))
    for key, index in (("strain_paper", (0,)), ("strain", (0, 0))):  # link 1 (in the pitch plane)
        want, got = (np.asarray(y[key])[(Ellipsis, *index)] for y in (rest, settled))
        np.testing.assert_allclose(got, want, rtol=0.01)
        assert np.all(np.abs(want) > 1e-6), (key, want)
    np.testing.assert_allclose(settled["tip"], rest["tip"], atol=1e-3)
    # the tip-on-target rest: the tip on the target, the same sensors as holding its motor angles
    np.testing.assert_allclose(on_target["tip"], target, atol=1e-9)
    np.testing.assert_allclose(on_target["strain_paper"], rest["strain_paper"][:, 1], rtol=1e-9)
    np.testing.assert_allclose(settled["tip"][:, 1], target, atol=1e-3)
    # the sag is real: motors at the pose's angles leave the tip centimetres off the target
    assert np.all(np.linalg.norm(np.asarray(rest["tip"][:, 0]) - np.asarray(target), axis=-1) > 0.02)
    assert float(np.max(drift)) < 1e-9
    # both sides of vertical: opposite signs
    paper = np.asarray(on_target["strain_paper"])[:, 0]
    assert paper[0] > 0 > paper[1]


def test_newton_converges_to_rounding_within_its_iterations(plant):
    """static.NEWTON_ITERATIONS: from straight links, 4 Newton steps reach the rest state to < 1e-12
    relative in float64 (held motors and tip on a target); the elastic dofs' dV/dq vanishes there."""
    m = jnp.array(POSES[0])
    target = rigid_forward_kinematics(SPEC, jnp.asarray(PARAMS.link_length), m)
    motor = np.asarray(plant.layout.motor_qpos())
    free = np.setdiff1d(np.arange(plant.layout.nv), motor)
    model = plant.model(PARAMS)
    grad = _jit(jax.grad(lambda q: static.potential_energy(model, static._structure(plant), q)))

    def solve(n):
        return (static.rest_qpos(plant, PARAMS, m, iterations=n)[0],
                static.rest_qpos(plant, PARAMS, m, target, iterations=n)[0])

    q4, q8, eps = _jit(lambda: (solve(4), solve(8), [
        static.rest_sensors(plant, PARAMS, m, target, iterations=n, hessian=h)["strain_paper"][0]
        for n, h in ((STATIC_ITERATIONS, STATIC_HESSIAN), (STATIC_ITERATIONS // 2, STATIC_HESSIAN), (8, "exact"))]))()
    # the reach env's reset solves on the spring stiffness alone: its strain target to < 1e-6
    # relative with its steps, not with half of them
    assert abs(float(eps[0]) - float(eps[2])) < 1e-6 * abs(float(eps[2])), eps
    assert abs(float(eps[1]) - float(eps[2])) > 1e-6 * abs(float(eps[2])), eps
    with pytest.raises(ValueError, match="hessian: must be one of"):
        static.rest_qpos(plant, PARAMS, m, hessian="diagonal")
    for a, b in zip(q4, q8):
        assert np.max(np.abs(np.asarray(a) - np.asarray(b))) <= 1e-12 * np.max(np.abs(np.asarray(b)))
        g = np.asarray(grad(b))[free]
        k = np.asarray(model.jnt_stiffness)[free]
        assert np.max(np.abs(g)) < 1e-12 * np.max(k * np.abs(np.asarray(b)[free])), g
    assert static.NEWTON_ITERATIONS >= 4


def test_gradient_and_tip_jacobian_without_autodiff_equal_autodiffs(plant):
    """static.gradient_and_site_jacobian (the spring-stiffness steps' one kinematics pass) against
    jax.grad of the potential energy and jax.jacfwd of the tip, at a bent random posture."""
    model = plant.model(PARAMS)
    structure = static._structure(plant)
    tip, motor = plant._site_ids["tip"], list(plant.layout.motor_qpos())
    q = 0.3 * jax.random.normal(jax.random.PRNGKey(3), (plant.layout.nv,))

    def both(q):
        ours = static.gradient_and_site_jacobian(model, structure, q, tip, motor)
        ref = (jax.grad(lambda x: static.potential_energy(model, structure, x))(q),
               static._site_position(model, structure, q, tip),
               jax.jacfwd(lambda x: static._site_position(model, structure, x, tip))(q)[:, motor])
        return ours, ref

    ours, ref = _jit(both)(q)
    for a, b in zip(ours, ref):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(b))))
    assert float(np.max(np.abs(ref[0]))) > 1e-2  # gravity and the springs load this posture


def test_strain_signs_follow_the_face_in_tension(plant):
    """``strain_paper`` > 0: link 1's +y face in tension; ``strain[:, 0]`` > 0: its -y face;
    ``strain[:, 1]`` > 0: its +x face. A face is in tension when the first segment spring opens
    on that side: a spring angle phi about x moves the distal face at y = +d/2 by (d/2) sin(phi)
    along the link, one psi about y the face at x = +d/2 by -(d/2) sin(psi)."""
    names = [j.name for j in plant.layout.joints]
    sx, sy = (plant.layout.qpos_index(names.index(f"link0_s1_{a}")) for a in "xy")
    sideways = PARAMS.replace(gravity=jnp.array([-9.81, 0.0, 0.0]))  # the upright arm loaded toward -x

    def case(params, m):
        q, _ = static.rest_qpos(plant, params, m)
        return static.rest_sensors(plant, params, m), q

    cases = [(PARAMS, (0.0, 0.4, 0.0)), (PARAMS, (0.0, -0.4, 0.0)), (sideways, (0.0, 0.0, 0.0))]
    run = _jit(case)
    half = 0.5 * float(PARAMS.section_size[0, 0])
    for params, m in cases:
        y, q = run(params, jnp.array(m))
        q = np.asarray(q)
        opens_py = half * math.sin(q[sx])  # + : the +y face stretched
        opens_px = -half * math.sin(q[sy])  # + : the +x face stretched
        paper, (s0, s1) = float(y["strain_paper"][0]), np.asarray(y["strain"][0])
        tilted = params is PARAMS
        bend, other = (opens_py, opens_px) if tilted else (opens_px, opens_py)
        assert abs(bend) > 1e-7 and abs(other) < 1e-12 * abs(bend) + 1e-18, (m, opens_py, opens_px)
        if tilted:
            assert np.sign(paper) == np.sign(opens_py) and np.sign(s0) == -np.sign(opens_py), (m, paper, s0)
            assert abs(s1) < 1e-9 * abs(s0)
        else:
            assert np.sign(s1) == np.sign(opens_px) and abs(s0) < 1e-9 * abs(s1), (s0, s1)
        # a lean toward -y (pitch > 0) bends link 1 further that way: +y face in tension, strain_paper > 0
        if m[1] > 0:
            assert opens_py > 0 and paper > 0 and float(y["tip"][1]) < 0


@pytest.fixture(scope="module")
def env():
    return ReachEnv(ReachConfig(arm=ArmConfig(segments=1, dynamics="chain"), episode_length=20,
                                action_mode="target_position"))


def test_reward_is_maximal_for_the_arm_at_rest_on_its_target_on_both_sides(env):
    assert rw.default_config().strain_target == "pose"
    params = env.params
    motor = jnp.array(env.plant.layout.motor_qpos())

    def at_rest(angles, on_target: bool):
        """One step of the env from the arm at rest (tip on the target, or motors at its angles)."""
        target = env.forward_kinematics(params, angles)
        arm = env.rest_state(params, angles, target if on_target else None)
        command = arm.data.qpos[motor]
        state = env.reset(jax.random.PRNGKey(0))
        ps = state.pipeline_state.replace(arm=arm, target=target, target_angles=angles, command=command,
                                          strain_target=env.strain_target(params, angles, target))
        state = state.replace(pipeline_state=ps)
        state = env.step(state, command / env.config.command_limit)
        y = env.plant.observe(params, state.pipeline_state.arm)
        return state.reward, state.metrics, rw.strain_channel(env.config.reward, y)

    angles = jnp.array(POSES)
    # one compile: on the target, and with the motors at the target's angles
    (r_on, m_on, eps_on), (r_sag, m_sag, _) = _jit(lambda a: (jax.vmap(lambda x: at_rest(x, True))(a),
                                                             jax.vmap(lambda x: at_rest(x, False))(a)))(angles)
    # on the target at rest: r_pos = r_strain = 1, so R14 = 1, its upper bound (rewards never exceed 1)
    np.testing.assert_allclose(r_on, 1.0, atol=1e-6)
    np.testing.assert_allclose(m_on["r_strain"], 1.0, atol=1e-9)
    np.testing.assert_allclose(m_on["strain_dev"], 0.0, atol=1e-14)
    assert eps_on[0] > 0 > eps_on[1]  # both sides of vertical
    # at rest elsewhere (the motors at the target's angles, the tip sagging): less
    assert np.all(np.asarray(r_sag) < np.asarray(r_on) - 0.01)
    # the source's constant target scores the settled arm < 1, on the side opposite its sign far less
    const = np.asarray(rw.strain_term(eps_on, 2.5e5, rw.EPS_ST))
    assert np.all(const < 0.9) and const[0] < const[1]
    # 'constant' gives eps_st, 'joints' the static strain with the motors held at the target's angles
    target = env.forward_kinematics(params, angles[0])
    others = {kind: ReachEnv(dataclasses.replace(env.config, reward=rw.RewardConfig(strain_target=kind)))
              for kind in ("constant", "joints")}
    got, held = _jit(lambda: ({kind: e.strain_target(params, angles[0], target) for kind, e in others.items()},
                              static.rest_sensors(env.plant, params, angles[0])["strain_paper"][0]))()
    np.testing.assert_allclose(got["constant"], rw.EPS_ST, rtol=1e-12)
    np.testing.assert_allclose(got["joints"], held, rtol=1e-6)  # the env's solve against the exact one
    with pytest.raises(ValueError, match="strain_target"):
        rw.RewardConfig(strain_target="straight")


def test_summary_strain_deviation_by_hand():
    T, start = 10, 5  # settle_fraction 0.5
    strain = np.zeros((2, T))
    strain[0, start:] = 2e-6 + np.array([1, -1, 1, -1, 3]) * 1e-7
    strain[1, start:] = -1e-6
    traj = {"tip": np.zeros((2, T, 3)), "target": np.zeros((2, 3)), "reward": np.ones((2, T)),
            "done": np.zeros((2, T)), "truncation": np.zeros((2, T)), "strain": strain,
            "strain_pose": np.array([2e-6, -1.5e-6])}
    res = ev.summarize(traj, ev.EvalConfig(), eps_st=rw.EPS_ST)
    per = res["per_episode"]
    np.testing.assert_allclose(per["strain_dev_rms"], [math.sqrt(13 / 5) * 1e-7, 5e-7], rtol=1e-12)
    np.testing.assert_allclose(per["strain_dev_band"], [3e-7, 5e-7], rtol=1e-12)
    np.testing.assert_allclose(res["strain_dev_rms"], np.mean(per["strain_dev_rms"]), rtol=1e-12)
    assert res["strain_dev_band_max"] == pytest.approx(5e-7)
    assert "pose's static: rms" in ev.format_summary("nominal", res)


def test_eval_reports_the_strain_deviation_for_the_policy_and_the_baseline(env):
    from flexjax.rl.agents import networks as nets

    snap = nets.PolicySnapshot(params=nets.init_policy(jax.random.PRNGKey(1), env.observation_size, 3, hidden=(8,)),
                               normaliser=nets.normaliser_init(env.observation_size), action_size=3)
    cfg = ev.EvalConfig(episodes=2, held_out=0)
    res = ev.evaluate_policy(snap, env, cfg)
    keys = jax.random.split(jax.random.split(jax.random.PRNGKey(cfg.seed))[0], cfg.episodes)
    first = _jit(env.reset)(keys[0]).pipeline_state
    for name in ("nominal", "baseline"):
        r, tr = res[name], res["trajectories"][name]
        for k in ("strain_dev_rms", "strain_dev_band", "strain_dev_rms_median", "strain_dev_band_max"):
            assert np.isfinite(r[k]) and r[k] > 0, (name, k)
        # the pose's static strain of each episode's target, the reward's target here ('pose')
        np.testing.assert_allclose(tr["strain_pose"][0], first.strain_target, rtol=1e-9)
        np.testing.assert_allclose(tr["strain_target"], tr["strain_pose"], rtol=1e-12)
        dev = tr["strain"][:, 10:] - tr["strain_pose"][:, None]
        np.testing.assert_allclose(r["per_episode"]["strain_dev_rms"], np.sqrt(np.mean(dev**2, axis=1)), rtol=1e-12)
        assert r["strain_dev_band"] >= r["strain_dev_rms"]
    assert not np.allclose(res["trajectories"]["baseline"]["tip"], res["trajectories"]["nominal"]["tip"])
