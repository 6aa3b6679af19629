"""The whole control step of a hinge-chain arm (every physics substep and the servo) as one kernel.

Why: the chain step (:mod:`flexjax.plants.chain_dynamics`) is straight-line
code per substep, but under ``vmap`` on a GPU XLA still splits one substep into
well over a hundred small kernels that pass their intermediates through GPU
memory; the step is bound by launches, not arithmetic. Here one environment is
one lane of a Pallas kernel (``jax.experimental.pallas``, the Triton lowering
on a GPU): a program loads its block of environments' state and params once,
runs every substep of the control period in a ``fori_loop`` with the state in
registers, and writes the result once.

The physics is the chain step's, written out scalar by scalar: each quantity
is either a Python float (a number the model's static structure fixes: joint
axes and anchors, body orientations, the step) or one array of lanes, and
products and sums with known zeros and ones are folded away while the code is
traced (:func:`_mul`, :func:`_add`). The same scalar program runs three ways
(``backend``):

  * ``"pallas"``: a Pallas kernel, Triton on a GPU (``interpret=False``);
  * ``"interpret"``: the same kernel in Pallas' interpret mode (any backend;
    how the CPU tests run the kernel);
  * ``"xla"``: the scalar program as ordinary JAX ops on the env batch (no
    Pallas): one while loop over the substeps whose body XLA may fuse; the
    default off a GPU. Plain JAX, so ``jax.grad`` traces through it, but XLA's
    CPU compile of the 22-hinge arm's step is far slower than the chain
    step's: off a GPU the chain step stays the one to use; this backend is the
    tests' second reference and the route to try where Pallas does not lower.

Two program shapes (:data:`PROGRAMS`): ``"looped"`` (default) loops over the
chain's elements and hinges, reading per-hinge constants from tables, so the
Triton module is the same size for any chain and compiles in seconds;
``"unrolled"`` is one straight-line program per substep, which Triton does not
compile in minutes at 22 hinges. ``dynamics="fused"`` is asked for explicitly
and never chosen by ``"auto"`` (docs/design.md, "The fused kernel").

What a kernel call computes is the plant's chain-step control period exactly
(``ArmPlant.step`` with ``dynamics="chain"``): the servo (``"target"``: PI on
the motor angle with velocity feedback, clipped, conditional-integration
anti-windup; ``"torque"``: the clipped action held) evaluated every substep,
then MuJoCo's Euler step (joint damping implicit). Its numbers come from the
traced ``mjx.Model`` and the params (:func:`pack_params`), so each env may carry
its own: per-env params (domain randomisation) are one more batched input.

Derivatives: for the kernel backends a ``custom_jvp`` runs a tangent kernel
whose body is ``jax.jvp`` of the same scalar program (primal and tangent in one
pass), so ``jax.jvp``, ``jax.jacfwd`` and forward-mode gradients run on the
fused step. Reverse mode cannot transpose a kernel: ``jax.grad`` through a
``"pallas"`` / ``"interpret"`` step raises; use the chain step for it.

Batching: the kernel functions are ``custom_vmap``'d, so the ``vmap`` over
environments (and any further ``vmap``, e.g. over tangent directions) lands on
the kernel's lanes, not on a grid of one-env programs; params (or their tangent)
that no vmap batched (one shared arm) are read by every program from one block,
and ones that only an outer vmap batched (e.g. ``jacfwd`` of a batch that shares
one arm: a params tangent per direction, the same for every env) are spread over
the lanes of the envs inside it.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import validate
from flexjax.plants.chain_dynamics import ChainStructure

BACKENDS = ("auto", "pallas", "interpret", "xla")
ACTION_MODES = ("torque", "target")
PROGRAMS = ("unrolled", "looped")


@dataclasses.dataclass(frozen=True)
class FusedStructure:
    """Static facts of the fused control step (from :func:`fused_structure`).

    ``chain``: the chain's structure; ``jnt_axis`` / ``jnt_pos`` / ``body_quat`` /
    ``body_iquat``: the model's frame numbers (structure, as in
    :class:`~flexjax.plants.chain_dynamics.ChainStructure`: they are constants
    of the kernel); ``timestep`` the physics step, ``substeps`` per control
    step; ``action_mode``; ``motor_qpos`` / ``motor_dofs``: where the servo reads
    each motor's angle and rate; ``param_sizes``: the packed params' fields
    (:data:`PARAM_FIELDS`) and their sizes.
    """

    chain: ChainStructure
    jnt_axis: tuple
    jnt_pos: tuple
    body_quat: tuple
    body_iquat: tuple
    timestep: float
    substeps: int
    action_mode: str
    motor_qpos: tuple[int, ...]
    motor_dofs: tuple[int, ...]
    program: str = "looped"

    def __post_init__(self):
        validate.choice("program", self.program, PROGRAMS)

    @property
    def nv(self) -> int:
        return self.chain.nv

    @property
    def nu(self) -> int:
        return len(self.chain.actuator_dof)

    @property
    def param_sizes(self) -> dict[str, int]:
        nb, nv, nu = self.chain.nbody - 1, self.nv, self.nu
        return dict(body_pos=3 * nb, body_ipos=3 * nb, body_mass=nb, body_inertia=3 * nb, jnt_stiffness=nv,
                    qpos_spring=nv, dof_damping=nv, dof_armature=nv, actuator_gear=nu, gravity=3,
                    servo_kp=nu, servo_ki=nu, servo_kd=nu, torque_limit=nu)

    @property
    def n_params(self) -> int:
        return sum(self.param_sizes.values())

    @property
    def n_state(self) -> int:
        return 2 * self.nv + 2 * self.nu + 1


PARAM_FIELDS = ("body_pos", "body_ipos", "body_mass", "body_inertia", "jnt_stiffness", "qpos_spring", "dof_damping",
                "dof_armature", "actuator_gear", "gravity", "servo_kp", "servo_ki", "servo_kd", "torque_limit")


def _floats(a) -> tuple:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(a, np.float64))


def fused_structure(mj_model, chain: ChainStructure, substeps: int, action_mode: str,
                    motor_qpos, motor_dofs, program: str = "looped") -> FusedStructure:
    """:class:`FusedStructure` of a model the chain step supports (``chain``: its structure);
    ``program``: the kernel's program shape (:data:`PROGRAMS`)."""
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
    if chain.nv != mj_model.nq:
        raise ValueError("fused dynamics: hinge chains only (nq == nv)")
    return FusedStructure(
        chain=chain, jnt_axis=_floats(mj_model.jnt_axis), jnt_pos=_floats(mj_model.jnt_pos),
        body_quat=_floats(mj_model.body_quat), body_iquat=_floats(mj_model.body_iquat),
        timestep=float(mj_model.opt.timestep), substeps=int(substeps), action_mode=action_mode,
        motor_qpos=tuple(int(i) for i in motor_qpos), motor_dofs=tuple(int(i) for i in motor_dofs),
        program=program)


