"""The arm at rest: static equilibrium of the segment model under gravity, and its sensors.

The MJX arm (:class:`~flexjax.plants.mjx_arm.ArmPlant`) at rest holds its
motors still: every elastic dof (drive twist, segment springs) balances its
spring torque against gravity, and the motors supply the torque that holds
the rest. This module solves for that state by Newton's method on the
potential energy

    V(q) = 1/2 sum_j k_j (q_j - q_spring_j)^2  -  sum_b m_b g . c_b(q)

(joint springs and gravity on every body's centre of mass ``c_b``, from the
chain's forward kinematics, :func:`flexjax.plants.chain_dynamics.kinematics`):
``dV/dq = 0`` over the elastic dofs, with the motor angles either held at the
given ones or, given a tip target, solved for too so that the tip sits on it
(the sag a reach policy must make up for). By default every step uses the exact
Hessian (gravity's geometric stiffness included), so a few iterations reach
rounding; ``hessian="springs"`` steps on the spring stiffness alone, cheaper per
step, and needs more steps (:func:`rest_qpos`).

The state returned is a true rest state of the closed-loop plant: zero
velocities, the holding torques in ``ctrl`` (what the plant's ``observe``
applies), and the servo integrator at the value that makes the PI servo give
those torques with zero error; so ``plant.observe`` on it gives the static
sensors (root strains, forces), and ``plant.step`` with the motor angles as
its target leaves it where it is. Hinge chains only (``joint_type`` ``hinge2``
or ``hinge3``: the models the chain step runs). Pure, jit- and vmap-safe.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.model.params import ArmParams
from flexjax.plants import chain_dynamics

NEWTON_ITERATIONS = 6  # from straight links: < 1e-12 relative in float64 after 4 (tests/test_static_strain.py)
HESSIANS = ("exact", "springs")  # rest_qpos's step (its docstring)
YAW_DAMPING = 1e-6  # m^2: damped least squares on the tip, for a tip on (or near) the yaw axis


def _structure(plant) -> chain_dynamics.ChainStructure:
    """The plant's chain structure (built once for an ``mjx``-stepped hinge arm)."""
    if plant._chain is not None:
        return plant._chain
    cached = plant.__dict__.get("_static_chain")
    if cached is None:
        why = chain_dynamics.unsupported(plant.mj_model)
        if why:
            raise ValueError("static rest state: needs a serial hinge chain (joint_type 'hinge2' or 'hinge3'):\n  "
                             + "\n  ".join(why))
        cached = chain_dynamics.chain_structure(plant.mj_model)
        object.__setattr__(plant, "_static_chain", cached)
    return cached


def potential_energy(model, structure: chain_dynamics.ChainStructure, qpos: jax.Array) -> jax.Array:
    """V(q) [] (J): joint springs plus gravity on every body (module docstring)."""
    _, frames, _ = chain_dynamics.kinematics(model, structure, qpos)
    energy = 0.5 * jnp.sum(model.jnt_stiffness * (qpos - model.qpos_spring) ** 2)
    for b in range(1, structure.nbody):
        rot, pos = frames[b]
        com = pos + rot @ model.body_ipos[b]
        energy = energy - model.body_mass[b] * jnp.dot(model.opt.gravity, com)
    return energy


