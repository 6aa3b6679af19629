"""MuJoCo's Euler step for a serial chain of hinge joints, by the articulated-body algorithm.

Why: ``mjx.step`` is written for any kinematic tree. It walks the arm's body
chain level by level several times per substep (kinematics, com_pos, crb,
com_vel, rne), forms the dense mass matrix and factors it; on a GPU each level
is a handful of small kernels with gathers between them (docs/design.md, "The chain step":
those passes are most of the measured substep). The segment arm is a single
chain of hinges with no contacts, limits or constraints, for which Featherstone's
articulated-body algorithm computes the same accelerations in three sweeps of
straight-line code that XLA can fuse.

What it computes is MuJoCo's ``mj_step`` with ``integrator="Euler"`` for such a
model (the reference the tests hold it to: C MuJoCo and ``mjx.step``):

  * forces: motors ``gear * ctrl``, joint springs ``-k (q - q_spring)``, joint
    damping ``-d qd``, gravity and the velocity-product (bias) forces;
  * accelerations: ``(M + diag(armature) + h diag(d)) qdd = f``, i.e. joint
    damping integrated implicitly as MuJoCo's Euler integrator does (the
    ``h d`` and the armature enter the articulated-body pivots ``D``, which is
    exact for diagonal terms);
  * semi-implicit Euler: ``qd += h qdd``, then ``q += h qd``, ``time += h``.

Spatial vectors are in world ("ground") coordinates at the world origin,
ordered ``[angular; linear]`` as in MuJoCo; each hinge is its own link of the
chain, carrying its body's inertia if it is that body's last joint.
:func:`chain_structure` reads the static structure from an ``mujoco.MjModel``
and says exactly what a model has that this step does not support.
:func:`euler_step` reads every number from the (traced) ``mjx.Model``, so
params written into the model (masses, stiffness, damping, ...) flow through it
and through ``jax.grad``.

Small products are written as broadcast multiplies and sums, never
``dot_general``: under ``vmap`` a 3x3 ``matmul`` becomes a batched GEMM call of
its own on a GPU, while elementwise code fuses. How their sums over 3 or 6 terms
are written is the structure's ``sums`` field (:class:`ChainStructure`): ``"reduce"`` (default, a ``reduce``
op; fastest on a CPU) or ``"unrolled"`` (adds of slices, all elementwise: on a
GPU a reduction ends a kernel, so this lets XLA fuse across products; docs/design.md,
"the chain step's small sums").
"""

from __future__ import annotations

import dataclasses
import functools
import operator

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import validate

from flexjax.plants import SMALL_SUMS  # the choices live where the CLI reads them without jax


@dataclasses.dataclass(frozen=True)
class ChainStructure:
    """Static structure of a hinge chain (from :func:`chain_structure`).

    Hinges only, so joint, dof and qpos indices coincide. ``joints_of_body[b]``:
    body ``b``'s hinge indices in MuJoCo order; ``last_dof_of_body[b]``: the link that carries body
    ``b``'s inertia (``-1``: the body does not move); ``actuator_dof[a]``: the dof
    motor ``a`` drives; ``site_body[s]``: the body site ``s`` is fixed in.

    Also static facts of the model's frames that let :func:`kinematics` skip
    products whose result is known (XLA does not fold ``x * 0`` for floats):
    ``joint_coordinate_axis[j]``: 0, 1 or 2 when hinge ``j``'s axis is that unit
    coordinate axis of its body, whose world axis is then a column of the frame
    (else -1); ``joint_at_body_origin[j]``: its ``jnt_pos`` is zero;
    ``body_quat_identity[b]`` / ``body_iquat_identity[b]``: body ``b``'s frame /
    inertia frame is not rotated. ``sums``: how the step writes its sums over
    3 or 6 terms (:data:`SMALL_SUMS`, module docstring); a static choice, like
    MJX's ``m.opt``, so one traced function never depends on outside state. These fields
    (``jnt_axis``, ``jnt_pos``, ``body_quat``, ``body_iquat``) are structure,
    not params: a model passed to the step must have the values they were read from.
    """

    nbody: int
    nv: int
    joints_of_body: tuple[tuple[int, ...], ...]
    last_dof_of_body: tuple[int, ...]
    actuator_dof: tuple[int, ...]
    site_body: tuple[int, ...]
    joint_coordinate_axis: tuple[int, ...] = ()
    joint_at_body_origin: tuple[bool, ...] = ()
    body_quat_identity: tuple[bool, ...] = ()
    body_iquat_identity: tuple[bool, ...] = ()
    sums: str = "reduce"

    def __post_init__(self):
        validate.choice("sums", self.sums, SMALL_SUMS)


