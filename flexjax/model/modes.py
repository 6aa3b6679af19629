"""Modal analysis of the segment model: one eigen-solve, a numpy and a JAX entry point.

The arm is linearised about a posture: the joint-space mass matrix ``M`` from C
MuJoCo (``mj_fullM``; not traced), the stiffness ``K`` of the joint springs
(:func:`dof_stiffness`: each joint's stiffness on each of its dofs, the servo's kp
on the motor hinges where it counts), plus gravity's geometric stiffness where
asked (:func:`linearise`), and the joint dampers ``D``. :func:`solve_modes` solves
``K v = omega^2 M v`` over an array namespace ``xp`` by reducing it with the
Cholesky factor of ``M`` (``M = L L'``: the symmetric problem ``L^-1 K L^-T w =
omega^2 w``, ``v = L^-T w``, so the shapes are mass-normalised, ``v' M v = 1``),
with the modal (proportional-damping) ratio ``zeta_i = v_i' D v_i / (2 omega_i)``.
Its two entry points:

* :func:`modal_frequencies` (numpy): every dof about the reference posture, the
  servo kp as the motor hinges' stiffness; the physics step is chosen from its
  highest mode (:func:`flexjax.model.timestep.choose_timestep`).
* :func:`arm_modes` (JAX): the arm of a :func:`linearise` (motors locked by
  default, gravity's stiffness included), differentiable in every params field
  that enters ``K`` and ``D`` (drive stiffness and damping, E, structural
  damping); :mod:`flexjax.fit.identify` fits params through it. The mass matrix
  is held at the params :func:`linearise` was given.

Linearisation of :func:`arm_modes` (documented approximation): the servo (kp =
5000 N m/rad against drive springs of ~10-100 N m/rad, and a reflected rotor
inertia of 0.1-10 kg m^2) holds the motor angles, so motor dofs are **locked**
(removed) by default; gravity's geometric stiffness about the upright posture
(negative: the arm is an inverted pendulum) is added from central differences of
C MuJoCo's ``qfrc_bias``. The 5 % decay time of mode i is ``ln 20 / (zeta_i
omega_i)``. Eigenvalue sensitivities follow the usual rule ``d(omega_i^2)/dk =
v_i' (dK/dk) v_i`` (for a drive spring: ``v_ij^2``), which jax's ``eigh``
derivative reproduces (checked in the tests).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.model.layout import Layout, model_arrays
from flexjax.model.mjcf import build_model
from flexjax.model.params import ArmParams
from flexjax.model.spec import ArmSpec

LN20 = math.log(20.0)

# the eigenvalue floor of arm_modes (rad^2/s^2): sqrt keeps a finite derivative at a rigid mode
JAX_MIN_EIGENVALUE = 1e-12


# --- the one solve -------------------------------------------------------------------


def solve_modes(K, M, D=None, xp=np, min_eigenvalue: float = 0.0) -> dict:
    """Undamped modes of ``K v = omega^2 M v`` (module docstring), in the array namespace ``xp``.

    Args:
      K: [n, n] symmetric stiffness (N m/rad; ``xp`` arrays, traced under ``xp=jax.numpy``).
      M: [n, n] symmetric positive-definite mass matrix (kg m^2), concrete (numpy): it is
        factored once, outside any trace.
      D: [n, n] damping (N m s/rad) or None.
      xp: ``numpy`` or ``jax.numpy``.
      min_eigenvalue: eigenvalues below it are raised to it before the square root
        (0: rigid modes at 0 rad/s; :data:`JAX_MIN_EIGENVALUE` keeps their derivative finite).

    Returns dict: ``omega`` [n] rad/s ascending, ``freq_hz`` [n], ``shapes`` [n, n] (columns,
    mass-normalised), ``eigenvalues`` [n] (omega^2 before the floor) and, with ``D``, ``zeta`` [n].
    """
    Li = xp.asarray(np.linalg.inv(np.linalg.cholesky(np.asarray(M, dtype=float))))
    lam, W = xp.linalg.eigh(Li @ K @ Li.T)
    V = Li.T @ W  # mass-normalised
    omega = xp.sqrt(xp.maximum(lam, min_eigenvalue))
    out = dict(omega=omega, freq_hz=omega / (2 * xp.pi), shapes=V, eigenvalues=lam)
    if D is not None:
        out["zeta"] = xp.einsum("in,ij,jn->n", V, D, V) / (2 * omega)
    return out


def dof_stiffness(spec: ArmSpec, jnt_stiffness, servo_kp=None, xp=np):
    """Joint-space spring stiffness [nv] (N m/rad): each joint's ``jnt_stiffness`` [njnt] on each
    of its dofs (:attr:`flexjax.model.layout.JointInfo.ndof`), plus ``servo_kp`` [nj] on the motor
    hinges when given (the servo's proportional gain, evaluated every physics step, acts as a
    spring there)."""
    out = []
    for n, j in enumerate(Layout.of(spec).joints):
        k = jnt_stiffness[n]
        out.append(k + servo_kp[j.index] if servo_kp is not None and j.kind == "motor" else k)
        out += [k] * (j.ndof - 1)
    return xp.stack(out)


# --- numpy entry: every dof about the reference posture -----------------------------------------


def mass_matrix(model, qpos=None) -> np.ndarray:
    """Joint-space mass matrix [nv, nv] at ``qpos`` (default qpos0; armature included)."""
    import mujoco

    data = mujoco.MjData(model)
    if qpos is not None:
        data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    return full


def stiffness_matrix(spec: ArmSpec, params: ArmParams, model, include_servo: bool = True) -> np.ndarray:
    """Diagonal joint-space stiffness [nv, nv] of the built ``model``'s springs (+ servo kp on motor dofs)."""
    kp = np.asarray(params.servo_kp, dtype=float) if include_servo else None
    return np.diag(dof_stiffness(spec, np.asarray(model.jnt_stiffness, dtype=float), kp))