def pack_params(fs: FusedStructure, model, servo_kp, servo_ki, servo_kd, torque_limit):
    """The kernel's params vector [n_params] from the (traced) ``mjx.Model`` and the servo's gains."""
    fields = dict(
        body_pos=model.body_pos[1:], body_ipos=model.body_ipos[1:], body_mass=model.body_mass[1:],
        body_inertia=model.body_inertia[1:], jnt_stiffness=model.jnt_stiffness, qpos_spring=model.qpos_spring,
        dof_damping=model.dof_damping, dof_armature=model.dof_armature, actuator_gear=model.actuator_gear[:, 0],
        gravity=model.opt.gravity, servo_kp=servo_kp, servo_ki=servo_ki, servo_kd=servo_kd, torque_limit=torque_limit)
    dtype = jnp.result_type(model.body_mass)
    parts = [jnp.broadcast_to(jnp.asarray(fields[k], dtype), (n,)) if np.ndim(fields[k]) == 0
             else jnp.asarray(fields[k], dtype).reshape(-1) for k, n in fs.param_sizes.items()]
    for k, p in zip(fs.param_sizes, parts):
        if p.shape != (fs.param_sizes[k],):
            raise ValueError(f"pack_params: {k} has {p.shape[0]} numbers, the structure {fs.param_sizes[k]}")
    return jnp.concatenate(parts)


def pack_state(qpos, qvel, ctrl, servo_integral, time):
    """State vector [n_state]: ``qpos, qvel, ctrl, servo_integral, time``."""
    return jnp.concatenate([qpos, qvel, ctrl, servo_integral, jnp.reshape(time, (1,))])


def unpack_state(fs: FusedStructure, s):
    """``(qpos, qvel, ctrl, servo_integral, time)`` of a state vector."""
    nv, nu = fs.nv, fs.nu
    return s[..., :nv], s[..., nv:2 * nv], s[..., 2 * nv:2 * nv + nu], s[..., 2 * nv + nu:2 * nv + 2 * nu], s[..., -1]


# ------------------------------------------------------------------ scalars with constant folding

def _const(x) -> bool:
    return isinstance(x, (int, float))


def _add(a, b):
    if _const(a) and a == 0:
        return b
    if _const(b) and b == 0:
        return a
    return a + b


def _neg(a):
    return -a


def _sub(a, b):
    if _const(b) and b == 0:
        return a
    if _const(a) and a == 0:
        return _neg(b)
    return a - b


def _mul(a, b):
    for x, y in ((a, b), (b, a)):
        if _const(x):
            if x == 0:
                return 0.0
            if x == 1:
                return y
            if x == -1:
                return _neg(y)
    return a * b


def _sum(terms):
    return functools.reduce(_add, terms, 0.0)


def _dot(xs, ys):
    return _sum([_mul(x, y) for x, y in zip(xs, ys)])


def _mv(m, v):
    return [_dot(row, v) for row in m]


def _mm(a, b):
    n, k, p = len(a), len(b), len(b[0])
    return [[_dot(a[i], [b[r][j] for r in range(k)]) for j in range(p)] for i in range(n)]


def _transpose(m):
    return [list(c) for c in zip(*m)]


def _cross(a, b):
    return [_sub(_mul(a[1], b[2]), _mul(a[2], b[1])), _sub(_mul(a[2], b[0]), _mul(a[0], b[2])),
            _sub(_mul(a[0], b[1]), _mul(a[1], b[0]))]


def _vadd(a, b):
    return [_add(x, y) for x, y in zip(a, b)]


def _scale(v, s):
    return [_mul(x, s) for x in v]


def _cross_motion(v, u):
    return _cross(v[:3], u[:3]) + _vadd(_cross(v[:3], u[3:]), _cross(v[3:], u[:3]))


def _cross_force(v, f):
    return _vadd(_cross(v[:3], f[:3]), _cross(v[3:], f[3:])) + _cross(v[:3], f[3:])


def _sym(entry, n=6):
    """A symmetric n x n matrix whose (i, j), i <= j, is ``entry(i, j)``, each traced once."""
    m = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i, n):
            m[i][j] = m[j][i] = entry(i, j)
    return m


def _skew(v):
    return [[0.0, _neg(v[2]), v[1]], [v[2], 0.0, _neg(v[0])], [_neg(v[1]), v[0], 0.0]]


def _quat_to_mat(q):
    w, x, y, z = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


_IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)


# ------------------------------------------------------------------ the scalar program

def _unpack_params(fs: FusedStructure, p):
    out, i = {}, 0
    for k, n in fs.param_sizes.items():
        out[k] = p[i:i + n]
        i += n
    nb = fs.chain.nbody - 1
    for k in ("body_pos", "body_ipos", "body_inertia"):
        out[k] = [None] + [out[k][3 * b:3 * b + 3] for b in range(nb)]  # index by body id
    out["body_mass"] = [None] + list(out["body_mass"])
    return out


