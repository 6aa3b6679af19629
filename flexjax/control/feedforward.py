r"""Model-based feed-forward: torques (or voltages) that make a plant follow a plan.

Two-degree-of-freedom control: a planned hub/joint path ``q_d(t)`` (e.g.
:func:`flexjax.control.references.min_jerk_derivs`) is turned into an open-loop input by
inverting a model, and a feedback controller only corrects what the model
missed (:func:`with_feedforward`).

Three inversions, from the cheapest model to the richest:

* **Rigid/flexible partition** (:func:`partition_torque`, the flexible-joint link via
  :func:`flexjoint_feedforward`). Split the coordinates into rigid ``q_r`` (hub)
  and flexible ``q_f`` (deflection); the rigid rows of the equations of motion

      M_rr q_r'' + M_rf q_f'' + C_rr q_r' + C_rf q_f' + D_rr q_r' = tau

  give the torque once the flexible terms are set to zero (they are unknown at
  planning time, as in the source) or supplied. For the flexible-joint link the
  output torque is then converted to motor voltage by inverting the DC-motor
  model ``tau = g (V - K_g k_m theta')``, ``g = eta_g K_g eta_m k_t / R_m``.
* **Rayleigh chord model** (:func:`rayleigh_feedforward`, the Rayleigh chord model, docs/physics.md). The
  joint angles ``q_j = S q`` are prescribed; with complementary flexible
  coordinates ``f = [phi_i, psi_i]`` the configuration is ``q = P q_j + R f``
  (``S P = I``, ``S R = 0``) and, because the joint torques do no work on ``f``
  (``R^T S^T = 0``), Lagrange's equations ``E(q, q', q'') = M q'' - b = S^T tau``
  split into

      R^T E = 0     (internal dynamics: f'' from the planned q_j and f),
      tau = P^T E   (the torque).

  ``flex="exact"`` integrates the internal dynamics from rest (RK4), which is the
  exact inverse: applied open-loop to the same model it reproduces the planned
  joint path up to integration error. ``"rigid"`` sets f = 0 (the partition
  above), ``"quasi_static"`` uses the static deflection under the rigid-motion
  loads (one Newton step on ``R^T E = 0`` with f' = f'' = 0).
* **MJX arm** (:func:`arm_feedforward`, :func:`arm_inverse_torques`): MuJoCo
  inverse dynamics (``mj_inverse`` in C, ``mjx.inverse`` in JAX) with the
  planned motor angles/rates/accelerations and every other coordinate at rest
  (rigid-body assumption); the torques are ``qfrc_inverse`` on the motor dofs.

Sampling. The plants hold each input constant over a control period (zero-order
hold). Sampling a continuous feed-forward at the period start lags it by
``dt / 2`` and, with no feedback, the error of a double integrator grows like
``dt``; using the *interval mean* of the continuous input instead (Gauss-Legendre
quadrature over each period, :func:`interval_mean`) makes the rate exact at the
samples of a rigid body and leaves an ``O(dt^2)`` position error. All functions
here therefore return per-period means.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import validate
from flexjax.control.base import Controller
from flexjax._util.mjx_import import import_mjx
from flexjax.plants import flexjoint as fj
from flexjax.plants import rayleigh as ray
from flexjax._util.xla_flags import FUSION_ON

__all__ = [
    "interval_mean",
    "partition_torque",
    "flexjoint_matrices",
    "flexjoint_feedforward",
    "flexjoint_voltage",
    "modal_feedforward",
    "rayleigh_coordinates",
    "rayleigh_feedforward",
    "arm_inverse_torques",
    "arm_inverse_torques_c",
    "arm_feedforward",
    "with_feedforward",
    "FLEX_MODES",
]

FLEX_MODES = ("exact", "rigid", "quasi_static")

Plan = Callable[[jax.Array], tuple[jax.Array, jax.Array, jax.Array]]


# --- sampling -----------------------------------------------------------------------


def _gauss(n_nodes: int):
    validate.integer("n_nodes", n_nodes, 1, 16)
    x, w = np.polynomial.legendre.leggauss(n_nodes)
    return 0.5 * (x + 1.0), 0.5 * w


def interval_mean(fn: Callable[[jax.Array], Any], dt: float, T: int, t0: float = 0.0, n_nodes: int = 4):
    """Mean of ``fn`` over each control period ``[t0 + k dt, t0 + (k+1) dt]``, k < T.

    Gauss-Legendre with ``n_nodes`` nodes per period: exact for polynomials of
    degree ``2 n_nodes - 1`` inside a period (a min-jerk acceleration is cubic),
    so only the periods containing a kink of the plan (move start/end) carry a
    quadrature error.

    Args:
      fn: ``t [N] -> pytree of [N, ...]`` (vectorised over time).
      dt: control period [s] (> 0). T: number of periods (>= 1). t0: start [s].

    Returns:
      the pytree of ``[T, ...]`` means, in ``fn``'s units.
    """
    validate.positive("dt", dt)
    validate.integer("T", T, 1)
    x, w = _gauss(n_nodes)
    dtype = jnp.result_type(float)
    t = t0 + dt * (jnp.arange(T, dtype=dtype)[:, None] + jnp.asarray(x, dtype)[None, :])  # [T, n]
    vals = fn(t.reshape(-1))
    wj = jnp.asarray(w, dtype)
    return jax.tree_util.tree_map(
        lambda v: jnp.tensordot(wj, v.reshape((T, len(w)) + v.shape[1:]), axes=((0,), (1,))), vals
    )


# --- rigid / flexible partition ----------------------------------------------------------


def partition_torque(M, D, n_rigid: int, qd_r, qdd_r, C=None, qd_f=None, qdd_f=None):
    """Rigid-row torque ``M_rr q_r'' + M_rf q_f'' + C_rr q_r' + C_rf q_f' + D_rr q_r'``.

    Args:
      M: mass matrix [n, n] (or [..., n, n], broadcast against the rates).
      D: viscous damping matrix [n, n] (only ``D_rr`` is used: the actuator acts
        on the rigid coordinates).
      n_rigid: number of rigid (actuated) coordinates ``r``, first in the ordering.
      qd_r, qdd_r: planned rigid rates [..., r] (rad/s) and accelerations (rad/s^2).
      C: velocity-coupling (Coriolis/centrifugal) matrix [n, n] or None (zero).
      qd_f, qdd_f: flexible rates/accelerations [..., n - r], or None: unknown,
        set to zero (the source's choice).

    Returns:
      tau [..., r] (N m).
    """
    M = jnp.asarray(M)
    n = M.shape[-1]
    validate.integer("n_rigid", n_rigid, 1, n)
    r = n_rigid
    mv = lambda A, v: jnp.einsum("...ij,...j->...i", A, v)  # noqa: E731
    tau = mv(M[..., :r, :r], qdd_r) + mv(jnp.asarray(D)[..., :r, :r], qd_r)
    if C is not None:
        tau = tau + mv(jnp.asarray(C)[..., :r, :r], qd_r)
    if qdd_f is not None:
        tau = tau + mv(M[..., :r, r:], qdd_f)
    if qd_f is not None and C is not None:
        tau = tau + mv(jnp.asarray(C)[..., :r, r:], qd_f)
    return tau


def flexjoint_matrices(params: fj.FlexJointParams):
    """Mass, Coriolis and damping matrices of the flexible-joint link, coordinates [theta, alpha].

    From ``T = 1/2 J_eq theta'^2 + 1/2 J_link (theta' + alpha')^2``:
    ``M = [[J_eq + J_link, J_link], [J_link, J_link]]``; the model is linear, so
    C = 0; ``D = diag(B_eq, B_link)`` (back-EMF is part of the motor model and is
    inverted separately, see :func:`flexjoint_voltage`).

    Returns:
      (M [2, 2] kg m^2, C [2, 2], D [2, 2] N m s/rad).
    """
    Je, Jl = jnp.asarray(params.J_eq, float), jnp.asarray(params.J_link, float)
    M = jnp.stack([jnp.stack([Je + Jl, Jl]), jnp.stack([Jl, Jl])])
    z = jnp.zeros_like(Je)
    D = jnp.stack([jnp.stack([params.B_eq + z, z]), jnp.stack([z, params.B_link + z])])
    return M, jnp.zeros_like(M), D


def flexjoint_voltage(params: fj.FlexJointParams, tau, theta_dot):
    """Motor voltage giving output torque ``tau`` at hub rate ``theta_dot``.

    Inverts ``tau = g (V - K_g k_m theta')`` (inductance neglected, as the plant):
    ``V = tau / g + K_g k_m theta'``. Shapes broadcast; tau in N m, V in volts.
    """
    return jnp.asarray(tau) / params.torque_gain + params.Kg * params.km * jnp.asarray(theta_dot)


def flexjoint_feedforward(params: fj.FlexJointParams, plan: Plan, dt: float, T: int, t0: float = 0.0,
                          voltage: bool = True, n_nodes: int = 4):
    """Rigid-partition feed-forward of the flexible-joint link from a planned hub path.

    ``tau = (J_eq + J_link) theta_d'' + B_eq theta_d'`` (deflection terms set to
    zero), converted to volts by :func:`flexjoint_voltage` when ``voltage``.

    Args:
      params: :class:`flexjax.plants.flexjoint.FlexJointParams`.
      plan: ``t [N] -> (theta [N], theta' [N], theta'' [N])`` (rad, s), e.g.
        ``lambda t: min_jerk_derivs(t, 0.0, 0.5, 0.0, 0.4)``.
      dt: control period [s]; T: number of periods; t0: time of the first.
      voltage: return volts (True) or output torque N m (False).

    Returns:
      [T] interval means (see the module docstring), V or N m.
    """
    M, C, D = flexjoint_matrices(params)

    def f(t):
        _, qd, qdd = plan(t)
        tau = partition_torque(M, D, 1, qd[..., None], qdd[..., None])[..., 0]
        return flexjoint_voltage(params, tau, qd) if voltage else tau

    # the voltage is linear in (theta', theta''), so averaging it is exact
    return interval_mean(f, dt, T, t0, n_nodes)


def modal_feedforward(J_total, plan: Plan, dt: float, T: int, t0: float = 0.0, n_nodes: int = 4):
    """Rigid-mode feed-forward of the modal beam (docs/physics.md): ``tau = J_total theta_d''``.

    The modal coordinates decouple (M_rf = 0), so the rigid row of the
    partition is just the rigid-mode inertia
    ``J_total = hub_inertia + rho L^3 / 3 + tip_mass L^2`` (``modal_analysis(...).J_total``).
    ``plan`` as :func:`flexjoint_feedforward` (only theta'' is used). Returns [T] N m.
    """
    return interval_mean(lambda t: J_total * plan(t)[2], dt, T, t0, n_nodes)


# --- Rayleigh chord model -------------------------------------------------------------------


def rayleigh_coordinates(n_links: int):
    """Matrices of ``q = P q_j + R f``: joint angles and flexible coordinates -> chord coordinates.

    ``q`` = per link [theta, phi, psi] (3n); ``q_j = S q`` (n relative joint
    angles); ``f`` = per link [phi, psi] (2n).

    Returns:
      (S [n, 3n], P [3n, n], R [3n, 2n]) with S P = I, S R = 0 (numpy).
    """
    validate.integer("n_links", n_links, 1, 4)
    n = n_links
    S = ray.joint_matrix(n)
    F = np.zeros((2 * n, 3 * n))
    for i in range(n):
        F[2 * i, 3 * i + 1] = F[2 * i + 1, 3 * i + 2] = 1.0
    inv = np.linalg.inv(np.vstack([S, F]))
    return S, inv[:, :n], inv[:, n:]


def _rayleigh_terms(params: ray.RayleighParams, q, qd):
    """(M [3n, 3n], b [3n]) with Lagrange's equations M q'' - b = S^T tau.

    The same terms as :func:`flexjax.plants.rayleigh.accelerations` (b: passive
    forces, dL/dq and the velocity terms), without its solve.
    """
    lag = lambda q_, qd_: ray.kinetic_energy(params, q_, qd_) - ray.potential_energy(params, q_)  # noqa: E731
    M = jax.hessian(ray.kinetic_energy, argnums=2)(params, q, qd)
    dl_dq = jax.grad(lag, 0)(q, qd)
    mix = jax.jacfwd(jax.grad(lag, 1), 0)(q, qd)
    passive = ray.generalised_force(params, qd, jnp.zeros(q.shape[0] // 3, q.dtype))
    return M, passive + dl_dq - mix @ qd


def rayleigh_feedforward(params: ray.RayleighParams, plan: Plan, dt: float, T: int, substeps: int,
                         flex: str = "exact", t0: float = 0.0):
    """Joint torques that make the Rayleigh chord model follow a planned joint path.

    Args:
      params: :class:`flexjax.plants.rayleigh.RayleighParams` (n links).
      plan: ``t (scalar) -> (q_j [n], q_j' [n], q_j'' [n])``, relative joint
        angles (rad), rates, accelerations, e.g.
        ``lambda t: min_jerk_derivs(t, 0.0, goal[n], 0.0, 0.4)``. The arm is
        taken to start at rest on the plan at ``t0`` (flexible coordinates 0).
      dt: control period [s]; T: number of periods; substeps: RK4 steps per
        period for the internal dynamics (at least the plant's ``substeps``;
        more also refine the per-period mean).
      flex: "exact" (integrate the internal dynamics: exact inverse), "rigid"
        (f = 0) or "quasi_static" (static deflection under the rigid-motion
        loads); see the module docstring.
      t0: time of the first period [s].

    Returns:
      ``(tau [T, n], q [T + 1, 3n])``: per-period mean torques (N m), trapezoid
      rule over the substep nodes, and the planned chord coordinates at the
      period boundaries (what the model should do under ``tau``).
    """
    validate.choice("flex", flex, FLEX_MODES)
    validate.integer("T", T, 1)
    validate.integer("substeps", substeps, 1)
    validate.positive("dt", dt)
    n = int(jnp.shape(params.length)[0])
    ray.check_params(params, n)
    dtype = jnp.result_type(float)
    S, P, R = (jnp.asarray(m, dtype) for m in rayleigh_coordinates(n))
    h = dt / substeps
    N = T * substeps  # substeps in all; N + 1 nodes

    def evaluate(t, f, fd, fdd=None):
        """(f'' from R^T E = 0 (or the given one), tau = P^T E, q) at time t."""
        qj, qjd, qjdd = plan(t)
        q, qd = P @ qj + R @ f, P @ qjd + R @ fd
        M, b = _rayleigh_terms(params, q, qd)
        if fdd is None:  # internal dynamics: R^T (M (P q_j'' + R f'') - b) = 0
            fdd = jnp.linalg.solve(R.T @ M @ R, R.T @ (b - M @ (P @ qjdd)))
        return fdd, P.T @ (M @ (P @ qjdd + R @ fdd) - b), q

    z = jnp.zeros(2 * n, dtype)

    def exact(_):
        def rk4(carry, _):
            t, f, fd = carry

            def deriv(c, s):
                a, tau, q = evaluate(t + c * h, *s)
                return (s[1], a), (tau, q)

            # tau and q at the period's node: those of the first stage (c = 0)
            (f, fd), (tau, q) = ray.rk4_step(deriv, (f, fd), h)
            return (t + h, f, fd), (tau, q)

        last, (taus, qs) = jax.lax.scan(rk4, (jnp.asarray(t0, dtype), z, z), None, length=N)
        _, tau_end, q_end = evaluate(*last)
        return jnp.concatenate([taus, tau_end[None]]), jnp.concatenate([qs, q_end[None]])

    def static(_):
        def node(t):
            if flex == "rigid":
                _, tau, q = evaluate(t, z, z, z)
                return tau, q
            qj, qjd, qjdd = plan(t)

            def resid(f):  # R^T E with f' = f'' = 0
                M, b = _rayleigh_terms(params, P @ qj + R @ f, P @ qjd)
                return R.T @ (M @ (P @ qjdd) - b)

            f = z - jnp.linalg.solve(jax.jacfwd(resid)(z), resid(z))
            _, tau, q = evaluate(t, f, z, z)
            return tau, q

        return jax.vmap(node)(t0 + h * jnp.arange(N + 1, dtype=dtype))

    tau_nodes, q_nodes = jax.jit(exact if flex == "exact" else static, compiler_options=FUSION_ON)(None)
    blocks = tau_nodes[:-1].reshape(T, substeps, n)
    ends = tau_nodes[substeps::substeps]
    mean = (jnp.sum(blocks, axis=1) - 0.5 * blocks[:, 0] + 0.5 * ends) / substeps
    return mean, q_nodes[::substeps]


# --- MJX arm ------------------------------------------------------------------------------------


def _arm_states(plant, q, qd, qdd, qpos0):
    """Full (qpos, qvel, qacc) [N, nq|nv] with the motor coordinates planned, the rest at rest."""
    lay = plant.layout
    mq, md = jnp.array(lay.motor_qpos()), jnp.array(lay.motor_dofs())
    N = q.shape[0]
    nv = lay.nv
    qpos = jnp.broadcast_to(jnp.asarray(qpos0, q.dtype), (N, qpos0.shape[0])).at[:, mq].set(q)
    qvel = jnp.zeros((N, nv), q.dtype).at[:, md].set(qd)
    qacc = jnp.zeros((N, nv), q.dtype).at[:, md].set(qdd)
    return qpos, qvel, qacc


def arm_inverse_torques(plant, params, q, qd, qdd):
    """Rigid-body joint torques of the MJX arm by ``mjx.inverse`` (traceable, vmapped over N).

    Args:
      plant: :class:`flexjax.plants.mjx_arm.ArmPlant`.
      params: its :class:`flexjax.model.params.ArmParams` (may be traced).
      q, qd, qdd: planned motor angles [N, nj] (rad), rates (rad/s),
        accelerations (rad/s^2). Drive twists and link deflections are held at
        rest (zero), the rigid-body assumption.

    Returns:
      [N, nj] N m: ``qfrc_inverse`` on the motor dofs (inertia incl. armature,
      Coriolis, gravity, joint damping).
    """
    mjx = import_mjx()

    model = plant.model(params)
    q, qd, qdd = (jnp.asarray(x, jnp.result_type(float)) for x in (q, qd, qdd))
    qpos, qvel, qacc = _arm_states(plant, q, qd, qdd, jnp.asarray(plant.mj_model.qpos0))
    data0 = mjx.make_data(model)
    md = jnp.array(plant.layout.motor_dofs())

    def one(p, v, a):
        d = mjx.inverse(model, data0.replace(qpos=p, qvel=v, qacc=a))
        return d.qfrc_inverse[md]

    return jax.vmap(one)(qpos, qvel, qacc)


def arm_inverse_torques_c(plant, params, q, qd, qdd) -> np.ndarray:
    """As :func:`arm_inverse_torques` with C MuJoCo's ``mj_inverse`` (numpy, concrete params).

    The independent reference for the MJX version, and the cheap one on CPU
    (no compile).
    """
    import mujoco

    from flexjax.model.mjcf import build_model

    model = build_model(plant.spec, jax.tree_util.tree_map(np.asarray, params), timestep=plant.physics_dt)
    data = mujoco.MjData(model)
    q, qd, qdd = (np.asarray(x, float) for x in (q, qd, qdd))
    qpos, qvel, qacc = (np.asarray(x) for x in _arm_states(plant, jnp.asarray(q), jnp.asarray(qd),
                                                           jnp.asarray(qdd), jnp.asarray(model.qpos0)))
    md = np.array(plant.layout.motor_dofs())
    out = np.zeros(q.shape)
    for k in range(q.shape[0]):
        data.qpos[:], data.qvel[:], data.qacc[:] = qpos[k], qvel[k], qacc[k]
        mujoco.mj_inverse(model, data)
        out[k] = data.qfrc_inverse[md]
    return out


def arm_feedforward(plant, params, plan: Plan, T: int, t0: float = 0.0, n_nodes: int = 3,
                    backend: str = "c"):
    """Per-period mean inverse-dynamics torques of the MJX arm along a planned path.

    Args:
      plant: :class:`flexjax.plants.mjx_arm.ArmPlant` (use it in ``"torque"`` mode).
      params: ArmParams (the model the feed-forward believes in).
      plan: ``t [N] -> (q [N, nj], q' [N, nj], q'' [N, nj])`` motor angles, e.g.
        ``lambda t: min_jerk_derivs(t, 0.0, goal[nj], 0.1, 0.3)``.
      T: control periods (of ``plant.control_dt``); t0: first period start [s].
      n_nodes: Gauss-Legendre nodes per period for the interval mean.
      backend: "c" (``mj_inverse``, numpy) or "mjx" (``mjx.inverse``, traceable).

    Returns:
      [T, nj] N m.
    """
    validate.choice("backend", backend, ("c", "mjx"))
    fn = arm_inverse_torques_c if backend == "c" else arm_inverse_torques
    if backend == "c":
        return np.asarray(interval_mean(lambda t: jnp.asarray(fn(plant, params, *plan(t))),
                                        plant.control_dt, T, t0, n_nodes))
    return interval_mean(lambda t: fn(plant, params, *plan(t)), plant.control_dt, T, t0, n_nodes)


# --- two-degree-of-freedom control ----------------------------------------------------------------


def with_feedforward(controller: Controller, tau_ff_seq) -> Controller:
    """Add a precomputed feed-forward sequence to any feedback controller.

    ``u_k = u_fb,k + tau_ff_seq[k]`` where ``k`` counts the controller's calls
    (held in cstate, so it runs inside ``lax.scan``); past the end of the
    sequence its last entry is held (typically the static torque at the goal).

    Args:
      controller: feedback :class:`Controller` (its cparams pass through unchanged).
      tau_ff_seq: [T, nu] (or [T] for one input) feed-forward, in the action's
        units (N m for torque plants, V for the flexible-joint link). It may be
        a tracer (closed over inside a jitted or differentiated function).

    Returns:
      Controller with cstate ``(k [] int, inner cstate)``.
    """
    seq = jnp.asarray(tau_ff_seq)
    if seq.ndim == 1:
        seq = seq[:, None]
    if seq.ndim != 2 or seq.shape[0] < 1:
        raise ValueError(f"tau_ff_seq: expected shape [T, nu] with T >= 1, got {jnp.shape(tau_ff_seq)}")
    last = seq.shape[0] - 1

    def init(cparams):
        return (jnp.zeros((), jnp.int32), controller.init(cparams))

    def apply(cparams, cstate, y, ref):
        k, inner = cstate
        u, inner = controller.apply(cparams, inner, y, ref)
        ff = seq[jnp.minimum(k, last)]
        return u + jnp.reshape(ff, jnp.shape(u)), (k + 1, inner)

    return Controller(init, apply)