def modal_frequencies(spec: ArmSpec, params: ArmParams, model=None, include_servo: bool = True):
    """Undamped natural frequencies (Hz, ascending, rigid modes = 0) and mode shapes (numpy).

    Returns ``(freqs [nv], modes [nv, nv])`` (columns mass-normalised) of the model linearised
    about qpos0, gravity's geometric stiffness neglected. ``model``: the built
    ``mujoco.MjModel`` of ``spec`` and ``params`` (any timestep), so that it is not built again.
    """
    if model is None:
        model = build_model(spec, params, timestep=spec.control_dt)
    m = solve_modes(stiffness_matrix(spec, params, model, include_servo), mass_matrix(model))
    return m["freq_hz"], m["shapes"]


# --- JAX entry: the linearised arm, differentiable in K and D ------------------------------------


@dataclasses.dataclass(frozen=True)
class ArmLinearisation:
    """Constant (numpy) part of the linearised arm: mass matrix and gravity
    stiffness over the kept dofs, and which dofs those are.

    Attributes:
      dofs: kept dof indices (motor dofs removed when locked).
      M: [n, n] mass matrix (kg m^2). Kg: [n, n] gravity geometric stiffness.
      axis: axis label per kept dof ('x' | 'y' | 'z' | 'ball').
      kind: joint kind per kept dof ('motor' | 'drive' | 'spring').
      joint: joint index (in ``Layout.joints``) per kept dof.
      qpos: [nq] the posture linearised about (qpos0, or the static equilibrium).
    """

    dofs: tuple[int, ...]
    M: np.ndarray
    Kg: np.ndarray
    axis: tuple[str, ...]
    kind: tuple[str, ...]
    joint: tuple[int, ...]
    qpos: np.ndarray


def linearise(spec, params, lock_motors: bool = True, gravity: bool = True, posture=None) -> ArmLinearisation:
    """Mass matrix and gravity stiffness from C MuJoCo (not traced).

    About the upright reference posture (qpos0) by default. ``posture``: motor
    angles [nj] rad; the arm is then linearised about its static equilibrium
    there, with the motors held at ``posture`` (``lock_motors`` must be on) and
    the drive and segment springs deflected under gravity (Newton on
    ``K (q - q_spring) + G(q) = 0`` over the free dofs).
    """
    import mujoco

    model = build_model(spec, jax.tree_util.tree_map(np.asarray, params), timestep=spec.control_dt)
    layout = Layout.of(spec)
    if gravity and spec.joint_type == "ball":
        raise ValueError("gravity: geometric stiffness needs hinge joints (joint_type 'hinge2'/'hinge3'), got 'ball'")
    qpos = model.qpos0.copy()
    if posture is not None:
        posture = np.asarray(posture, dtype=float)
        if posture.shape != (spec.n_joints,) or not np.all(np.isfinite(posture)):
            raise ValueError(f"posture: must be {spec.n_joints} finite motor angles (rad), got {posture!r}")
        if not lock_motors:
            raise ValueError("posture: needs lock_motors=True "
                             "(with free motors the arm has no equilibrium off upright)")
        if spec.joint_type == "ball":
            raise ValueError("posture: needs hinge joints (joint_type 'hinge2'/'hinge3'), got 'ball'")
        qpos[np.array(layout.motor_qpos())] = posture
    axis, kind, joint, dofs = [], [], [], []
    for n, j in enumerate(layout.joints):
        d0 = layout.dof_index(n)
        for d in range(j.ndof):
            if lock_motors and j.kind == "motor":
                continue
            dofs.append(d0 + d)
            axis.append(j.axis)
            kind.append(j.kind)
            joint.append(n)
    free = np.array(dofs)
    data = mujoco.MjData(model)
    if gravity and posture is not None:
        qpos = _static_equilibrium(model, data, qpos, free)
    M = mass_matrix(model, qpos)
    Kg = _gravity_stiffness(model, data, qpos) if gravity else np.zeros_like(M)
    return ArmLinearisation(tuple(dofs), M[np.ix_(free, free)], Kg[np.ix_(free, free)], tuple(axis), tuple(kind),
                            tuple(joint), qpos)