def accelerations(fs: FusedStructure, prm, qpos, qvel, ctrl):
    """Joint accelerations [nv] (list) of MuJoCo's Euler step, as the chain step's
    ``accelerations`` with ``h = timestep``: kinematics, then the articulated-body sweeps."""
    st = fs.chain
    nv, h = st.nv, fs.timestep
    # kinematics (chain_dynamics.kinematics, with the frame numbers as constants)
    rot = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    pos = [0.0, 0.0, 0.0]
    axes, body_inertia = [None] * nv, [None] * st.nbody
    for b in range(1, st.nbody):
        pos = _vadd(pos, _mv(rot, prm["body_pos"][b]))
        if tuple(fs.body_quat[b]) != _IDENTITY_QUAT:
            rot = _mm(rot, _quat_to_mat(fs.body_quat[b]))
        for j in st.joints_of_body[b]:
            jp = list(fs.jnt_pos[j])
            anchor = _vadd(pos, _mv(rot, jp))
            axis = _mv(rot, list(fs.jnt_axis[j]))
            axes[j] = axis + _cross(anchor, axis)
            k = _skew(list(fs.jnt_axis[j]))
            kk = _mm(k, k)
            s, c1 = jnp.sin(qpos[j]), 1 - jnp.cos(qpos[j])
            r = [[_add(_add(1.0 if i == n else 0.0, _mul(k[i][n], s)), _mul(kk[i][n], c1)) for n in range(3)]
                 for i in range(3)]
            rot = _mm(rot, r)
            pos = [_sub(a, x) for a, x in zip(anchor, _mv(rot, jp))]
        com = _vadd(pos, _mv(rot, prm["body_ipos"][b]))
        r_i = rot if tuple(fs.body_iquat[b]) == _IDENTITY_QUAT else _mm(rot, _quat_to_mat(fs.body_iquat[b]))
        diag = prm["body_inertia"][b]
        ic = _sym(lambda i, n: _sum([_mul(_mul(r_i[i][c], diag[c]), r_i[n][c]) for c in range(3)]), 3)
        m = prm["body_mass"][b]
        cs = _skew(com)
        cct = _mm(cs, _transpose(cs))
        top_left = [[_add(ic[i][n], _mul(m, cct[i][n])) for n in range(3)] for i in range(3)]
        mc = [[_mul(m, x) for x in row] for row in cs]
        full = [top_left[i] + mc[i] for i in range(3)] + \
               [[mc[n][i] for n in range(3)] + [m if i == n else 0.0 for n in range(3)] for i in range(3)]
        body_inertia[b] = full
    link_inertia = [None] * nv
    for b in range(1, st.nbody):
        k = st.last_dof_of_body[b]
        if k >= 0:
            li = body_inertia[b]
            link_inertia[k] = li if link_inertia[k] is None else [[_add(x, y) for x, y in zip(r1, r2)]
                                                                  for r1, r2 in zip(link_inertia[k], li)]

    damping, armature = prm["dof_damping"], prm["dof_armature"]
    force = [_sub(_neg(_mul(prm["jnt_stiffness"][k], _sub(qpos[k], prm["qpos_spring"][k]))),
                  _mul(damping[k], qvel[k])) for k in range(nv)]
    for a, k in enumerate(st.actuator_dof):
        force[k] = _add(force[k], _mul(prm["actuator_gear"][a], ctrl[a]))

    # outward: velocities and velocity-product accelerations
    v = [0.0] * 6
    vels, bias_acc = [], []
    for k in range(nv):
        sqd = _scale(axes[k], qvel[k])
        bias_acc.append(_cross_motion(v, sqd))
        v = _vadd(v, sqd)
        vels.append(v)
    # inward: articulated inertias and bias forces
    u_vec, pivot, u_scalar = [None] * nv, [None] * nv, [None] * nv  # pivot: 1 / D
    ia_child = [[0.0] * 6 for _ in range(6)]
    pa_child = [0.0] * 6
    for k in reversed(range(nv)):
        if link_inertia[k] is None:
            ia, pa = ia_child, pa_child
        else:
            li = link_inertia[k]
            ia = _sym(lambda i, n: _add(li[i][n], ia_child[i][n]))
            pa = _vadd(_cross_force(vels[k], _mv(li, vels[k])), pa_child)
        u = _mv(ia, axes[k])
        d = _add(_add(_dot(axes[k], u), armature[k]), _mul(h, damping[k]))
        us = _sub(force[k], _dot(axes[k], pa))
        inv_d = 1.0 / d  # one division per link (a GPU divides in a subroutine); the rest multiplies
        u_vec[k], pivot[k], u_scalar[k] = u, inv_d, us
        ud = [_mul(x, inv_d) for x in u]
        ia_child = _sym(lambda i, n: _sub(ia[i][n], _mul(u[i], ud[n])))
        pa_child = _vadd(_vadd(pa, _mv(ia_child, bias_acc[k])), _scale(u, us * inv_d))
    # outward: accelerations (gravity as an upward acceleration of the world)
    acc = [0.0, 0.0, 0.0] + [_neg(g) for g in prm["gravity"]]
    qacc = []
    for k in range(nv):
        acc = _vadd(acc, bias_acc[k])
        qdd = _sub(u_scalar[k], _dot(u_vec[k], acc)) * pivot[k]
        acc = _vadd(acc, _scale(axes[k], qdd))
        qacc.append(qdd)
    return qacc


def _clip(x, lo, hi):
    return jnp.minimum(jnp.maximum(x, lo), hi)


