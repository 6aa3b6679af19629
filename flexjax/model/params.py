"""Traced parameters of a flexible arm, section properties and presets.

:class:`ArmParams` is a pytree of arrays: every field may be vmapped over
(domain randomisation: one tip mass per env) or differentiated (tuning,
identification). Shapes: ``nl`` links, ``nj`` actuated joints.

Presets (each returns ``(spec, params)``):

* :func:`sasaki_two_link` — the two-link three-joint laboratory arm (docs/physics.md).
  **Link-1 mass choice.** The paper's table gives 0.027 kg for link 1, but a
  solid stainless rod of 10 mm x 0.44 m weighs 0.276 kg (the link-2 entry,
  0.059 kg, *does* match a solid aluminium rod). We take the table's link-1
  entry to be a decimal slip and default to the solid-rod mass
  (``link1_mass="solid"``); ``link1_mass="paper"`` gives 0.027 kg.
* :func:`abduljabbar_one_link` — the modal beam (2.5 x 5 mm, 1 m) on a hub, as
  an MJX segment model (the hub's armature turns with the beam's root, so
  its analytic reference is the modal plant's ``formulation="coupled"`` in
  :mod:`flexjax.plants.modal`; the modal plant's default, ``"pinned"``, is the
  source's model, with the hub inertia in the rigid-body mode only).
* :func:`composite_one_link` — the composite link behind a compliant gearbox.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax._util import validate
from flexjax.model.spec import ArmSpec
from flexjax.model.spring_layout import body_lengths

STEEL_DENSITY = 8000.0  # kg/m^3, stainless 304
ALUMINIUM_DENSITY = 2700.0


@struct.dataclass
class ArmParams:
    """Numeric parameters of an arm (SI units). Shapes in brackets.

    Attributes:
      link_length: [nl] m.
      section_size: [nl, 2] m; round: [d, d]; rect: [width along x, width along y].
      youngs_modulus: [nl] Pa.
      shear_modulus: [nl] Pa (torsion springs of ``hinge3``).
      link_mass: [nl] kg, spread uniformly along the link.
      structural_damping: [nl] s; segment damper = structural_damping * stiffness
        (stiffness-proportional damping: modal ratio zeta_i = eta * omega_i / 2).
      tip_mass: [] kg, cube payload at the end of the last link.
      tip_size: [] m, cube side.
      elbow_mass: [nl-1] kg, point mass at the top of each link but the last
        (the next joint's motor housing).
      armature: [nj] kg m^2, rotor (+ drive) inertia reflected to the output.
      joint_damping: [nj] N m s/rad, motor-side joint damper.
      drive_stiffness: [nj] N m/rad, harmonic-drive spring (drive_compliance).
      drive_damping: [nj] N m s/rad, damper across the drive spring.
      torque_limit: [nj] N m, actuator saturation at the output.
      servo_kp, servo_ki, servo_kd: [nj] built-in PI(D) servo on the motor angle
        (N m/rad, N m/(rad s), N m s/rad).
      gravity: [3] m/s^2.
      strain_lever: [] m, lever arm of the paper's force-sensor strain
        eps = Fy * strain_lever / (Z E) (0.02 m).
    """

    link_length: jax.Array
    section_size: jax.Array
    youngs_modulus: jax.Array
    shear_modulus: jax.Array
    link_mass: jax.Array
    structural_damping: jax.Array
    tip_mass: jax.Array
    tip_size: jax.Array
    elbow_mass: jax.Array
    armature: jax.Array
    joint_damping: jax.Array
    drive_stiffness: jax.Array
    drive_damping: jax.Array
    torque_limit: jax.Array
    servo_kp: jax.Array
    servo_ki: jax.Array
    servo_kd: jax.Array
    gravity: jax.Array
    strain_lever: jax.Array


def make_params(**fields) -> ArmParams:
    """ArmParams from plain numbers/lists (converted to float arrays)."""
    return ArmParams(**{k: np.asarray(v, dtype=float) for k, v in fields.items()})


# --- section properties (work on numpy and jax arrays alike) -----------------

def second_moments(spec: ArmSpec, params: ArmParams):
    """Area moments of the link sections, [nl, 2] m^4.

    Column 0 is for deflection along y (bending about x, the pitch plane of
    Sasaki's arm); column 1 for deflection along x.
    """
    size = params.section_size
    wx, wy = size[..., 0], size[..., 1]
    rows = []
    for i, shape in enumerate(spec.sections):
        if shape == "round":
            d = wx[..., i]
            i_b = math.pi * d**4 / 64
            rows.append(jnp.stack([i_b, i_b], axis=-1))
        else:
            rows.append(jnp.stack([wx[..., i] * wy[..., i] ** 3 / 12, wy[..., i] * wx[..., i] ** 3 / 12], axis=-1))
    return jnp.stack(rows, axis=-2)


def section_moduli(spec: ArmSpec, params: ArmParams):
    """Elastic section moduli Z = I / c, [nl, 2] m^3 (round: pi d^3 / 32)."""
    inertia = second_moments(spec, params)
    half = params.section_size[..., ::-1] / 2  # column 0 bends across the y extent
    return inertia / half


def polar_moment(spec: ArmSpec, params: ArmParams):
    """Torsion constant J, [nl] m^4 (round: pi d^4/32; rect: Saint-Venant approx.)."""
    size = params.section_size
    out = []
    for i, shape in enumerate(spec.sections):
        a, b = size[..., i, 0], size[..., i, 1]
        if shape == "round":
            out.append(math.pi * a**4 / 32)
        else:
            long, short = jnp.maximum(a, b), jnp.minimum(a, b)
            out.append(long * short**3 * (1 / 3 - 0.21 * short / long * (1 - short**4 / (12 * long**4))))
    return jnp.stack(out, axis=-1)


def solid_rod_mass(density: float, diameter: float, length: float) -> float:
    """Mass of a solid round rod, kg."""
    return density * math.pi * diameter**2 / 4 * length


# --- validation ---------------------------------------------------------------

def validate_params(spec: ArmSpec, params: ArmParams) -> None:
    """Check shapes and ranges of every field; raise ``ValueError`` naming it.

    Skipped for traced values (checks need concrete numbers); call it on the
    concrete params before jit, as the plant and builders do.
    """
    leaves = jax.tree_util.tree_leaves(params)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return
    nl, nj = spec.n_links, spec.n_joints
    shapes = {
        "link_length": (nl,), "section_size": (nl, 2), "youngs_modulus": (nl,), "shear_modulus": (nl,),
        "link_mass": (nl,), "structural_damping": (nl,), "tip_mass": (), "tip_size": (),
        "elbow_mass": (nl - 1,), "armature": (nj,), "joint_damping": (nj,), "drive_stiffness": (nj,),
        "drive_damping": (nj,), "torque_limit": (nj,), "servo_kp": (nj,), "servo_ki": (nj,),
        "servo_kd": (nj,), "gravity": (3,), "strain_lever": (),
    }
    for name, shp in shapes.items():
        value = np.asarray(getattr(params, name))
        if value.shape != shp:
            raise ValueError(f"{name}: expected shape {shp} for this spec ({nl} links, {nj} joints), got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name}: must be finite, got {value.tolist()}")
    validate.in_range("link_length", params.link_length, 1e-3, 10.0)
    validate.in_range("section_size", params.section_size, 1e-5, 1.0)
    validate.in_range("youngs_modulus", params.youngs_modulus, 1e5, 1e13)
    validate.in_range("shear_modulus", params.shear_modulus, 1e5, 1e13)
    validate.in_range("link_mass", params.link_mass, 1e-5, 1e3)
    validate.nonnegative("structural_damping", params.structural_damping)
    validate.in_range("tip_mass", params.tip_mass, 0.0, 1e3)
    validate.in_range("tip_size", params.tip_size, 1e-4, 1.0)
    validate.nonnegative("elbow_mass", params.elbow_mass)
    validate.nonnegative("armature", params.armature)
    validate.nonnegative("joint_damping", params.joint_damping)
    if spec.drive_compliance:
        validate.positive("drive_stiffness", params.drive_stiffness)
    validate.nonnegative("drive_stiffness", params.drive_stiffness)
    validate.nonnegative("drive_damping", params.drive_damping)
    validate.positive("torque_limit", params.torque_limit)
    validate.nonnegative("servo_kp", params.servo_kp)
    validate.nonnegative("servo_ki", params.servo_ki)
    validate.nonnegative("servo_kd", params.servo_kd)
    validate.in_range("strain_lever", params.strain_lever, 0.0, float(np.min(params.link_length)))
    for i, n in enumerate(spec.segments):
        # the root stub: L/(2 n) with uniform springs, shorter with fitted ones (first spring nearer the root)
        stub = float(params.link_length[i]) / n * float(body_lengths(spec.spring_layout, n)[0])
        if i == 0 and float(params.strain_lever) > stub + 1e-12:
            raise ValueError(
                f"strain_lever: {float(params.strain_lever)} m lies beyond the root stub of link 0 "
                f"({stub:.4f} m with n = {n}, {spec.spring_layout} springs); use fewer segments or a smaller lever"
            )


# --- presets -------------------------------------------------------------------

# `flexjax identify calibrate --segments 5 --spring-layout uniform`
# (flexjax.fit.identify.calibrate_sasaki): drive springs and a common drive
# damper fitted to the two-link arm's modes (pitch 3 and 10 Hz, yaw/torsion 20 Hz) and
# a 10 s decay of the first, with the motors locked and gravity included.
# Achieved 3.000 / 10.000 / 20.000 Hz, 10.0 s (from 1.46 / 6.31 / 138.0 Hz,
# 2.9 s with the uncalibrated defaults). On the default arm (4 fitted segments)
# they give 3.004 / 10.001 / 20.000 Hz, 9.95 s; identified there (`flexjax
# identify calibrate`) they would be 0.4831 / 103.15 / 79.62 N m/rad and
# 0.1987 N m s/rad, under 0.6 % away, so they stay. The
# yaw spring (0.48 N m/rad) contradicts the source's 23 N m/rad for joint 1:
# the upright arm's inertia about the vertical is tiny, so a 20 Hz yaw mode
# needs a very soft drive; pass calibrated=False and set drive_stiffness to
# keep 23. See docs/physics.md.
CALIBRATED_DRIVE_STIFFNESS = (0.4831276933677634, 103.5143688400395, 79.54845312436575)
CALIBRATED_DRIVE_DAMPING = (0.1998814265533984,) * 3


def sasaki_two_link(
    segments: int | tuple[int, int] = 4,
    joint_type: str = "hinge2",
    link1_mass: str = "solid",
    drive_compliance: bool = True,
    calibrated: bool = False,
    spring_layout: str = "fitted",
) -> tuple[ArmSpec, ArmParams]:
    """Two-link, three-joint flexible arm, docs/physics.md (steel link 1, aluminium link 2).

    Motor data are reflected through the 1:100 harmonic drives: armature =
    (rotor [+ drive]) inertia x 100^2, torque limit = rated torque x 100. The
    drive springs of joints 2 and 3 are illegible in the source; they default to
    joint 1's 23 N m/rad and are meant to be identified (``flexjax identify``).
    ``calibrated=True`` uses the drive springs and dampers identified against
    the published modes (see ``CALIBRATED_DRIVE_STIFFNESS``).
    """
    validate.choice("link1_mass", link1_mass, ("solid", "paper"))
    seg = (segments, segments) if isinstance(segments, int) else tuple(segments)
    spec = ArmSpec(
        name="sasaki_two_link", segments=seg, joint_axes=(("z", "x"), ("x",)), joint_type=joint_type,
        drive_compliance=drive_compliance, control_dt=0.002, spring_layout=spring_layout,
    )
    gear2 = 100.0**2
    m1 = solid_rod_mass(STEEL_DENSITY, 0.010, 0.44) if link1_mass == "solid" else 0.027
    params = make_params(
        link_length=[0.44, 0.44],
        section_size=[[0.010, 0.010], [0.008, 0.008]],
        youngs_modulus=[193e9, 72.6e9],
        shear_modulus=[193e9 / (2 * 1.29), 72.6e9 / (2 * 1.33)],
        link_mass=[m1, 0.059],
        structural_damping=[2e-4, 2e-4],
        tip_mass=0.1,
        tip_size=0.04,
        elbow_mass=[0.4],  # joint-3 motor (0.4 kg) rides on link 1's tip
        armature=[(0.60e-3 + 4.5e-4) * gear2, 0.037e-3 * gear2, 0.0084e-3 * gear2],
        # The source fitted a 200 N m s/rad revolute damper on position-driven
        # joints. A passive damper that large would cap joint 3 at
        # 13 N m / 200 = 0.065 rad/s under our torque limits, so the 200 goes
        # into the servo's velocity feedback and the motor keeps light friction.
        joint_damping=[2.0, 1.0, 1.0],
        drive_stiffness=list(CALIBRATED_DRIVE_STIFFNESS) if calibrated else [23.0, 23.0, 23.0],
        drive_damping=list(CALIBRATED_DRIVE_DAMPING) if calibrated else [0.5, 0.5, 0.5],
        torque_limit=[196.0, 34.0, 13.0],
        servo_kp=[5000.0, 5000.0, 5000.0],
        servo_ki=[2.0e4, 2.0e4, 2.0e4],
        servo_kd=[400.0, 200.0, 200.0],
        gravity=[0.0, 0.0, -9.81],
        strain_lever=0.02,
    )
    validate_params(spec, params)
    return spec, params


def abduljabbar_one_link(segments: int = 4, hub_inertia: float = 3.2063e-4,
                         spring_layout: str = "fitted") -> tuple[ArmSpec, ArmParams]:
    """The modal beam on a hub, horizontal (gravity off), as an MJX segment model.

    ``hub_inertia`` (kg m^2): the source's exponent is illegible; 3.2063e-4 is
    our default, override it freely.
    """
    spec = ArmSpec(
        name="abduljabbar_one_link", segments=(segments,), joint_axes=(("x",),), joint_type="hinge2",
        drive_compliance=False, control_dt=0.002, sections=("rect",), spring_layout=spring_layout,
    )
    params = make_params(
        link_length=[1.0],
        # I = 2.5e-3 * (5e-3)^3 / 12 for in-plane deflection (along y)
        section_size=[[2.5e-3, 5e-3]],
        youngs_modulus=[6.4e9], shear_modulus=[6.4e9 / 2.6], link_mass=[9.812e-2],
        structural_damping=[0.0], tip_mass=2.453e-2, tip_size=5e-3, elbow_mass=np.zeros(0),
        armature=[hub_inertia], joint_damping=[0.0], drive_stiffness=[0.0], drive_damping=[0.0],
        torque_limit=[10.0], servo_kp=[1.0], servo_ki=[0.0], servo_kd=[0.1],
        gravity=[0.0, 0.0, 0.0], strain_lever=0.02,
    )
    validate_params(spec, params)
    return spec, params


def composite_one_link(segments: int = 4, joint_stiffness: float = 50.0,
                       spring_layout: str = "fitted") -> tuple[ArmSpec, ArmParams]:
    """Composite link (1 m) behind a geared servo with gearbox compliance.

    The link (CFRP strip, E = 40 GPa, 25 x 6 mm) is our choice of the same class
    as the lab rig: the source gives only lumped values, which the analytic
    plant :mod:`flexjax.plants.flexjoint` uses directly. The payload inertia
    0.06751 kg m^2 at 1 m is a 0.0675 kg tip mass.
    """
    spec = ArmSpec(
        name="composite_one_link", segments=(segments,), joint_axes=(("x",),), joint_type="hinge2",
        drive_compliance=True, control_dt=0.002, sections=("rect",), spring_layout=spring_layout,
    )
    params = make_params(
        link_length=[1.0], section_size=[[0.025, 0.006]], youngs_modulus=[40e9], shear_modulus=[5e9],
        link_mass=[0.1], structural_damping=[1e-3], tip_mass=0.06751, tip_size=0.02,
        elbow_mass=np.zeros(0), armature=[4.0e-3], joint_damping=[0.199],
        drive_stiffness=[joint_stiffness], drive_damping=[0.05], torque_limit=[5.0],
        servo_kp=[20.0], servo_ki=[10.0], servo_kd=[0.5], gravity=[0.0, 0.0, 0.0], strain_lever=0.02,
    )
    validate_params(spec, params)
    return spec, params


PRESETS = {
    "sasaki_two_link": sasaki_two_link,
    "abduljabbar_one_link": abduljabbar_one_link,
    "composite_one_link": composite_one_link,
}


def preset(name: str, **kwargs) -> tuple[ArmSpec, ArmParams]:
    """Look up a preset by name."""
    validate.choice("preset", name, tuple(PRESETS))
    return PRESETS[name](**kwargs)