def _bias_at_rest(model, data, qpos):
    """qfrc_bias at zero velocity (= the gravity force) [nv]."""
    import mujoco

    data.qpos[:] = qpos
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    return data.qfrc_bias.copy()


def _gravity_stiffness(model, data, qpos, h: float = 1e-6):
    """d(gravity force)/dq [nv, nv] by central differences (hinge joints: qpos and dofs align), symmetrised."""
    Kg = np.zeros((model.nv, model.nv))
    for i in range(model.nv):
        e = np.zeros(model.nq)
        e[i] = h
        Kg[:, i] = (_bias_at_rest(model, data, qpos + e) - _bias_at_rest(model, data, qpos - e)) / (2 * h)
    return 0.5 * (Kg + Kg.T)


def _static_equilibrium(model, data, qpos, free, tol: float = 1e-10, max_iter: int = 30):
    """qpos with the ``free`` dofs moved to where the joint springs balance gravity (Newton)."""
    q = qpos.copy()
    k = np.asarray(model.jnt_stiffness, dtype=float)  # one dof per (hinge) joint
    for _ in range(max_iter):
        residual = (k * (q - model.qpos_spring) + _bias_at_rest(model, data, q))[free]
        if np.max(np.abs(residual)) < tol:
            return q
        tangent = (np.diag(k) + _gravity_stiffness(model, data, q))[np.ix_(free, free)]
        q[free] -= np.linalg.solve(tangent, residual)
    raise ValueError(
        f"posture: no static equilibrium found within {max_iter} Newton steps (residual "
        f"{np.max(np.abs(residual)):.3g} N m): the springs cannot hold the arm there")



def arm_modes(spec: ArmSpec, params: ArmParams, lin: ArmLinearisation) -> dict:
    """Modes of the linearised arm (JAX), differentiable in params' K and D fields.

    Returns dict: ``freq_hz`` [n] ascending, ``omega`` [n] rad/s, ``zeta`` [n]
    modal damping ratio, ``decay_s`` [n] 5 % decay time, ``shapes`` [n_dof, n]
    mass-normalised (v' M v = 1), ``share`` dict axis -> [n] fraction of each
    mode's kinetic energy in dofs of that axis (to tell pitch 'x', out-of-plane
    'y' and yaw/torsion 'z' modes apart).
    """
    arr = model_arrays(spec, params)
    idx = np.array(lin.dofs)
    K = jnp.diag(dof_stiffness(spec, arr["jnt_stiffness"], xp=jnp)[idx]) + jnp.asarray(lin.Kg)
    D = jnp.diag(arr["dof_damping"][idx])
    m = solve_modes(K, lin.M, D, xp=jnp, min_eigenvalue=JAX_MIN_EIGENVALUE)
    V, omega, zeta = m["shapes"], m["omega"], m["zeta"]
    energy = V * (jnp.asarray(lin.M) @ V)  # per-dof kinetic-energy shares; sum to 1 per mode
    share = {a: jnp.sum(energy[np.array([x == a for x in lin.axis])], axis=0) for a in sorted(set(lin.axis))}
    return dict(freq_hz=m["freq_hz"], omega=omega, zeta=zeta, decay_s=LN20 / (zeta * omega), shapes=V, share=share)


__all__ = ["solve_modes", "dof_stiffness", "mass_matrix", "stiffness_matrix", "modal_frequencies",
           "ArmLinearisation", "linearise", "arm_modes", "LN20", "JAX_MIN_EIGENVALUE"]