def control_step_rows(fs: FusedStructure, p, s, a):
    """One control step on lists of scalars (each a Python float or an array of lanes):
    params ``p`` [n_params], state ``s`` [n_state] (:func:`pack_state`), action ``a`` [nu];
    returns the new state as a list. The body every backend runs."""
    prm = _unpack_params(fs, list(p))
    nv, nu, h = fs.nv, fs.nu, fs.timestep
    qpos, qvel = list(s[:nv]), list(s[nv:2 * nv])
    ctrl, integral, t = list(s[2 * nv:2 * nv + nu]), list(s[2 * nv + nu:2 * nv + 2 * nu]), s[2 * nv + 2 * nu]
    lim = prm["torque_limit"]
    kp, ki, kd = prm["servo_kp"], prm["servo_ki"], prm["servo_kd"]
    held = [_clip(a[i], -lim[i], lim[i]) for i in range(nu)] if fs.action_mode == "torque" else None

    def substep(_, carry):
        qpos, qvel, ctrl, integral, t = (list(carry[0]), list(carry[1]), list(carry[2]), list(carry[3]), carry[4])
        if held is not None:
            torque = held
        else:
            torque, new_int = [], []
            for i in range(nu):
                error = a[i] - qpos[fs.motor_qpos[i]]
                trial = integral[i] + error * h
                raw = kp[i] * error + ki[i] * trial - kd[i] * qvel[fs.motor_dofs[i]]
                torque.append(_clip(raw, -lim[i], lim[i]))
                new_int.append(jnp.where(jnp.abs(raw) > lim[i], integral[i], trial))
            integral = new_int
        qacc = accelerations(fs, prm, qpos, qvel, torque)
        qvel = [v + h * q for v, q in zip(qvel, qacc)]
        qpos = [q + h * v for q, v in zip(qpos, qvel)]
        like = qpos[0]
        return (tuple(qpos), tuple(qvel), tuple(jnp.broadcast_to(x, jnp.shape(like)).astype(like.dtype) for x in torque),
                tuple(integral), t + h)

    shape = jnp.shape(jnp.broadcast_arrays(*qpos, *qvel, *ctrl, *integral, t, *a, *[x for x in p if not _const(x)])[0])
    dtype = jnp.result_type(qpos[0])
    wide = lambda xs: tuple(jnp.broadcast_to(jnp.asarray(x, dtype), shape) for x in xs)  # noqa: E731
    carry = (wide(qpos), wide(qvel), wide(ctrl), wide(integral), jnp.broadcast_to(jnp.asarray(t, dtype), shape))
    qpos, qvel, ctrl, integral, t = jax.lax.fori_loop(0, fs.substeps, substep, carry)
    return [*qpos, *qvel, *ctrl, *integral, t]


# ------------------------------------------------------------------ the looped program

# The looped program keeps what its sweeps pass between them in per-program scratch rows (an extra
# kernel output no caller reads): per hinge j, the row j * _SCRATCH_WIDTH + offset of each field;
# hinge row nv is a sink for the writes of elements that are not hinges.
_SCRATCH = dict(axis=(0, 6), vel=(6, 6), bias=(12, 6), inertia=(18, 10), force=(28, 1), u=(29, 6), pivot=(35, 1),
                u_scalar=(36, 1))
_SCRATCH_WIDTH = 37
# element table columns (floats): frame rotation, joint anchor, joint axis, "enters a body", "adds to an
# inertia already written", inertia frame; hinge rows after the elements: "carries a link inertia"
_E_ROT, _E_JPOS, _E_AXIS, _E_BODY, _E_ADD, _E_IROT, _E_WIDTH = 0, 9, 12, 15, 16, 17, 32
# element table columns (ints): qpos row, scratch hinge row, body_pos param row, body index - 1, link row
_I_Q, _I_HINGE, _I_BODY_POS, _I_BODY, _I_LINK, _I_WIDTH = 0, 1, 2, 3, 4, 8


def _param_offsets(fs: FusedStructure) -> dict[str, int]:
    out, i = {}, 0
    for k, n in fs.param_sizes.items():
        out[k] = i
        i += n
    return out


def looped_tables(fs: FusedStructure):
    """The looped program's constant tables (numpy): ``(floats [n_elements + nv, 32], ints [n_elements, 8])``.

    The chain as a sequence of elements, for each body in order: one that enters the body (its
    ``body_pos`` and orientation), then one per hinge of the body (its anchor and axis); the body's
    inertia is added to its link after its last element (``last_dof_of_body``; bodies that do not
    move add to the sink row). A hinge element's frame rotation is the identity; an entering
    element's axis is zero, so its joint rotation is the identity whatever angle it reads."""
    st, nv = fs.chain, fs.nv
    off = _param_offsets(fs)
    floats, ints, written = [], [], set()
    eye = np.eye(3).reshape(-1)
    for b in range(1, st.nbody):
        items = [None] + list(st.joints_of_body[b])
        for n, j in enumerate(items):
            f, i = np.zeros(_E_WIDTH), np.zeros(_I_WIDTH, np.int64)
            if j is None:
                f[_E_ROT:_E_ROT + 9] = np.asarray(_quat_to_mat(fs.body_quat[b])).reshape(-1)
                f[_E_BODY] = 1.0
                i[_I_Q], i[_I_HINGE] = 0, nv
            else:
                f[_E_ROT:_E_ROT + 9] = eye
                f[_E_JPOS:_E_JPOS + 3] = fs.jnt_pos[j]
                f[_E_AXIS:_E_AXIS + 3] = fs.jnt_axis[j]
                i[_I_Q], i[_I_HINGE] = j, j
            i[_I_BODY_POS], i[_I_BODY] = off["body_pos"] + 3 * (b - 1), b - 1
            f[_E_IROT:_E_IROT + 9] = np.asarray(_quat_to_mat(fs.body_iquat[b])).reshape(-1)
            link = st.last_dof_of_body[b] if n == len(items) - 1 else -1
            if link >= 0:
                f[_E_ADD] = float(link in written)
                written.add(link)
                i[_I_LINK] = link
            else:
                i[_I_LINK] = nv
            floats.append(f)
            ints.append(i)
    hinges = np.zeros((nv, _E_WIDTH))
    hinges[sorted(written), 0] = 1.0
    return np.concatenate([np.stack(floats), hinges]), np.stack(ints).astype(np.int32)


class _Dual(tuple):
    """A (primal, tangent) pair of lane arrays in the tangent kernel's looped program."""

    __slots__ = ()

    def __new__(cls, p, t):
        return tuple.__new__(cls, (p, t))


jax.tree_util.register_pytree_node(_Dual, lambda d: (tuple(d), None), lambda _, c: _Dual(*c))


def _is_dual(x) -> bool:
    return isinstance(x, _Dual)


