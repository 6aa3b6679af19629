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

Triton's compile of the 22-hinge kernel does not finish in minutes, where the
chain step compiles in seconds (docs/design.md, "The fused kernel is not the
default"): the kernel is exact but not usable at that size, so
``dynamics="fused"`` is asked for explicitly and never chosen by ``"auto"``.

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
the kernel's lanes, not on a grid of one-env programs; params that are not
batched (one shared arm) are read by every program from one block.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.plants.chain_dynamics import ChainStructure

BACKENDS = ("auto", "pallas", "interpret", "xla")
ACTION_MODES = ("torque", "target")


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
                    motor_qpos, motor_dofs) -> FusedStructure:
    """:class:`FusedStructure` of a model the chain step supports (``chain``: its structure)."""
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
    if chain.nv != mj_model.nq:
        raise ValueError("fused dynamics: hinge chains only (nq == nv)")
    return FusedStructure(
        chain=chain, jnt_axis=_floats(mj_model.jnt_axis), jnt_pos=_floats(mj_model.jnt_pos),
        body_quat=_floats(mj_model.body_quat), body_iquat=_floats(mj_model.body_iquat),
        timestep=float(mj_model.opt.timestep), substeps=int(substeps), action_mode=action_mode,
        motor_qpos=tuple(int(i) for i in motor_qpos), motor_dofs=tuple(int(i) for i in motor_dofs))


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


# ------------------------------------------------------------------ backends

def _next_pow2(n: int) -> int:
    return 1 << max(0, math.ceil(math.log2(max(n, 1))))


def _kernel_call(rows_fn, inputs, shared, n_out, dtype, interpret, block, num_warps):
    """Run ``rows_fn`` (lists of input rows -> list of output rows) as a Pallas kernel with one env
    per lane. ``inputs[i]``: [R_i, B] (batched) or [R_i] (``shared[i]``: the same for every env).
    Returns [n_out, B]."""
    from jax.experimental import pallas as pl

    B = max(x.shape[1] for x, sh in zip(inputs, shared) if not sh)
    if block is None:  # blocks of 128 lanes while that leaves two programs per multiprocessor (132 on an H100)
        block = next((b for b in (128, 64) if B >= 264 * b), 32)
    blk = min(block, _next_pow2(B))
    num_warps = num_warps or max(1, blk // 32)  # one env per thread
    Bp = -(-B // blk) * blk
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


@functools.lru_cache(maxsize=None)
def _fused_fn(fs: FusedStructure, interpret: bool, block: int, num_warps: int):
    """``f(params, state, action) -> state``: the kernel, with its tangent kernel and batching."""
    from jax.custom_batching import custom_vmap

    def run(param_args, batched_args, rows_fn, n_out):
        lead = batched_args[0].shape[:-1]
        shared_p = all(p.ndim == 1 for p in param_args)
        dtype = batched_args[0].dtype
        ins = [p if shared_p else _lanes(p, lead) for p in param_args] + [_lanes(x, lead) for x in batched_args]
        flags = [shared_p] * len(param_args) + [False] * len(batched_args)
        out = _kernel_call(rows_fn, ins, flags, n_out, dtype, interpret, block, num_warps)
        return out.T.reshape(lead + (n_out,))

    def batching_rule(n_params_args, fn, primal_args=None):
        """``primal_args``: for the tangent kernel, the positions of the primal inputs: when none of
        them is batched (a vmap over tangent directions only, as in ``jacfwd``) the primal output is
        not batched either."""
        def rule(axis_size, in_batched, *args):
            params_unbatched = all(not b and x.ndim == 1 for b, x in zip(in_batched[:n_params_args], args))
            out = []
            for i, (b, x) in enumerate(zip(in_batched, args)):
                if not b and not (i < n_params_args and params_unbatched):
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