def gradient_and_site_jacobian(model, structure: chain_dynamics.ChainStructure, qpos: jax.Array, site: int,
                               dofs) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(dV/dq [nv], site position [3], its Jacobian in ``dofs`` [3, len(dofs)])`` from one
    kinematics pass, without autodiff (a fraction of the trace of ``jax.grad`` through it).

    In the serial chain hinge ``j`` (world motion axis ``[w, v]``, ``v = anchor x w``) moves every
    body from its own on: a point ``p`` of them at ``w x p + v`` per unit rate. So gravity's part
    of ``dV/dq_j`` is ``-(w . M + v . F)`` with ``F`` the weight of those bodies and ``M`` its
    moment about the origin, and the site's Jacobian column ``w x p + v`` (zero for a hinge past
    the site's body)."""
    axes, frames, _ = chain_dynamics.kinematics(model, structure, qpos)
    body_of = {j: b for b in range(structure.nbody) for j in structure.joints_of_body[b]}
    moment = jnp.zeros(3, qpos.dtype)
    force = jnp.zeros(3, qpos.dtype)
    outboard = [None] * structure.nbody  # (M, F) of the bodies from b on
    for b in reversed(range(1, structure.nbody)):
        rot, pos = frames[b]
        weight = model.body_mass[b] * model.opt.gravity
        moment = moment + jnp.cross(pos + rot @ model.body_ipos[b], weight)
        force = force + weight
        outboard[b] = (moment, force)
    gravity = jnp.stack([-(axes[j][:3] @ outboard[body_of[j]][0] + axes[j][3:] @ outboard[body_of[j]][1])
                         for j in range(structure.nv)])
    grad = model.jnt_stiffness * (qpos - model.qpos_spring) + gravity
    site_body = structure.site_body[site]
    rot, pos = frames[site_body]
    point = pos + rot @ model.site_pos[site]
    columns = [jnp.cross(axes[j][:3], point) + axes[j][3:] if body_of[j] <= site_body else jnp.zeros(3, qpos.dtype)
               for j in dofs]
    return grad, point, jnp.stack(columns, axis=1)


def _site_position(model, structure, qpos, site: int) -> jax.Array:
    _, frames, _ = chain_dynamics.kinematics(model, structure, qpos)
    rot, pos = frames[structure.site_body[site]]
    return pos + rot @ model.site_pos[site]


def rest_qpos(plant, params: ArmParams, motor_angles: jax.Array, tip_target: jax.Array | None = None,
              iterations: int = NEWTON_ITERATIONS, hessian: str = "exact") -> tuple[jax.Array, jax.Array]:
    """Joint positions [nq] and motor holding torques [nj] (N m) of the arm at rest.

    Args:
      plant: an :class:`~flexjax.plants.mjx_arm.ArmPlant` of a hinge chain.
      params: the arm (any randomised ``ArmParams``; gravity from ``params.gravity``).
      motor_angles: [nj] rad, the motor-side angles: held there, or the first
        guess when ``tip_target`` is given.
      tip_target: [3] m (world) or None. Given: the motor angles are solved for
        as well, so that the resting arm's tip sits on it (the elastic sag made
        up); where the tip cannot move off a joint's axis (e.g. the upright arm's
        yaw) that joint keeps its given angle (damped least squares,
        :data:`YAW_DAMPING`).
      iterations: steps from straight, unloaded links.
      hessian: ``"exact"`` (Newton: the full Hessian, gravity's geometric stiffness and the
        links following a motor step included; converges to rounding in a few steps) or
        ``"springs"`` (each step divides the elastic dofs' dV/dq by their spring stiffness, then
        moves the motors by the tip's Jacobian in the motor angles alone; both from
        :func:`gradient_and_site_jacobian`, two kinematics passes and no autodiff, where an exact
        step differentiates the kinematics twice). It converges linearly, as fast as the springs
        are stiff against gravity, so it needs more steps; cost and convergence: docs/design.md,
        "The static solve at reset".
    """
    if hessian not in HESSIANS:
        raise ValueError(f"hessian: must be one of {HESSIANS}, got {hessian!r}")
    with jax.default_matmul_precision(plant.matmul_precision):
        model = plant.model(params)
        structure = _structure(plant)
        motor = np.asarray(plant.layout.motor_qpos())
        free = np.setdiff1d(np.arange(structure.nv), motor)
        dtype = model.body_mass.dtype
        energy = lambda q: potential_energy(model, structure, q)  # noqa: E731
        grad = jax.grad(energy)
        tip_site = plant._site_ids["tip"]
        tip = lambda q: _site_position(model, structure, q, tip_site)  # noqa: E731

        def with_jacobian(f, q):
            # (f(q), df/dq) from one trace of f: the chain's kinematics is most of the trace's cost
            jac, value = jax.jacfwd(lambda x: (lambda v: (v, v))(f(x)), has_aux=True)(q)
            return value, jac

        def newton(_, q):
            g, h = with_jacobian(grad, q)
            h_ff = h[free][:, free]
            if tip_target is None:
                return q.at[free].add(-jnp.linalg.solve(h_ff, g[free]))
            # elastic dofs eliminated (Schur complement): ds = -H_ff^-1 (g_f + H_fm dm), then the tip
            # equation J_f ds + J_m dm = target - tip in the motor steps dm alone
            a = jnp.linalg.solve(h_ff, jnp.concatenate([g[free][:, None], h[free][:, motor]], axis=1))
            s0, s_m = a[:, 0], a[:, 1:]
            tip_q, jac = with_jacobian(tip, q)
            j_f, j_m = jac[:, free], jac[:, motor]
            compliant = j_m - j_f @ s_m  # [3, nj]: the tip's motion per motor step, the links following
            rhs = jnp.asarray(tip_target, dtype) - tip_q + j_f @ s0
            gram = compliant @ compliant.T + YAW_DAMPING * jnp.eye(3, dtype=dtype)
            dm = compliant.T @ jnp.linalg.solve(gram, rhs)
            return q.at[free].add(-s0 - s_m @ dm).at[motor].add(dm)

        def terms(q):
            return gradient_and_site_jacobian(model, structure, q, tip_site, motor)

        def springs(_, q):
            # the motors move from the tip of the updated elastic state: from the same state as the
            # elastic step (one pass fewer) the 4-segment arm's strain is 3e-4 off after 8 steps
            q = q.at[free].add(-terms(q)[0][free] / model.jnt_stiffness[free])
            if tip_target is None:
                return q
            _, tip_q, jac_m = terms(q)
            gram = jac_m @ jac_m.T + YAW_DAMPING * jnp.eye(3, dtype=dtype)
            return q.at[motor].add(jac_m.T @ jnp.linalg.solve(gram, jnp.asarray(tip_target, dtype) - tip_q))

        q0 = jnp.zeros(structure.nv, dtype).at[motor].set(jnp.asarray(motor_angles, dtype))
        if hessian == "exact":
            q = jax.lax.fori_loop(0, iterations, newton, q0)
            return q, grad(q)[motor]
        q = jax.lax.fori_loop(0, iterations, springs, q0)
        return q, terms(q)[0][motor]