def unsupported(mj_model) -> list[str]:
    """What ``mj_model`` has that :func:`euler_step` does not model (empty: supported)."""
    import mujoco

    m = mj_model
    why = []
    if m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        why.append(f"opt.integrator: must be Euler, got {mujoco.mjtIntegrator(m.opt.integrator).name}")
    if m.njnt and not np.all(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE):
        why.append("jnt_type: only hinge joints are supported (spec.joint_type 'ball' is not)")
    parents = np.asarray(m.body_parentid[1:])
    if not np.array_equal(parents, np.arange(m.nbody - 1)):
        why.append("body_parentid: the bodies must form one serial chain")
    if np.any(m.jnt_limited):
        why.append("jnt_limited: joint limits are not supported")
    if m.neq or m.ntendon:
        why.append("equality constraints / tendons are not supported")
    if np.any(np.asarray(m.dof_frictionloss) != 0):
        why.append("dof_frictionloss: must be 0")
    if not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT) and m.ngeom and np.any(m.geom_contype | m.geom_conaffinity):
        why.append("contacts: must be disabled (flag contact='disable' or contype = conaffinity = 0)")
    if m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP:
        why.append("opt.disableflags: eulerdamp must stay enabled")
    if np.any(np.asarray(m.body_gravcomp) != 0):
        why.append("body_gravcomp: must be 0")
    if np.any(np.asarray(m.opt.wind) != 0) or m.opt.density != 0 or m.opt.viscosity != 0:
        why.append("opt.wind / density / viscosity: fluid forces are not supported")
    for a in range(m.nu):
        if (m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or m.actuator_dyntype[a] != mujoco.mjtDyn.mjDYN_NONE
                or m.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED or m.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_NONE
                or m.actuator_ctrllimited[a] or m.actuator_forcelimited[a]):
            why.append(f"actuator {a}: only unlimited joint motors (gear * ctrl) are supported")
    return why


def chain_structure(mj_model, sums: str = "reduce") -> ChainStructure:
    """:class:`ChainStructure` of ``mj_model`` with the small sums written as ``sums``; ``ValueError``
    naming every unsupported feature."""
    why = unsupported(mj_model)
    if why:
        raise ValueError("dynamics='chain' cannot step this model:\n  " + "\n  ".join(why))
    m = mj_model
    joints = [tuple(int(j) for j in np.flatnonzero(m.jnt_bodyid == b)) for b in range(m.nbody)]
    last, current = [], -1
    for b in range(m.nbody):
        if joints[b]:
            current = joints[b][-1]
        last.append(current if b > 0 else -1)
    return ChainStructure(
        nbody=int(m.nbody), nv=int(m.nv),
        joints_of_body=tuple(joints), last_dof_of_body=tuple(last),
        actuator_dof=tuple(int(m.jnt_dofadr[m.actuator_trnid[a, 0]]) for a in range(m.nu)),
        site_body=tuple(int(b) for b in m.site_bodyid),
        joint_coordinate_axis=tuple(_coordinate_axis(a) for a in np.asarray(m.jnt_axis)),
        joint_at_body_origin=tuple(bool(np.all(p == 0)) for p in np.asarray(m.jnt_pos)),
        body_quat_identity=tuple(bool(np.array_equal(q, [1, 0, 0, 0])) for q in np.asarray(m.body_quat)),
        body_iquat_identity=tuple(bool(np.array_equal(q, [1, 0, 0, 0])) for q in np.asarray(m.body_iquat)),
        sums=sums,
    )


