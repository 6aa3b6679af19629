"""Where every body, joint and site of the segment model sits, and its numbers.

Two halves:

* :class:`Layout` (static, from the spec alone): names and index ranges of the
  bodies, joints and dofs in MuJoCo's depth-first order.
* :func:`model_arrays` (traced, from spec + params): body masses, inertias,
  positions, joint stiffness and damping, armature, site positions. The MJCF
  writer prints these numbers, and the MJX plant writes them into the
  ``mjx.Model`` per env, so both always agree and every field is
  differentiable.

Body chain of link ``i`` with ``n`` segments of pitch l = L/n: a root stub
carrying the link's drive joints, ``n - 1`` pieces, a tip stub; segment body
``k >= 1`` starts at elastic joint ``k``. With the default uniform spring
layout the stubs are l/2 long, the pieces l, and joint ``k`` sits at
x = (k - 1/2) l; ``spec.spring_layout`` moves them (:mod:`flexjax.model.spring_layout`).
Extra masses: elbow motor at the tip of every link but the last, cube payload
on the last tip.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from flexjax.model.params import ArmParams, polar_moment, second_moments
from flexjax.model.spec import ArmSpec
from flexjax.model.spring_layout import body_lengths, spring_layout

_SPRING_AXES = {"hinge2": ("x", "y"), "hinge3": ("x", "y", "z"), "ball": ("ball",)}


@dataclasses.dataclass(frozen=True)
class JointInfo:
    name: str
    kind: str  # 'motor' | 'drive' | 'spring'
    axis: str  # 'x' | 'y' | 'z' | 'ball'
    link: int
    body: int  # body index (world = 0)
    index: int  # actuated-joint index for motor/drive, segment index for springs

    @property
    def ndof(self) -> int:
        """Degrees of freedom: 3 for a ball joint, 1 for a hinge (MuJoCo's rule)."""
        return 3 if self.axis == "ball" else 1

    @property
    def nqpos(self) -> int:
        """Position coordinates: a ball joint's quaternion has 4, a hinge's angle 1."""
        return 4 if self.axis == "ball" else 1


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static index structure of the MJCF model built from an :class:`ArmSpec`."""

    spec: ArmSpec
    bodies: tuple[str, ...]  # without world
    body_link: tuple[int, ...]
    body_seg: tuple[int, ...]  # 0 = root stub, n = tip stub
    joints: tuple[JointInfo, ...]

    @staticmethod
    def of(spec: ArmSpec) -> "Layout":
        bodies, body_link, body_seg, joints = [], [], [], []
        j_act = 0
        for i, n in enumerate(spec.segments):
            for k in range(n + 1):
                body_id = len(bodies) + 1
                bodies.append(f"link{i}_root" if k == 0 else (f"link{i}_tip" if k == n else f"link{i}_seg{k}"))
                body_link.append(i)
                body_seg.append(k)
                if k == 0 and not spec.clamped:
                    for axis in spec.joint_axes[i]:
                        joints.append(JointInfo(f"j{j_act}_motor", "motor", axis, i, body_id, j_act))
                        if spec.drive_compliance:
                            joints.append(JointInfo(f"j{j_act}_drive", "drive", axis, i, body_id, j_act))
                        j_act += 1
                elif k > 0:
                    for axis in _SPRING_AXES[spec.joint_type]:
                        joints.append(JointInfo(f"link{i}_s{k}_{axis}", "spring", axis, i, body_id, k))
        return Layout(spec, tuple(bodies), tuple(body_link), tuple(body_seg), tuple(joints))

    @property
    def nbody(self) -> int:
        return len(self.bodies) + 1

    def dof_counts(self) -> tuple[int, ...]:
        return tuple(j.ndof for j in self.joints)

    def dof_index(self, joint: int) -> int:
        return sum(self.dof_counts()[:joint])

    def qpos_index(self, joint: int) -> int:
        return sum(j.nqpos for j in self.joints[:joint])

    @property
    def nv(self) -> int:
        return sum(self.dof_counts())

    def motor_dofs(self) -> tuple[int, ...]:
        return tuple(self.dof_index(n) for n, j in enumerate(self.joints) if j.kind == "motor")

    def drive_dofs(self) -> tuple[int, ...]:
        return tuple(self.dof_index(n) for n, j in enumerate(self.joints) if j.kind == "drive")

    def motor_qpos(self) -> tuple[int, ...]:
        return tuple(self.qpos_index(n) for n, j in enumerate(self.joints) if j.kind == "motor")

    def drive_qpos(self) -> tuple[int, ...]:
        return tuple(self.qpos_index(n) for n, j in enumerate(self.joints) if j.kind == "drive")

    def root_body(self, link: int) -> int:
        return 1 + self.body_link.index(link)

    def tip_body(self, link: int) -> int:
        return self.nbody - 1 - self.body_link[::-1].index(link)


def _segment_inertia(shape: str, size, mass, length):
    """Diagonal inertia [3] of a uniform bar about its centre (z along the bar)."""
    wx, wy = size[0], size[1]
    if shape == "round":
        r2 = (wx / 2) ** 2
        transverse = mass * (3 * r2 + length**2) / 12
        return jnp.stack([transverse, transverse, mass * r2 / 2])
    return jnp.stack([mass * (wy**2 + length**2) / 12, mass * (wx**2 + length**2) / 12, mass * (wx**2 + wy**2) / 12])


def _combine(parts):
    """Lump bodies on the z axis: parts = [(mass, z_com, inertia[3]), ...]."""
    mass = sum(p[0] for p in parts)
    z = sum(p[0] * p[1] for p in parts) / mass
    inertia = sum(p[2] + p[0] * (p[1] - z) ** 2 * jnp.array([1.0, 1.0, 0.0]) for p in parts)
    return mass, z, inertia


def model_arrays(spec: ArmSpec, params: ArmParams, layout: Layout | None = None) -> dict:
    """MuJoCo model arrays implied by ``params`` (jnp; differentiable).

    Returns a dict with ``body_mass [nbody]``, ``body_inertia [nbody, 3]``,
    ``body_ipos [nbody, 3]``, ``body_pos [nbody, 3]``, ``jnt_stiffness [njnt]``,
    ``dof_damping [nv]``, ``dof_armature [nv]``, ``tip_site_z`` and
    ``gauge_site_z [nl]`` (m, in the tip / root body frames).
    """
    layout = layout or Layout.of(spec)
    inertia_area = second_moments(spec, params)
    polar = polar_moment(spec, params)
    masses, inertias, iposes, poses = [jnp.zeros(())], [jnp.zeros(3)], [jnp.zeros(3)], [jnp.zeros(3)]
    lengths = [body_lengths(spec.spring_layout, n) for n in spec.segments]  # units of the pitch L / n
    spring_factors = [spring_layout(spec.spring_layout, n)[1] for n in spec.segments]  # x E I / l
    for b, (i, k) in enumerate(zip(layout.body_link, layout.body_seg)):
        n = spec.segments[i]
        seg_len = params.link_length[i] / n
        body_len = seg_len * lengths[i][k]
        body_mass = params.link_mass[i] * body_len / params.link_length[i]
        parts = [(body_mass, body_len / 2, _segment_inertia(spec.sections[i], params.section_size[i], body_mass, body_len))]
        if k == n and i < spec.n_links - 1:
            parts.append((params.elbow_mass[i], body_len, jnp.zeros(3)))
        if k == n and i == spec.n_links - 1:
            tip_mass, h = params.tip_mass, params.tip_size
            parts.append((tip_mass, body_len + h / 2, tip_mass * h**2 / 6 * jnp.ones(3)))
        mass, z, inertia = _combine(parts)
        masses.append(mass)
        inertias.append(inertia)
        iposes.append(jnp.stack([0.0 * z, 0.0 * z, z]))
        if k == 0:  # at the end of the previous link's tip stub
            z_pos = 0.0 * seg_len if i == 0 else params.link_length[i - 1] / spec.segments[i - 1] * lengths[i - 1][-1]
        else:  # at the end of the parent body
            z_pos = seg_len * lengths[i][k - 1]
        poses.append(jnp.stack([0.0 * z_pos, 0.0 * z_pos, z_pos + 0.0 * seg_len]))

    stiffness, damping, armature = [], [], []
    for j in layout.joints:
        ndof = j.ndof
        if j.kind == "spring":
            i = j.link
            seg_len = params.link_length[i] / spec.segments[i]
            ei = params.youngs_modulus[i] * inertia_area[i]
            k_spring = float(spring_factors[i][j.index - 1]) * {
                "x": ei[0] / seg_len, "y": ei[1] / seg_len, "ball": ei[0] / seg_len,
                "z": params.shear_modulus[i] * polar[i] / seg_len,
            }[j.axis]
            stiffness.append(k_spring)
            damping += [params.structural_damping[i] * k_spring] * ndof
            armature += [0.0 * k_spring] * ndof
        elif j.kind == "motor":
            stiffness.append(0.0 * params.armature[j.index])
            damping.append(params.joint_damping[j.index])
            armature.append(params.armature[j.index])
        else:  # drive spring
            stiffness.append(params.drive_stiffness[j.index])
            damping.append(params.drive_damping[j.index])
            armature.append(0.0 * params.armature[j.index])

    tip_len = params.link_length[-1] / spec.segments[-1] * lengths[-1][-1]
    return dict(
        body_mass=jnp.stack(masses),
        body_inertia=jnp.stack(inertias),
        body_ipos=jnp.stack(iposes),
        body_pos=jnp.stack(poses),
        jnt_stiffness=jnp.stack(stiffness),
        dof_damping=jnp.stack(damping),
        dof_armature=jnp.stack(armature),
        tip_site_z=tip_len,
        gauge_site_z=params.strain_lever * jnp.ones(spec.n_links),
    )