def _element_math(rot, pos, v, q, qd, t, ipos, mass, diag, stiff, q_spring, damp, inertia_old, e):
    """One element of the looped kinematics sweep (:func:`looped_tables`; ``e``: its float row).
    Returns the new ``(rot, pos, v)`` and the hinge's axis, velocity, bias acceleration, passive
    force and its link's inertia (``[I_o (xx, xy, xz, yy, yz, zz), m c, m]`` at the world origin)."""
    frame = [list(e[_E_ROT + 3 * r:_E_ROT + 3 * r + 3]) for r in range(3)]
    jp, axis = list(e[_E_JPOS:_E_JPOS + 3]), list(e[_E_AXIS:_E_AXIS + 3])
    irot = [list(e[_E_IROT + 3 * r:_E_IROT + 3 * r + 3]) for r in range(3)]
    pos = _vadd(pos, _mv(rot, [x * e[_E_BODY] for x in t]))
    rot = _mm(rot, frame)
    anchor = _vadd(pos, _mv(rot, jp))
    axis_w = _mv(rot, axis)
    ax6 = axis_w + _cross(anchor, axis_w)
    k = _skew(axis)
    kk = _mm(k, k)
    s, c1 = jnp.sin(q), 1 - jnp.cos(q)
    r = [[_add(_add(1.0 if i == n else 0.0, _mul(k[i][n], s)), _mul(kk[i][n], c1)) for n in range(3)]
         for i in range(3)]
    rot = _mm(rot, r)
    pos = [_sub(a, x) for a, x in zip(anchor, _mv(rot, jp))]
    sqd = _scale(ax6, qd)
    bias = _cross_motion(v, sqd)
    v = _vadd(v, sqd)
    force = -(stiff * (q - q_spring)) - damp * qd
    com = _vadd(pos, _mv(rot, ipos))
    r_i = _mm(rot, irot)
    ic = _sym(lambda i, n: _sum([_mul(_mul(r_i[i][c], diag[c]), r_i[n][c]) for c in range(3)]), 3)
    cc = _dot(com, com)
    upper = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    contrib = [ic[i][n] + mass * ((cc if i == n else 0.0) - com[i] * com[n]) for i, n in upper]
    contrib += [mass * x for x in com] + [mass]
    inertia = [c + jnp.where(e[_E_ADD] > 0, o, jnp.zeros_like(o)) for c, o in zip(contrib, inertia_old)]
    return (rot, pos, v), (ax6, v, bias, force, inertia)


def _spatial_of(li):
    """The 6 x 6 spatial inertia of its compact form ``[I_o (6), m c (3), m]``."""
    i00, i01, i02, i11, i12, i22, h0, h1, h2, m = li
    return [[i00, i01, i02, 0.0, -h2, h1], [i01, i11, i12, h2, 0.0, -h0], [i02, i12, i22, -h1, h0, 0.0],
            [0.0, h2, -h1, m, 0.0, 0.0], [-h2, 0.0, h0, 0.0, m, 0.0], [h1, -h0, 0.0, 0.0, 0.0, m]]


_UPPER6 = tuple((i, n) for i in range(6) for n in range(i, 6))


def _inward_math(ia_child, pa_child, ax, vel, bias, li, force, armature, damping, has_link, h):
    """One hinge of the looped inward sweep: the articulated inertia and bias force it passes to its
    parent, and its ``u``, ``1 / D`` and ``u_scalar``."""
    li = [jnp.where(has_link > 0, x, jnp.zeros_like(x)) for x in li]
    spatial = _spatial_of(li)
    child = [[None] * 6 for _ in range(6)]
    for (i, n), x in zip(_UPPER6, ia_child):
        child[i][n] = child[n][i] = x
    ia = _sym(lambda i, n: _add(spatial[i][n], child[i][n]))
    pa = _vadd(_cross_force(vel, _mv(spatial, vel)), pa_child)
    u = _mv(ia, ax)
    d = _add(_add(_dot(ax, u), armature), _mul(h, damping))
    us = _sub(force, _dot(ax, pa))
    inv_d = 1.0 / d
    ud = [_mul(x, inv_d) for x in u]
    ia_next = _sym(lambda i, n: _sub(ia[i][n], _mul(u[i], ud[n])))
    pa_next = _vadd(_vadd(pa, _mv(ia_next, bias)), _scale(u, us * inv_d))
    return ([ia_next[i][n] for i, n in _UPPER6], pa_next), (u, inv_d, us)


def _outward_math(acc, bias, u, pivot, us, ax, qpos, qvel, h):
    acc = _vadd(acc, bias)
    qdd = _sub(us, _dot(u, acc)) * pivot
    acc = _vadd(acc, _scale(ax, qdd))
    qvel = qvel + h * qdd
    return acc, (qpos + h * qvel, qvel)


def _servo_math(fs: FusedStructure, prm, a, qpos_m, qvel_m, integral):
    """Torques and new integrals of the servo (:func:`control_step_rows`' substep), motor by motor."""
    h, lim = fs.timestep, prm["torque_limit"]
    if fs.action_mode == "torque":
        return [_clip(a[i], -lim[i], lim[i]) for i in range(fs.nu)], list(integral)
    torque, new_int = [], []
    for i in range(fs.nu):
        error = a[i] - qpos_m[i]
        trial = integral[i] + error * h
        raw = prm["servo_kp"][i] * error + prm["servo_ki"][i] * trial - prm["servo_kd"][i] * qvel_m[i]
        torque.append(_clip(raw, -lim[i], lim[i]))
        new_int.append(jnp.where(jnp.abs(raw) > lim[i], integral[i], trial))
    return torque, new_int