def rest_state(plant, params: ArmParams, motor_angles: jax.Array, tip_target: jax.Array | None = None,
               iterations: int = NEWTON_ITERATIONS, hessian: str = "exact"):
    """The :class:`~flexjax.plants.mjx_arm.ArmState` of the arm at rest (see :func:`rest_qpos`):
    zero velocities, holding torques in ``ctrl``, servo integrator = torque / ``servo_ki``."""
    q, torque = rest_qpos(plant, params, motor_angles, tip_target, iterations, hessian)
    state = plant.init(params)
    d = state.data
    data = d.replace(qpos=q.astype(d.qpos.dtype), qvel=jnp.zeros_like(d.qvel), ctrl=torque.astype(d.ctrl.dtype))
    ki = jnp.asarray(params.servo_ki, d.qpos.dtype)
    integral = jnp.where(ki > 0, torque / jnp.where(ki > 0, ki, 1.0), 0.0).astype(d.qpos.dtype)
    return state.replace(data=data, servo_integral=integral)


def rest_sensors(plant, params: ArmParams, motor_angles: jax.Array, tip_target: jax.Array | None = None,
                 iterations: int = NEWTON_ITERATIONS, hessian: str = "exact") -> dict[str, jax.Array]:
    """``plant.observe`` of the arm at rest (:func:`rest_state`): its static strains, tip, ..."""
    return plant.observe(params, rest_state(plant, params, motor_angles, tip_target, iterations, hessian))


__all__ = ["potential_energy", "gradient_and_site_jacobian", "rest_qpos", "rest_state", "rest_sensors", "NEWTON_ITERATIONS", "HESSIANS"]