def _coordinate_axis(axis) -> int:
    """0, 1 or 2 when ``axis`` is exactly that unit coordinate axis, else -1."""
    for i in range(3):
        if np.array_equal(axis, np.eye(3)[i]):
            return i
    return -1


# ------------------------------------------------------------------ small linear algebra (fusable)

@dataclasses.dataclass(frozen=True)
class _SmallOps:
    """Products of small vectors and matrices with their sums written as ``sums`` (:data:`SMALL_SUMS`)."""

    sums: str

    def contract(self, a, b, axis: int = -1):
        """``sum(a * b, axis)`` (broadcasting), as a reduce or as adds of slices."""
        if self.sums == "reduce":
            return jnp.sum(a * b, axis=axis)
        a, b = jnp.broadcast_arrays(a, b)
        ax = axis % a.ndim
        terms = [jax.lax.index_in_dim(a, i, ax, keepdims=False) * jax.lax.index_in_dim(b, i, ax, keepdims=False)
                 for i in range(a.shape[ax])]
        return functools.reduce(operator.add, terms)

    def mm(self, a, b):
        return self.contract(a[..., :, :, None], b[..., None, :, :], axis=-2)

    def mv(self, a, v):
        return self.contract(a, v[..., None, :], axis=-1)


def _cross(a, b):
    return jnp.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _skew(v):
    z = jnp.zeros_like(v[0])
    return jnp.stack([jnp.stack([z, -v[2], v[1]]), jnp.stack([v[2], z, -v[0]]), jnp.stack([-v[1], v[0], z])])


def _quat_to_mat(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ])


def _axis_angle(o: _SmallOps, axis, angle):
    """Rotation matrix about the unit ``axis`` by ``angle`` (Rodrigues)."""
    k = _skew(axis)
    return jnp.eye(3, dtype=angle.dtype) + jnp.sin(angle) * k + (1 - jnp.cos(angle)) * o.mm(k, k)


def _cross_motion(v, u):
    """Spatial motion cross product ``v x u`` ([angular; linear])."""
    return jnp.concatenate([_cross(v[:3], u[:3]), _cross(v[:3], u[3:]) + _cross(v[3:], u[:3])])


def _cross_force(v, f):
    """Spatial force cross product ``v x* f``."""
    return jnp.concatenate([_cross(v[:3], f[:3]) + _cross(v[3:], f[3:]), _cross(v[:3], f[3:])])