def _looped_kernel(fs: FusedStructure, dual: bool, blk: int, dtype, n_elements: int, scratch_rows: int):
    """The looped program as a Pallas kernel body: ``refs``: params, state, action (each followed by
    its tangent when ``dual``), the float and int tables, the output state (its tangent rows after
    the state's) and the scratch."""
    nv, nu, n_s, h = fs.nv, fs.nu, fs.n_state, fs.timestep
    off = _param_offsets(fs)
    st = fs.chain

    def kernel(*refs):
        if dual:
            p_ref, dp_ref, s_ref, ds_ref, a_ref, da_ref, ft_ref, it_ref, out_ref, scr_ref = refs
        else:
            (p_ref, s_ref, a_ref, ft_ref, it_ref, out_ref, scr_ref), dp_ref, ds_ref, da_ref = refs, None, None, None

        def lanes(x):
            return jnp.broadcast_to(jnp.asarray(x, dtype), (blk,))

        def read(ref, dref, row, t_off=0):
            return _Dual(ref[row, :], dref[row + t_off, :]) if dual else ref[row, :]

        def write(ref, row, x, t_off):
            if dual:
                ref[row, :] = lanes(x[0])
                ref[row + t_off, :] = lanes(x[1])
            else:
                ref[row, :] = lanes(x)

        prm_ = lambda row: read(p_ref, dp_ref, row)  # noqa: E731
        state = lambda row: read(out_ref, out_ref, row, n_s)  # noqa: E731
        set_state = lambda row, x: write(out_ref, row, x, n_s)  # noqa: E731
        scratch = lambda j, field, c=0: read(scr_ref, scr_ref, j * _SCRATCH_WIDTH + _SCRATCH[field][0] + c,  # noqa: E731
                                             scratch_rows)

        def set_scratch(j, field, xs):
            for c, x in enumerate(xs):
                write(scr_ref, j * _SCRATCH_WIDTH + _SCRATCH[field][0] + c, x, scratch_rows)

        def pure(fn, *args, const=()):
            """``fn(*args, *const)``; in the tangent kernel, its jvp on the duals among ``args``."""
            if not dual:
                return fn(*args, *const)
            prim = jax.tree_util.tree_map(lambda d: d[0] if _is_dual(d) else d, args, is_leaf=_is_dual)
            tang = jax.tree_util.tree_map(lambda d: d[1] if _is_dual(d) else jnp.zeros_like(d), args, is_leaf=_is_dual)
            out, dout = jax.jvp(lambda *x: fn(*x, *const), prim, tang)
            return jax.tree_util.tree_map(lambda x, dx: _Dual(lanes(x), lanes(dx)), out, dout)

        def const_lanes(x):
            return _Dual(lanes(x), lanes(0.0)) if dual else lanes(x)

        def fix(tree):  # loop carries keep one shape
            if dual:
                return jax.tree_util.tree_map(lambda d: _Dual(lanes(d[0]), lanes(d[1])), tree, is_leaf=_is_dual)
            return jax.tree_util.tree_map(lanes, tree)

        def copy_in(k, _):
            out_ref[k, :] = s_ref[k, :]
            if dual:
                out_ref[k + n_s, :] = ds_ref[k, :]
            return _

        jax.lax.fori_loop(0, n_s, copy_in, 0)
        servo_prm = {k: [prm_(off[k] + i) for i in range(fs.nu)]
                     for k in ("servo_kp", "servo_ki", "servo_kd", "torque_limit")}
        action = [read(a_ref, da_ref, i) for i in range(nu)]
        gear = [prm_(off["actuator_gear"] + i) for i in range(nu)]
        gravity = [prm_(off["gravity"] + i) for i in range(3)]
        n_el = n_elements

        def substep(_, carry):
            qpos_m = [state(r) for r in fs.motor_qpos]
            qvel_m = [state(nv + r) for r in fs.motor_dofs]
            integral = [state(2 * nv + nu + i) for i in range(nu)]
            torque, integral = pure(lambda *x: _servo_math(fs, *x), servo_prm, action, qpos_m, qvel_m, integral)

            def element(e, carry):
                fr = [ft_ref[e, c] for c in range(_E_IROT + 9)]
                q_row, j, bp_row, bi, link = (it_ref[e, c] for c in (_I_Q, _I_HINGE, _I_BODY_POS, _I_BODY, _I_LINK))
                args = (*carry, state(q_row), state(nv + q_row), [prm_(bp_row + c) for c in range(3)],
                        [prm_(off["body_ipos"] + 3 * bi + c) for c in range(3)], prm_(off["body_mass"] + bi),
                        [prm_(off["body_inertia"] + 3 * bi + c) for c in range(3)],
                        prm_(off["jnt_stiffness"] + q_row), prm_(off["qpos_spring"] + q_row),
                        prm_(off["dof_damping"] + q_row), [scratch(link, "inertia", c) for c in range(10)])
                carry, (ax6, vel, bias, force, inertia) = pure(_element_math, *args, const=(fr,))
                set_scratch(j, "axis", ax6)
                set_scratch(j, "vel", vel)
                set_scratch(j, "bias", bias)
                set_scratch(j, "force", [force])
                set_scratch(link, "inertia", inertia)
                return fix(carry)

            eye = [[const_lanes(1.0 if i == n else 0.0) for n in range(3)] for i in range(3)]
            zero3 = [const_lanes(0.0) for _ in range(3)]
            jax.lax.fori_loop(0, n_el, element, (eye, zero3, zero3 + zero3))
            for a, k in enumerate(st.actuator_dof):
                f = pure(lambda f, g, u: f + g * u, scratch(k, "force"), gear[a], torque[a])
                set_scratch(k, "force", [f])

            def inward(i, carry):
                k = nv - 1 - i
                args = (*carry, [scratch(k, "axis", c) for c in range(6)], [scratch(k, "vel", c) for c in range(6)],
                        [scratch(k, "bias", c) for c in range(6)], [scratch(k, "inertia", c) for c in range(10)],
                        scratch(k, "force"), prm_(off["dof_armature"] + k), prm_(off["dof_damping"] + k))
                carry, (u, pivot, us) = pure(_inward_math, *args, const=(ft_ref[n_el + k, 0], h))
                set_scratch(k, "u", u)
                set_scratch(k, "pivot", [pivot])
                set_scratch(k, "u_scalar", [us])
                return fix(carry)

            zero = const_lanes(0.0)
            jax.lax.fori_loop(0, nv, inward, ([zero] * 21, [zero] * 6))

            def outward(k, acc):
                args = (acc, [scratch(k, "bias", c) for c in range(6)], [scratch(k, "u", c) for c in range(6)],
                        scratch(k, "pivot"), scratch(k, "u_scalar"), [scratch(k, "axis", c) for c in range(6)],
                        state(k), state(nv + k))
                acc, (q, qd) = pure(_outward_math, *args, const=(h,))
                set_state(k, q)
                set_state(nv + k, qd)
                return fix(acc)

            acc0 = pure(lambda g: [0.0 * g[0]] * 3 + [-x for x in g], gravity)
            jax.lax.fori_loop(0, nv, outward, fix(acc0))
            for i in range(nu):
                set_state(2 * nv + i, torque[i])
                set_state(2 * nv + nu + i, integral[i])
            set_state(n_s - 1, pure(lambda t: t + h, state(n_s - 1)))
            return carry

        jax.lax.fori_loop(0, fs.substeps, substep, 0)

    return kernel


