"""Fused control step (flexjax.plants.fused_dynamics): the Pallas kernel in interpret mode and the
scalar program under XLA, against the chain step (float32, per-env params), C MuJoCo (float64) and
central differences (tangents). Small arms and short horizons: the kernel compiles slowly on a CPU."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from flexjax.model import params as P
from flexjax._util.mjx_import import import_mjx
from flexjax.plants import chain_dynamics, fused_dynamics
from flexjax.plants.mjx_arm import ArmPlant, resolve_dynamics
from mujoco_reference import servo_run_against_c_mujoco
from test_chain_dynamics import GENERAL_CHAIN


def _f32(tree):
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), tree)


def _trajectory(plant, params, states, targets):
    """qpos [T, B, nq] and the final states of a vmapped scan of control steps."""
    def one(p, s, a):
        return jax.lax.scan(lambda s, a: (plant.step(p, s, a), s.data.qpos), s, a)
    final, qs = jax.jit(jax.vmap(one))(params, states, targets)
    return np.asarray(jnp.swapaxes(qs, 0, 1)), final


@pytest.mark.parametrize("backend, program", [("interpret", "unrolled"), ("xla", "unrolled"),
                                              ("interpret", "looped")])
def test_fused_equals_the_chain_step_in_float32_with_per_env_params(backend, program):
    # 500 control steps (2500 substeps) of three envs with their own tip mass, stiffness and gains
    spec, prm = P.sasaki_two_link(segments=1)
    with jax.enable_x64(False):
        prm32 = _f32(prm)
        chain = ArmPlant(spec, prm32, action_mode="target", dynamics="chain")
        fused = ArmPlant(spec, prm32, action_mode="target", dynamics="fused", fused_backend=backend,
                         fused_program=program)
        assert fused.dynamics == "fused" and fused._fused.substeps == chain.substeps
        assert fused._fused.program == program
        B, T = 3, 500
        scale = jnp.array([0.6, 1.0, 1.4], jnp.float32)
        params = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape), prm32)
        params = params.replace(tip_mass=params.tip_mass * scale,
                                youngs_modulus=params.youngs_modulus * scale[:, None],
                                servo_kp=params.servo_kp * scale[::-1, None])
        s0 = jax.vmap(lambda p: chain.init(p))(params)
        t = np.arange(T)[:, None] * chain.control_dt
        targets = np.deg2rad([20.0, 30.0, 10.0]) * np.sin(2 * np.pi * np.array([3.0, 2.0, 5.0]) * t)
        targets = jnp.asarray(np.stack([targets * k for k in (1.0, -0.7, 1.3)]), jnp.float32)
        q_chain, f_chain = _trajectory(chain, params, s0, targets)
        q_fused, f_fused = _trajectory(fused, params, s0, targets)
    assert q_fused.dtype == np.float32
    scale_q = np.abs(q_chain).max(axis=(0, 2))  # per env
    assert scale_q.min() > 0.05 and np.ptp(q_chain[-1, :, 0]) > 1e-3  # the envs move, and differently
    rel = np.abs(q_fused - q_chain).max(axis=(0, 2)) / scale_q
    assert rel.max() < 1e-5, rel
    for a, b in ((f_fused.data.qvel, f_chain.data.qvel), (f_fused.data.ctrl, f_chain.data.ctrl),
                 (f_fused.servo_integral, f_chain.servo_integral)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.abs(a - b).max() <= 1e-5 * np.abs(b).max()
    np.testing.assert_allclose(np.asarray(f_fused.data.time), np.asarray(f_chain.data.time), rtol=1e-6)


def test_fused_plant_servo_loop_matches_c_mujoco_over_2000_physics_steps():
    # as test_chain_dynamics' servo-loop test, with the kernel (interpret mode) in float64
    spec, prm = P.sasaki_two_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="fused", fused_backend="interpret",
                     fused_program="unrolled")
    final = servo_run_against_c_mujoco(plant, prm)
    assert final.data.qpos.dtype == jnp.float64


def test_general_frames_in_torque_mode_equal_c_mujoco():
    # the general chain of test_chain_dynamics (rotated bodies and inertias, oblique axes, joint
    # anchors off the body origin, a welded body): the kernel's constants take every frame path
    m = mujoco.MjModel.from_xml_string(GENERAL_CHAIN)
    chain = chain_dynamics.chain_structure(m)
    fs = fused_dynamics.fused_structure(m, chain, substeps=3, action_mode="torque", motor_qpos=(0,), motor_dofs=(0,),
                                        program="unrolled")
    model = import_mjx().put_model(m)
    one = jnp.ones(1)
    p = fused_dynamics.pack_params(fs, model, one, one, one, 10 * one)
    rng = np.random.default_rng(1)
    q0, v0, u0 = rng.uniform(-1, 1, m.nq), rng.uniform(-3, 3, m.nv), np.array([0.7])
    s = fused_dynamics.pack_state(jnp.asarray(q0), jnp.asarray(v0), jnp.zeros(1), jnp.zeros(1), jnp.zeros(()))
    out = jax.jit(lambda p, s, u: fused_dynamics.control_step(fs, p, s, u, backend="interpret"))(p, s, jnp.asarray(u0))
    qpos, qvel, ctrl, integral, t = (np.asarray(x) for x in fused_dynamics.unpack_state(fs, out))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = q0, v0, u0
    for _ in range(3):
        mujoco.mj_step(m, d)
    dv = np.abs(d.qvel - v0).max()
    assert dv > 1e-3
    np.testing.assert_allclose(qvel, d.qvel, rtol=0, atol=1e-11 * max(dv, 1.0))
    np.testing.assert_allclose(qpos, d.qpos, rtol=0, atol=1e-11)
    assert ctrl[0] == pytest.approx(0.7) and integral[0] == 0 and float(t) == pytest.approx(d.time)


def _final_state_fn(plant, prm):
    """(theta, actions) -> the state after the actions, theta: servo kp scale, tip mass, stiffness scale."""
    def final(theta, actions):
        p = prm.replace(servo_kp=prm.servo_kp * theta[0], tip_mass=theta[1],
                        youngs_modulus=prm.youngs_modulus * theta[2])
        s = jax.lax.scan(lambda s, a: (plant.step(p, s, a), None), plant.init(p), actions)[0]
        return jnp.concatenate([s.data.qpos, s.data.qvel, s.servo_integral])
    return final


# the unrolled program's run is the slow set's (its interpret-mode trace is long); the looped
# program is the default one
@pytest.mark.parametrize("program", ["looped", pytest.param("unrolled", marks=pytest.mark.slow)])
def test_tangents_equal_central_differences_and_batch_over_envs_and_directions(program):
    spec, prm = P.sasaki_two_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="fused", fused_backend="interpret",
                     fused_program=program)
    actions = jnp.tile(jnp.array([0.01, -0.015, 0.005]), (4, 1))  # small: the servo does not saturate

    final = _final_state_fn(plant, prm)

    theta = jnp.array([1.0, float(prm.tip_mass), 1.0])
    jac = jax.jit(jax.jacfwd(final, argnums=(0, 1)))  # jacfwd: a vmap over tangent directions
    j_theta, j_actions = jac(theta, actions)
    final = jax.jit(final)
    h = 1e-6
    for i in range(3):
        e = jnp.zeros(3).at[i].set(h)
        fd = (final(theta + e, actions) - final(theta - e, actions)) / (2 * h)
        assert np.abs(fd).max() > 1e-4
        np.testing.assert_allclose(np.asarray(j_theta[:, i]), np.asarray(fd), rtol=1e-5, atol=1e-7 * np.abs(fd).max())
    e = jnp.zeros_like(actions).at[1, 2].set(h)
    fd = (final(theta, actions + e) - final(theta, actions - e)) / (2 * h)
    np.testing.assert_allclose(np.asarray(j_actions[:, 1, 2]), np.asarray(fd), rtol=1e-5, atol=1e-7 * np.abs(fd).max())
    # a vmap over envs with their own params: env 0 as above, env 1 against its central difference
    thetas = jnp.stack([theta, theta * jnp.array([1.2, 0.8, 1.1])])
    tangent = jnp.array([0.0, 1.0, 0.0])
    jv = jax.jit(jax.vmap(lambda th: jax.jvp(lambda x: final(x, actions), (th,), (tangent,))[1]))(thetas)
    np.testing.assert_allclose(np.asarray(jv[0]), np.asarray(j_theta[:, 1]), rtol=1e-10, atol=1e-12)
    fd = (final(thetas[1] + h * tangent, actions) - final(thetas[1] - h * tangent, actions)) / (2 * h)
    np.testing.assert_allclose(np.asarray(jv[1]), np.asarray(fd), rtol=1e-5, atol=1e-7 * np.abs(fd).max())
    # reverse mode cannot transpose the kernel: it says so
    with pytest.raises(Exception):
        jax.grad(lambda th: final(th, actions).sum())(theta)


def test_fused_is_an_explicit_choice_with_a_backend():
    spec, prm = P.sasaki_two_link(segments=1)
    assert resolve_dynamics("fused", spec) == "fused" and resolve_dynamics("auto", spec) == "chain"
    assert ArmPlant(spec, prm, dynamics="fused").cpu_fusion
    with pytest.raises(ValueError, match="fused_backend"):
        ArmPlant(spec, prm, dynamics="fused", fused_backend="cuda")
    assert fused_dynamics.resolve_backend("auto") == ("pallas" if jax.default_backend() == "gpu" else "xla")
    ball_spec, ball_prm = P.sasaki_two_link(segments=1, joint_type="ball")
    with pytest.raises(ValueError, match="jnt_type"):
        ArmPlant(ball_spec, ball_prm, dynamics="fused")


def test_looped_program_in_torque_mode_on_general_frames_equals_c_mujoco():
    # the general chain (rotated bodies and inertias, oblique axes, anchors off the body origin, a body
    # with two hinges and a welded body adding to its parent's link): every column of the looped
    # program's tables is exercised
    m = mujoco.MjModel.from_xml_string(GENERAL_CHAIN)
    chain = chain_dynamics.chain_structure(m)
    fs = fused_dynamics.fused_structure(m, chain, substeps=3, action_mode="torque", motor_qpos=(0,), motor_dofs=(0,),
                                        program="looped")
    floats, ints = fused_dynamics.looped_tables(fs)
    # elements: enter a, j0, enter b, j1, j2, enter c; links: j0 carries a, j2 carries b and then c
    assert ints.shape[0] == (m.nbody - 1) + m.nv and floats[ints.shape[0]:, 0].tolist() == [1.0, 0.0, 1.0]
    assert ints[:, 4].tolist() == [3, 0, 3, 3, 2, 2] and floats[:6, 16].tolist() == [0, 0, 0, 0, 0, 1]
    model = import_mjx().put_model(m)
    one = jnp.ones(1)
    p = fused_dynamics.pack_params(fs, model, one, one, one, 10 * one)
    rng = np.random.default_rng(2)
    q0, v0, u0 = rng.uniform(-1, 1, (2, m.nq)), rng.uniform(-3, 3, (2, m.nv)), np.array([[0.7], [-12.0]])
    s = jax.vmap(lambda q, v: fused_dynamics.pack_state(q, v, jnp.zeros(1), jnp.zeros(1), jnp.zeros(())))(
        jnp.asarray(q0), jnp.asarray(v0))
    step = jax.jit(jax.vmap(lambda s, u: fused_dynamics.control_step(fs, p, s, u, backend="interpret")))
    qpos, qvel, ctrl, integral, t = (np.asarray(x) for x in fused_dynamics.unpack_state(fs, step(s, jnp.asarray(u0))))
    for e in range(2):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:], d.ctrl[:] = q0[e], v0[e], np.clip(u0[e], -10, 10)
        for _ in range(3):
            mujoco.mj_step(m, d)
        dv = np.abs(d.qvel - v0[e]).max()
        assert dv > 1e-3
        np.testing.assert_allclose(qvel[e], d.qvel, rtol=0, atol=1e-11 * max(dv, 1.0))
        np.testing.assert_allclose(qpos[e], d.qpos, rtol=0, atol=1e-11)
        assert ctrl[e, 0] == pytest.approx(np.clip(u0[e, 0], -10, 10)) and integral[e, 0] == 0
        assert float(t[e]) == pytest.approx(d.time)


def test_looped_program_tangents_equal_central_differences_with_per_env_params():
    # forward mode through the looped tangent kernel: two envs with their own params, a tangent in a
    # servo gain, the tip mass, the stiffness and every action, over three control steps
    spec, prm = P.sasaki_two_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="fused", fused_backend="interpret",
                     fused_program="looped")
    actions = jnp.tile(jnp.array([0.01, -0.015, 0.005]), (3, 1))

    final = _final_state_fn(plant, prm)

    theta = jnp.array([1.0, float(prm.tip_mass), 1.0])
    thetas = jnp.stack([theta, theta * jnp.array([1.2, 0.8, 1.1])])
    dtheta, dactions = jnp.array([0.3, 1.0, -0.5]), jnp.linspace(-1.0, 1.0, actions.size).reshape(actions.shape)
    jv = jax.jit(jax.vmap(lambda th: jax.jvp(final, (th, actions), (dtheta, dactions))[1]))(thetas)
    many = jax.jit(jax.vmap(final, in_axes=(0, None)))
    h = 1e-6
    fd = (many(thetas + h * dtheta, actions + h * dactions) - many(thetas - h * dtheta, actions - h * dactions)) / (2 * h)
    assert np.abs(fd).max() > 1e-3 and np.abs(fd[0] - fd[1]).max() > 1e-4
    np.testing.assert_allclose(np.asarray(jv), np.asarray(fd), rtol=1e-5, atol=1e-7 * np.abs(fd).max())


def test_forward_gradients_with_params_shared_by_the_envs_equal_central_differences():
    # the bench's forward-mode gradient (flexjax.fit.autodiff): a vmap over tangent directions of a jvp
    # of a vmap over envs that share one set of params, so the params' tangent is batched over the
    # directions but not over the envs; then envs with their own params (theta plus an offset each)
    # and the same tangent. Three envs with their own actions, two control steps.
    spec, prm = P.sasaki_two_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="fused", fused_backend="interpret",
                     fused_program="looped")
    B, T = 3, 2
    actions = jnp.array([0.01, -0.015, 0.005]) * jnp.array([1.0, -0.7, 1.3])[:, None, None] * jnp.ones((B, T, 1))
    theta = jnp.array([1.0, float(prm.tip_mass), 1.0])
    offsets = theta * jnp.array([[0.0, 0.0, 0.0], [0.2, -0.2, 0.1], [-0.1, 0.1, -0.2]])
    final = _final_state_fn(plant, prm)
    shared = jax.vmap(final, in_axes=(None, 0))  # theta [3] shared, actions [B, T, nu] -> [B, n]
    own = jax.vmap(lambda th, o, a: final(th + o, a), in_axes=(None, 0, 0))  # theta + offsets [B, 3]

    @jax.jit
    def jacobians_and_differences(h):
        jac = [jax.jacfwd(lambda th: f(th, actions))(theta) for f in (shared, lambda th, a: own(th, offsets, a))]
        # central differences of the primal kernel: env b of the 2 B is theta + offsets[b - B] for b >= B
        th = theta + h * jnp.concatenate([jnp.eye(3), -jnp.eye(3)])
        o = jnp.concatenate([jnp.zeros_like(offsets), offsets])
        out = jax.vmap(lambda t: own(t, o, jnp.concatenate([actions, actions])))(th)  # [6, 2 B, n]
        fd = jnp.moveaxis((out[:3] - out[3:]) / (2 * h), 0, -1)  # [2 B, n, 3]
        return jac, (fd[:B], fd[B:])

    jac, fd = jacobians_and_differences(1e-6)
    for j, d in zip(jac, fd):  # [B, n, 3]
        j, d = np.asarray(j), np.asarray(d)
        assert j.shape == d.shape and j.shape[::2] == (B, 3)
        assert np.abs(d).max() > 1e-3 and np.abs(d[0] - d[1]).max() > 1e-4  # the envs differ
        np.testing.assert_allclose(j, d, rtol=1e-5, atol=1e-7 * np.abs(d).max())
