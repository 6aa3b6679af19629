"""Feed-forward: each model inverse reproduces its planned path when applied open-loop."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from flexjax.control import feedforward as ff
from flexjax.model import params as P
from flexjax.control.servo import ServoConfig, pid_servo, servo_params
from flexjax.plants import flexjoint as fj
from flexjax.plants import rayleigh as ray
from flexjax.control.references import min_jerk_derivs
from flexjax.plants.rollout import rollout
from flexjax._util.xla_flags import FUSION_ON

DT = 0.002


def test_interval_mean_is_exact_for_cubics_and_partition_matches_formula():
    # mean of t^3 over [k dt, (k+1) dt] = ((k+1)^4 - k^4) dt^3 / 4
    T = 5
    got = ff.interval_mean(lambda t: t**3, DT, T)
    k = np.arange(T)
    np.testing.assert_allclose(np.asarray(got), ((k + 1) ** 4 - k**4) * DT**3 / 4, rtol=1e-12)
    M = np.array([[2.0, 0.5], [0.5, 1.0]])
    D = np.diag([0.3, 0.1])
    C = np.array([[0.2, 0.7], [0.0, 0.0]])
    tau = ff.partition_torque(M, D, 1, np.array([1.5]), np.array([4.0]), C=C, qd_f=np.array([2.0]),
                              qdd_f=np.array([3.0]))
    np.testing.assert_allclose(np.asarray(tau), [2.0 * 4.0 + 0.5 * 3.0 + 0.2 * 1.5 + 0.7 * 2.0 + 0.3 * 1.5])
    # unknown flexible terms are dropped
    np.testing.assert_allclose(np.asarray(ff.partition_torque(M, D, 1, np.array([1.5]), np.array([4.0]))),
                               [2.0 * 4.0 + 0.3 * 1.5])


def _flexjoint_plan(t):
    return min_jerk_derivs(t, 0.0, np.deg2rad(30.0), 0.02, 0.4)


def test_flexjoint_voltage_feedforward_rigid_limit_open_loop():
    """Very stiff link (K_stiff x 1e4): the rigid partition is then the whole model,
    so the voltage alone drives the hub along the plan."""
    plant = fj.FlexJointPlant()
    prm = fj.FlexJointParams(K_stiff=7883.0, B_link=0.5)
    T = 300
    V = ff.flexjoint_feedforward(prm, _flexjoint_plan, DT, T)
    _, ys = rollout(plant, prm, plant.init(prm, None), V[:, None])
    ref = np.asarray(_flexjoint_plan(jnp.arange(T) * DT)[0])
    err = np.abs(np.asarray(ys["theta"]) - ref).max()
    assert err < 2e-4, err  # of a 0.52 rad move
    # the torque -> voltage conversion inverts the plant's own motor model
    y = plant.observe(prm, plant.init(prm, None, x0=jnp.array([0.0, 0.0, 3.0, 0.0])), jnp.array([7.0]))
    np.testing.assert_allclose(float(ff.flexjoint_voltage(prm, y["torque"], 3.0)), 7.0, rtol=1e-12)


def test_flexjoint_feedforward_reduces_tracking_error():
    # kc = 1 (compliant gearbox), a 1 s move; the rigid partition cannot cancel the
    # link's reaction on the hub, so the gain is a reduction, not exact tracking
    plant = fj.FlexJointPlant()
    prm = fj.FlexJointParams(kc=1.0)
    T = 750
    t = jnp.arange(T) * DT
    plan = lambda tt: min_jerk_derivs(tt, 0.0, np.deg2rad(30.0), 0.02, 1.0)  # noqa: E731
    ref = plan(t)[0]
    V = ff.flexjoint_feedforward(prm, plan, DT, T)
    servo = pid_servo(ServoConfig(dt=DT, n_joints=1, antiwindup="none", q_key="theta", qd_key="theta_dot"))
    sp = servo_params(19.1, 2.0, 1.0)

    def run(ctrl):
        def body(c, r):
            ps, cs = c
            y = plant.observe(prm, ps)
            u, cs = ctrl.apply(sp, cs, y, r)
            return (plant.step(prm, ps, u), cs), y["theta"]

        return np.asarray(jax.lax.scan(body, (plant.init(prm, None), ctrl.init(sp)), ref[:, None])[1])

    e_fb = np.sqrt(np.mean((run(servo) - np.asarray(ref)) ** 2))
    e_2dof = np.sqrt(np.mean((run(ff.with_feedforward(servo, V)) - np.asarray(ref)) ** 2))
    assert e_2dof < 0.8 * e_fb, (e_2dof, e_fb)  # measured: 0.061 vs 0.089 rad


def test_with_feedforward_adds_indexed_sequence_and_holds_last():
    from flexjax.control.base import Controller

    zero = Controller(lambda p: jnp.zeros(()), lambda p, s, y, r: (jnp.zeros(2), s))
    seq = jnp.arange(6.0).reshape(3, 2)
    c = ff.with_feedforward(zero, seq)
    s = c.init(None)
    outs = []
    for _ in range(5):
        u, s = c.apply(None, s, None, None)
        outs.append(np.asarray(u))
    np.testing.assert_allclose(np.array(outs), [[0, 1], [2, 3], [4, 5], [4, 5], [4, 5]])
    with pytest.raises(ValueError, match="tau_ff_seq"):
        ff.with_feedforward(zero, jnp.zeros((2, 2, 2)))


@pytest.mark.parametrize("n_links", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_rayleigh_exact_inverse_reproduces_plan(n_links):
    prm = ray.default_params(n_links).replace(c_struct=jnp.full(n_links, 1e-3))
    plant = ray.RayleighChordPlant.for_params(prm)
    goal = jnp.deg2rad(jnp.array([20.0, 30.0][:n_links]))
    plan = lambda t: min_jerk_derivs(t, jnp.zeros(n_links), goal, 0.0, 0.3)  # noqa: E731
    T = 200
    res = {}
    for flex in ("exact", "rigid"):
        tau, q_plan = ff.rayleigh_feedforward(prm, plan, DT, T, plant.substeps, flex=flex)
        _, ys = jax.jit(lambda a: rollout(plant, prm, plant.init(prm, None), a), compiler_options=FUSION_ON)(tau)
        ref = np.stack([np.asarray(plan(x)[0]) for x in np.arange(T) * DT])
        res[flex] = (np.abs(np.asarray(ys["joint_angle"]) - ref).max(),
                     np.abs(np.asarray(ys["q"]) - np.asarray(q_plan[:-1])).max())
    # exact inverse: the only error left is the zero-order hold of a continuous torque
    # (O(dt^2); measured 1.5e-5 / 1.1e-5 rad for 1 / 2 links on a 20-30 deg move)
    assert res["exact"][0] < 3e-5, res
    assert res["exact"][1] < 1e-4, res
    # the rigid partition ignores the link's inertia coupling: 1.3e-2 rad (2 links), 4 rad (1 link)
    assert res["rigid"][0] > 100 * res["exact"][0], res


def test_rayleigh_torque_satisfies_forward_dynamics():
    """tau from the inverse, fed to rayleigh.accelerations at the planned state, gives the
    planned joint acceleration (independent of the inverse's own algebra)."""
    prm = ray.default_params(2)
    S, Pm, R = ff.rayleigh_coordinates(2)
    np.testing.assert_allclose(S @ Pm, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(S @ R, 0.0, atol=1e-12)
    q = jnp.array([0.3, 0.01, -0.02, 0.5, -0.01, 0.03])
    qd = jnp.array([1.0, 0.1, -0.2, -0.5, 0.2, 0.1])
    qdd_j = jnp.array([3.0, -2.0])
    Pj, Rj = jnp.asarray(Pm), jnp.asarray(R)

    @functools.partial(jax.jit, compiler_options=FUSION_ON)
    def check(q, qd, qdd_j):
        M, b = ff._rayleigh_terms(prm, q, qd)
        fdd = jnp.linalg.solve(Rj.T @ M @ Rj, Rj.T @ (b - M @ (Pj @ qdd_j)))
        tau = Pj.T @ (M @ (Pj @ qdd_j + Rj @ fdd) - b)
        return fdd, ray.accelerations(prm, q, qd, tau)

    fdd, qdd = check(q, qd, qdd_j)
    np.testing.assert_allclose(np.asarray(S @ qdd), np.asarray(qdd_j), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(qdd), np.asarray(Pj @ qdd_j + Rj @ fdd), rtol=1e-8, atol=1e-8)


def _stiff_arm(fac=50.0, physics_dt=None):
    from flexjax.plants.mjx_arm import ArmPlant

    # the uniform layout (a centred spring): the tolerances below were set on it
    spec, prm = P.sasaki_two_link(segments=1, drive_compliance=False, spring_layout="uniform")
    spec = spec.replace(physics_dt=physics_dt)
    prm = prm.replace(youngs_modulus=prm.youngs_modulus * fac)
    return ArmPlant(spec, prm, action_mode="torque"), prm


GOAL = np.deg2rad([10.0, 20.0, 20.0])  # joint 1's 10 deg keeps its torque under the 196 N m limit


def _arm_plan(t):
    return min_jerk_derivs(t, np.zeros(3), GOAL, 0.02, 0.25)


def _c_open_loop(plant, prm, tau):
    m = plant.mj_model
    d = mujoco.MjData(m)
    mq = list(plant.layout.motor_qpos())
    qs = []
    for k in range(tau.shape[0]):
        qs.append(d.qpos[mq].copy())
        d.ctrl[:] = np.clip(tau[k], -prm.torque_limit, prm.torque_limit)
        for _ in range(plant.substeps):
            mujoco.mj_step(m, d)
    return np.array(qs)


def test_arm_inverse_dynamics_rigid_limit_c_mujoco():
    """E x 50, no drive compliance, 1 segment: feed-forward alone tracks a 20 deg
    min-jerk move over 0.3 s to < 1e-3 rad; the residual is MuJoCo's first-order
    Euler step (it shrinks with the physics step) and, at real E, link flexibility."""
    T = 150
    ref = np.asarray(_arm_plan(jnp.arange(T) * DT)[0])
    errs = {}
    for name, fac, pdt in (("stiff", 50.0, None), ("stiff_fine", 50.0, 0.0002), ("real_E", 1.0, None)):
        plant, prm = _stiff_arm(fac, pdt)
        tau = ff.arm_feedforward(plant, prm, _arm_plan, T)
        assert np.all(np.abs(tau) < prm.torque_limit)
        errs[name] = np.abs(_c_open_loop(plant, prm, tau) - ref).max()
    assert errs["stiff"] < 1e-3, errs
    assert errs["stiff_fine"] < 0.5 * errs["stiff"], errs
    assert errs["real_E"] > 5 * errs["stiff"], errs


def test_arm_inverse_matches_gravity_and_inertia_at_rest():
    """Static posture: the torque is the gravity load; accelerating from rest adds M qdd."""
    plant, prm = _stiff_arm()
    q = np.array([[0.0, 0.3, -0.2]])
    z = np.zeros((1, 3))
    tau_g = ff.arm_inverse_torques_c(plant, prm, q, z, z)
    m = plant.mj_model
    d = mujoco.MjData(m)
    d.qpos[list(plant.layout.motor_qpos())] = q[0]
    mujoco.mj_forward(m, d)
    md = list(plant.layout.motor_dofs())
    np.testing.assert_allclose(tau_g[0], d.qfrc_bias[md], rtol=1e-10, atol=1e-12)
    qdd = np.array([[1.0, -2.0, 0.5]])
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    tau_a = ff.arm_inverse_torques_c(plant, prm, q, z, qdd)
    np.testing.assert_allclose(tau_a[0] - tau_g[0], full[np.ix_(md, md)] @ qdd[0], rtol=1e-10, atol=1e-10)


@pytest.mark.slow
def test_arm_feedforward_mjx_open_loop_and_mjx_inverse():
    """The same acceptance test on the MJX plant itself, with mjx.inverse against mj_inverse."""
    plant, prm = _stiff_arm()
    T = 150
    tau_c = ff.arm_feedforward(plant, prm, _arm_plan, T)
    tau_j = np.asarray(jax.jit(lambda p: ff.arm_feedforward(plant, p, _arm_plan, T, backend="mjx"))(prm))
    np.testing.assert_allclose(tau_j, tau_c, rtol=1e-8, atol=1e-8)
    _, ys = jax.jit(lambda a: rollout(plant, prm, plant.init(prm), a))(jnp.asarray(tau_c))
    ref = np.asarray(_arm_plan(jnp.arange(T) * DT)[0])
    assert np.abs(np.asarray(ys["q"]) - ref).max() < 1e-3