def _looped_call(fs: FusedStructure, inputs, shared, n_out, dtype, interpret, block, num_warps):
    """The looped program as a Pallas kernel over ``inputs`` (as :func:`_kernel_call`'s: params, state,
    action, each followed by its tangent in the tangent kernel, ``n_out == 2 * n_state``)."""
    from jax.experimental import pallas as pl

    dual = n_out == 2 * fs.n_state
    B = max(x.shape[1] for x, sh in zip(inputs, shared) if not sh)
    blk, num_warps, Bp = _block_layout(B, block, num_warps, envs_per_thread=2)
    ft, it = looped_tables(fs)
    n_el = it.shape[0]
    ft = np.pad(ft, ((0, _next_pow2(ft.shape[0]) - ft.shape[0]), (0, 0)))
    it = np.pad(it, ((0, _next_pow2(n_el) - n_el), (0, 0)))
    arrays, specs = [], []
    for x, sh in zip(inputs, shared):
        R = x.shape[0]
        if sh:
            x = jnp.broadcast_to(x[:, None], (R, blk))
            specs.append(pl.BlockSpec((R, blk), lambda i: (0, 0)))
        else:
            if Bp > B:
                x = jnp.pad(x, ((0, 0), (0, Bp - B)), mode="edge")
            specs.append(pl.BlockSpec((R, blk), lambda i: (0, i)))
        arrays.append(x)
    arrays += [jnp.asarray(ft, dtype), jnp.asarray(it)]
    specs += [pl.BlockSpec(ft.shape, lambda i: (0, 0)), pl.BlockSpec(it.shape, lambda i: (0, 0))]
    scratch_rows = (fs.nv + 1) * _SCRATCH_WIDTH
    n_scr = scratch_rows * (2 if dual else 1)
    kernel = _looped_kernel(fs, dual, blk, dtype, n_el, scratch_rows)
    kwargs = {}
    if not interpret:
        from jax.experimental.pallas import triton as plgpu

        kwargs["compiler_params"] = plgpu.CompilerParams(num_warps=num_warps, num_stages=1)
    out, _ = pl.pallas_call(
        kernel, out_shape=(jax.ShapeDtypeStruct((n_out, Bp), dtype), jax.ShapeDtypeStruct((n_scr, Bp), dtype)),
        grid=(Bp // blk,), in_specs=specs,
        out_specs=(pl.BlockSpec((n_out, blk), lambda i: (0, i)), pl.BlockSpec((n_scr, blk), lambda i: (0, i))),
        interpret=interpret, **kwargs)(*arrays)
    return out[:, :B]


# ------------------------------------------------------------------ backends

def _next_pow2(n: int) -> int:
    return 1 << max(0, math.ceil(math.log2(max(n, 1))))


def _block_layout(B: int, block, num_warps, envs_per_thread: int = 1):
    """``(envs per program, warps per program, padded batch)`` for a batch of ``B``. The looped
    program measured fastest with two envs per thread on an H100 (docs/design.md, "The fused kernel")."""
    if block is None:  # blocks of 128 lanes while that leaves two programs per multiprocessor (132 on an H100)
        block = next((b for b in (128, 64) if B >= 264 * b), 32)
    blk = min(block, _next_pow2(B))
    num_warps = num_warps or max(1, blk // (32 * envs_per_thread))
    return blk, num_warps, -(-B // blk) * blk


def _kernel_call(rows_fn, inputs, shared, n_out, dtype, interpret, block, num_warps):
    """Run ``rows_fn`` (lists of input rows -> list of output rows) as a Pallas kernel with one env
    per lane. ``inputs[i]``: [R_i, B] (batched) or [R_i] (``shared[i]``: the same for every env).
    Returns [n_out, B]."""
    from jax.experimental import pallas as pl

    B = max(x.shape[1] for x, sh in zip(inputs, shared) if not sh)
    blk, num_warps, Bp = _block_layout(B, block, num_warps)
    arrays, specs, rows = [], [], []
    for x, sh in zip(inputs, shared):
        R = x.shape[0]
        Rp = _next_pow2(R)
        rows.append(R)
        if sh:
            x = jnp.broadcast_to(jnp.pad(x, (0, Rp - R))[:, None], (Rp, blk))
            specs.append(pl.BlockSpec((Rp, blk), lambda i: (0, 0)))
        else:
            x = jnp.pad(x, ((0, Rp - R), (0, 0)))
            if Bp > B:
                x = jnp.pad(x, ((0, 0), (0, Bp - B)), mode="edge")
            specs.append(pl.BlockSpec((Rp, blk), lambda i: (0, i)))
        arrays.append(x)
    Rout = _next_pow2(n_out)

    def kernel(*refs):
        in_refs, out_ref = refs[:-1], refs[-1]
        loaded = [[ref[k, :] for k in range(R)] for ref, R in zip(in_refs, rows)]
        outs = rows_fn(*loaded)
        for k, v in enumerate(outs):
            out_ref[k, :] = jnp.broadcast_to(jnp.asarray(v, dtype), (blk,))
        for k in range(len(outs), Rout):
            out_ref[k, :] = jnp.zeros((blk,), dtype)

    kwargs = {}
    if not interpret:
        from jax.experimental.pallas import triton as plgpu

        kwargs["compiler_params"] = plgpu.CompilerParams(num_warps=num_warps, num_stages=1)
    out = pl.pallas_call(kernel, out_shape=jax.ShapeDtypeStruct((Rout, Bp), dtype), grid=(Bp // blk,),
                         in_specs=specs, out_specs=pl.BlockSpec((Rout, blk), lambda i: (0, i)),
                         interpret=interpret, **kwargs)(*arrays)
    return out[:n_out, :B]


def _lanes(x, lead):
    """[..., R] with leading dims ``lead`` -> [R, prod(lead)]."""
    n = int(np.prod(lead)) if lead else 1
    return jnp.reshape(x, (n, x.shape[-1])).T


def _param_lanes(p, lead):
    """A params input [*lead[:k], R] -> [R, prod(lead)]: the lanes of every env. Its leading dims are
    the outer ``k`` of the state's ``lead``: the vmaps under which it is the same for every env of the
    inner ones (e.g. a tangent per direction of a ``jacfwd`` that every env of the batch shares) left
    it without their axes (:func:`_fused_fn`'s batching rule)."""
    k = p.ndim - 1
    if tuple(p.shape[:-1]) != tuple(lead[:k]):
        raise ValueError(f"fused step: params of shape {p.shape} do not fit a batch of shape {lead}")
    p = jnp.reshape(p, p.shape[:-1] + (1,) * (len(lead) - k) + p.shape[-1:])
    return _lanes(jnp.broadcast_to(p, tuple(lead) + p.shape[-1:]), lead)


@functools.lru_cache(maxsize=None)
def _fused_fn(fs: FusedStructure, interpret: bool, block: int, num_warps: int):
    """``f(params, state, action) -> state``: the kernel, with its tangent kernel and batching."""
    from jax.custom_batching import custom_vmap

    def run(param_args, batched_args, rows_fn, n_out):
        lead = batched_args[0].shape[:-1]
        dtype = batched_args[0].dtype
        # each params input on its own: [R] is one block that every program reads (shared by all envs,
        # e.g. the params when only their tangent is batched), else one lane per env
        shared = [p.ndim == 1 for p in param_args]
        ins = [p if sh else _param_lanes(p, lead) for p, sh in zip(param_args, shared)]
        ins += [_lanes(x, lead) for x in batched_args]
        flags = shared + [False] * len(batched_args)
        if fs.program == "looped":
            out = _looped_call(fs, ins, flags, n_out, dtype, interpret, block, num_warps)
        else:
            out = _kernel_call(rows_fn, ins, flags, n_out, dtype, interpret, block, num_warps)
        return out.T.reshape(lead + (n_out,))

    def batching_rule(n_params_args, fn, primal_args=None):
        """``primal_args``: for the tangent kernel, the positions of the primal inputs: when none of
        them is batched (a vmap over tangent directions only, as in ``jacfwd``) the primal output is
        not batched either."""
        def rule(axis_size, in_batched, *args):
            # a params input that no vmap so far batched ([R]) stays one shared block, whatever the
            # others; the rest get this axis. So a params input's leading axes are always the outer
            # ones of the state's (the state and action always get it): :func:`_param_lanes`
            out = []
            for i, (b, x) in enumerate(zip(in_batched, args)):
                if not b and not (i < n_params_args and x.ndim == 1):
                    x = jnp.broadcast_to(x, (axis_size,) + x.shape)
                out.append(x)
            result = fn(*out)
            if primal_args is not None and not any(in_batched[i] for i in primal_args):
                return (result[0][0], result[1]), (False, True)
            return result, jax.tree_util.tree_map(lambda _: True, result)
        return rule

    n_s = fs.n_state

    @custom_vmap
    def primal(p, s, a):
        return run([p], [s, a], lambda pr, sr, ar: control_step_rows(fs, pr, sr, ar), n_s)

    primal.def_vmap(batching_rule(1, primal))

    def tangent_rows(pr, dpr, sr, dsr, ar, dar):
        out, dout = jax.jvp(lambda p, s, a: control_step_rows(fs, p, s, a), (pr, sr, ar), (dpr, dsr, dar))
        return list(out) + list(dout)

    @custom_vmap
    def tangent(p, dp, s, ds, a, da):
        both = run([p, dp], [s, ds, a, da], tangent_rows, 2 * n_s)
        return both[..., :n_s], both[..., n_s:]

    tangent.def_vmap(batching_rule(2, tangent, primal_args=(0, 2, 4)))

    @jax.custom_jvp
    def fused(p, s, a):
        return primal(p, s, a)

    @fused.defjvp
    def fused_jvp(primals, tangents):
        p, s, a = primals
        dp, ds, da = tangents
        return tangent(p, dp, s, ds, a, da)

    return fused


def resolve_backend(backend: str) -> str:
    """``"pallas"`` on a GPU and ``"xla"`` elsewhere for ``"auto"``; any other choice as it is."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend != "auto":
        return backend
    return "pallas" if jax.default_backend() == "gpu" else "xla"


def control_step(fs: FusedStructure, params, state, action, backend: str = "auto", block: int | None = None,
                 num_warps: int | None = None):
    """One control step: params [n_params] (:func:`pack_params`), state [n_state]
    (:func:`pack_state`), action [nu] -> the new state [n_state]. Written for one env; ``vmap``
    over envs (params batched or not) gives one kernel call over all of them. ``block``: envs per
    kernel program (a power of 2; None: 128, 64 or 32 by the batch), ``num_warps``: per program
    (None: one env per thread)."""
    backend = resolve_backend(backend)
    dtype = jnp.result_type(state)
    params, state, action = (jnp.asarray(x, dtype) for x in (params, state, action))
    if backend == "xla":
        out = control_step_rows(fs, [params[k] for k in range(fs.n_params)], [state[k] for k in range(fs.n_state)],
                                [action[k] for k in range(fs.nu)])
        return jnp.stack(out)
    return _fused_fn(fs, backend == "interpret", block, num_warps)(params, state, action)