def _spatial_inertia(o: _SmallOps, mass, com, inertia_c):
    """6x6 inertia at the world origin of a body with ``mass``, world ``com`` and world inertia at the COM."""
    c = _skew(com)
    top = jnp.concatenate([inertia_c + mass * o.mm(c, c.T), mass * c], axis=1)
    bottom = jnp.concatenate([mass * c.T, mass * jnp.eye(3, dtype=mass.dtype)], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


# ------------------------------------------------------------------ the step

def kinematics(model, structure: ChainStructure, qpos):
    """Forward kinematics. Returns ``(axes, frames, inertias)``: each hinge's world motion axis
    [6] (per dof), each body's world ``(rotation [3, 3], position [3])`` and spatial inertia [6, 6]
    (per body; index 0, the world, is None)."""
    o = _SmallOps(structure.sums)
    rot = jnp.eye(3, dtype=qpos.dtype)
    pos = jnp.zeros(3, qpos.dtype)
    axes, frames, inertias = [None] * structure.nv, [None] * structure.nbody, [None] * structure.nbody
    # the structure's static frame facts skip products with known results (ChainStructure)
    axis_index = structure.joint_coordinate_axis or (-1,) * structure.nv
    at_origin = structure.joint_at_body_origin or (False,) * structure.nv
    quat_identity = structure.body_quat_identity or (False,) * structure.nbody
    iquat_identity = structure.body_iquat_identity or (False,) * structure.nbody
    for b in range(1, structure.nbody):
        pos = pos + o.mv(rot, model.body_pos[b])
        if not quat_identity[b]:
            rot = o.mm(rot, _quat_to_mat(model.body_quat[b]))
        for j in structure.joints_of_body[b]:
            anchor = pos if at_origin[j] else pos + o.mv(rot, model.jnt_pos[j])
            i = axis_index[j]
            axis = rot[:, i] if i >= 0 else o.mv(rot, model.jnt_axis[j])
            axes[j] = jnp.concatenate([axis, _cross(anchor, axis)])
            # kept a full 3x3 product: written as column updates (half the flops) it ran slower on a CPU,
            # the slices and stacks letting XLA fuse the whole chain of frames into one deep expression
            rot = o.mm(rot, _axis_angle(o, model.jnt_axis[j], qpos[j]))
            pos = anchor if at_origin[j] else anchor - o.mv(rot, model.jnt_pos[j])
        frames[b] = (rot, pos)
        com = pos + o.mv(rot, model.body_ipos[b])
        r_i = rot if iquat_identity[b] else o.mm(rot, _quat_to_mat(model.body_iquat[b]))
        inertia_c = o.mm(r_i * model.body_inertia[b][None, :], r_i.T)
        inertias[b] = _spatial_inertia(o, model.body_mass[b], com, inertia_c)
    return axes, frames, inertias


def articulated_body(model, structure: ChainStructure, qpos, qvel, ctrl, h):
    """The articulated-body algorithm with joint damping implicit over a step ``h`` (0: MuJoCo's
    ``mj_forward`` accelerations). Returns a dict: ``qacc`` [nv], per dof ``link_vel`` and
    ``link_acc`` (spatial, gravity included as an upward world acceleration), ``art_inertia``
    and ``art_bias`` (each link's articulated inertia [6, 6] and bias force [6]), and the
    kinematics' ``axes``, ``frames`` and ``inertias``."""
    o = _SmallOps(structure.sums)
    nv = structure.nv
    axes, frames, body_inertia = kinematics(model, structure, qpos)
    dt = qpos.dtype
    link_inertia = [None] * nv  # None: a link that carries no body (a hinge2 body's first hinge)
    for b in range(1, structure.nbody):
        k = structure.last_dof_of_body[b]
        if k >= 0:  # a body with no joint of its own rides on its parent's last hinge
            link_inertia[k] = body_inertia[b] if link_inertia[k] is None else link_inertia[k] + body_inertia[b]

    damping = model.dof_damping
    force = -model.jnt_stiffness * (qpos - model.qpos_spring) - damping * qvel
    for a, k in enumerate(structure.actuator_dof):
        force = force.at[k].add(model.actuator_gear[a, 0] * ctrl[a])

    # outward: velocities and velocity-product accelerations
    v = jnp.zeros(6, dt)
    vels, bias_acc = [], []
    for k in range(nv):
        sqd = axes[k] * qvel[k]
        bias_acc.append(_cross_motion(v, sqd))
        v = v + sqd
        vels.append(v)
    # inward: articulated inertias and bias forces
    u_vec, pivot, u_scalar = [None] * nv, [None] * nv, [None] * nv
    art_inertia, art_bias = [None] * nv, [None] * nv
    ia_child = jnp.zeros((6, 6), dt)
    pa_child = jnp.zeros(6, dt)
    for k in reversed(range(nv)):
        if link_inertia[k] is None:
            ia, pa = ia_child, pa_child
        else:
            ia = link_inertia[k] + ia_child
            pa = _cross_force(vels[k], o.mv(link_inertia[k], vels[k])) + pa_child
        u = o.mv(ia, axes[k])
        d = o.contract(axes[k], u) + model.dof_armature[k] + h * damping[k]
        us = force[k] - o.contract(axes[k], pa)
        u_vec[k], pivot[k], u_scalar[k] = u, d, us
        art_inertia[k], art_bias[k] = ia, pa
        ia_child = ia - u[:, None] * u[None, :] / d
        pa_child = pa + o.mv(ia_child, bias_acc[k]) + u * (us / d)
    # outward: accelerations (gravity as an upward acceleration of the world)
    a = jnp.concatenate([jnp.zeros(3, dt), -model.opt.gravity])
    qacc, accs = [], []
    for k in range(nv):
        a = a + bias_acc[k]
        qdd = (u_scalar[k] - o.contract(u_vec[k], a)) / pivot[k]
        a = a + axes[k] * qdd
        qacc.append(qdd)
        accs.append(a)
    return dict(qacc=jnp.stack(qacc), link_vel=vels, link_acc=accs, axes=axes, frames=frames,
                inertias=body_inertia, art_inertia=art_inertia, art_bias=art_bias)


def accelerations(model, structure: ChainStructure, qpos, qvel, ctrl, h):
    """Joint accelerations of MuJoCo's Euler step (damping implicit with step ``h``) [nv]."""
    return articulated_body(model, structure, qpos, qvel, ctrl, h)["qacc"]


def euler_step(model, structure: ChainStructure, qpos, qvel, ctrl, time):
    """One MuJoCo Euler step of a hinge chain: ``(qpos, qvel, time)`` after ``model.opt.timestep``."""
    h = model.opt.timestep
    qacc = accelerations(model, structure, qpos, qvel, ctrl, h)
    qvel = qvel + h * qacc
    return qpos + h * qvel, qvel, time + h


# ------------------------------------------------------------------ sensors

def site_sensors(model, structure: ChainStructure, qpos, qvel, ctrl, site_ids):
    """MuJoCo's ``force``, ``torque``, ``framepos`` and ``framelinvel`` sensors at sites.

    As ``mj_forward`` + ``mj_rnePostConstraint`` compute them: the interaction
    force that a site's body receives from its parent (the sum over the
    subtree of ``I a + v x* I v``, gravity included, accelerations without
    implicit damping), as force and torque about the site in the site frame;
    the site's world position and linear velocity. Returns a dict of
    ``force``, ``torque``, ``pos``, ``linvel``, each [len(site_ids), 3].
    For a body with a hinge of its own that subtree sum is the force across its
    first hinge, ``I^A a + p^A`` of that link in the ABA's sweeps, so only a body
    welded to its parent sums the subtree body by body.
    """
    o = _SmallOps(structure.sums)
    r = articulated_body(model, structure, qpos, qvel, ctrl, 0.0)
    dt = qpos.dtype
    zero6 = jnp.zeros(6, dt)
    world_acc = jnp.concatenate([jnp.zeros(3, dt), -model.opt.gravity])

    def body_motion(b):
        k = structure.last_dof_of_body[b]
        return (r["link_vel"][k], r["link_acc"][k]) if k >= 0 else (zero6, world_acc)

    subtree = {}  # body -> its force, each traced once (a body often carries several sites)

    def subtree_force(b):
        """The force body b receives from its parent: what its subtree (a serial chain: bodies
        b .. nbody-1) needs to move as it does."""
        if b not in subtree:
            joints = structure.joints_of_body[b]
            if joints:
                # the force across b's first hinge, straight from the ABA: f = I^A a + p^A of that link
                k = joints[0]
                subtree[b] = o.mv(r["art_inertia"][k], r["link_acc"][k]) + r["art_bias"][k]
            else:
                # a body welded to its parent shares the parent's link: sum its subtree body by body
                acc = zero6
                for c in reversed(range(b, structure.nbody)):
                    v, a = body_motion(c)
                    inertia = r["inertias"][c]
                    acc = acc + o.mv(inertia, a) + _cross_force(v, o.mv(inertia, v))
                subtree[b] = acc
        return subtree[b]

    out = {"force": [], "torque": [], "pos": [], "linvel": []}
    for s in site_ids:
        b = structure.site_body[s]
        rot_b, pos_b = r["frames"][b]
        pos = pos_b + o.mv(rot_b, model.site_pos[s])
        rot = o.mm(rot_b, _quat_to_mat(model.site_quat[s]))
        f = subtree_force(b)
        v = body_motion(b)[0]
        out["force"].append(o.mv(rot.T, f[3:]))
        out["torque"].append(o.mv(rot.T, f[:3] - _cross(pos, f[3:])))
        out["pos"].append(pos)
        out["linvel"].append(v[3:] + _cross(v[:3], pos))
    return {k: jnp.stack(v) for k, v in out.items()}
