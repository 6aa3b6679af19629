"""spec + params -> MJCF text and ``mujoco.MjModel``.

The numbers come from :func:`flexjax.model.layout.model_arrays`, the same function
the MJX plant uses to write params into the model, so the XML and the traced
model cannot drift apart. The physics step is chosen by
:mod:`flexjax.model.timestep` from the model's highest modal frequency.

Sensors (in this order, per link ``i``): ``link{i}_force`` (3, at the gauge
site ``strain_lever`` above the root, site frame), ``link{i}_torque`` (3, at the
root); then ``tip_pos`` (3, world) and ``tip_vel`` (3, world).
"""

from __future__ import annotations

import numpy as np

from flexjax._util import validate
from flexjax.model.layout import Layout, model_arrays
from flexjax.model.params import ArmParams, validate_params
from flexjax.model.spec import ArmSpec
from flexjax.model.spring_layout import body_lengths

_AXIS_VEC = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}
SENSORS_PER_LINK = 6


def _f(x) -> str:
    return " ".join(f"{float(v):.10g}" for v in np.atleast_1d(np.asarray(x)))


def build_xml(spec: ArmSpec, params: ArmParams, timestep: float) -> str:
    """MJCF text of the segment model.

    Args:
      timestep: physics step in s (:func:`flexjax.model.timestep.stable_model` builds the model at
        the stable step chosen from its highest mode).
    """
    validate_params(spec, params)
    validate.positive("timestep", timestep)
    layout = Layout.of(spec)
    import jax

    # The XML is printed in float64 whatever the process's JAX default, so the
    # same params always give the same file.
    with jax.enable_x64(True):
        arr = {k: np.asarray(v, dtype=np.float64) for k, v in model_arrays(spec, params, layout).items()}
    dof = 0
    joint_xml: dict[int, list[str]] = {}
    for n, j in enumerate(layout.joints):
        ndof = j.ndof
        attrs = f'name="{j.name}" stiffness="{_f(arr["jnt_stiffness"][n])}" damping="{_f(arr["dof_damping"][dof])}"'
        if j.kind == "motor":
            attrs += f' armature="{_f(arr["dof_armature"][dof])}"'
        if j.axis == "ball":
            line = f'<joint type="ball" {attrs}/>'
        else:
            line = f'<joint type="hinge" axis="{_AXIS_VEC[j.axis]}" {attrs}/>'
        joint_xml.setdefault(j.body, []).append(line)
        dof += ndof

    lines = [
        f'<mujoco model="{spec.name}">',
        '  <compiler angle="radian" inertiafromgeom="false"/>',
        f'  <option timestep="{timestep:.10g}" integrator="Euler" gravity="{_f(arr_gravity(params))}">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <worldbody>",
        '    <light pos="0 -2 3" dir="0 0.5 -1"/>',
        '    <geom name="floor" type="plane" size="2 2 0.01" pos="0 0 -0.3" rgba="0.85 0.85 0.85 1" contype="0" conaffinity="0"/>',
    ]
    depth = 2
    for b, name in enumerate(layout.bodies, start=1):
        i, k = layout.body_link[b - 1], layout.body_seg[b - 1]
        n = spec.segments[i]
        ind = "  " * depth
        lines.append(f'{ind}<body name="{name}" pos="{_f(arr["body_pos"][b])}">')
        lines.append(
            f'{ind}  <inertial pos="{_f(arr["body_ipos"][b])}" mass="{_f(arr["body_mass"][b])}" '
            f'diaginertia="{_f(arr["body_inertia"][b])}"/>'
        )
        lines += [f"{ind}  {j}" for j in joint_xml.get(b, [])]
        body_len = float(params.link_length[i]) / n * float(body_lengths(spec.spring_layout, n)[k])
        size = np.asarray(params.section_size[i])
        rgba = "0.55 0.6 0.7 1" if i == 0 else "0.8 0.8 0.85 1"
        if spec.sections[i] == "round":
            geom = f'type="cylinder" size="{_f([size[0] / 2, body_len / 2])}"'
        else:
            geom = f'type="box" size="{_f([size[0] / 2, size[1] / 2, body_len / 2])}"'
        lines.append(f'{ind}  <geom {geom} pos="0 0 {body_len / 2:.10g}" rgba="{rgba}" contype="0" conaffinity="0"/>')
        if k == 0:
            lines.append(f'{ind}  <site name="link{i}_root" pos="0 0 0" size="0.004"/>')
            lines.append(f'{ind}  <site name="link{i}_gauge" pos="0 0 {_f(arr["gauge_site_z"][i])}" size="0.004"/>')
        if k == n and i < spec.n_links - 1:
            lines.append(
                f'{ind}  <geom type="cylinder" size="0.025 0.03" pos="0 0 {body_len:.10g}" euler="0 1.5708 0" '
                'rgba="0.25 0.25 0.3 1" contype="0" conaffinity="0"/>'
            )
        if k == n and i == spec.n_links - 1:
            h = float(params.tip_size)
            lines.append(
                f'{ind}  <geom name="payload" type="box" size="{_f([h / 2] * 3)}" pos="0 0 {body_len + h / 2:.10g}" '
                'rgba="0.8 0.3 0.2 1" contype="0" conaffinity="0"/>'
            )
            lines.append(f'{ind}  <site name="tip" pos="0 0 {_f(arr["tip_site_z"])}" size="0.006"/>')
        depth += 1
    for d in range(depth - 1, 1, -1):
        lines.append("  " * d + "</body>")
    lines.append("  </worldbody>")
    motors = [j for j in layout.joints if j.kind == "motor"]
    if motors:
        lines.append("  <actuator>")
        lines += [f'    <motor name="{j.name[:-6]}" joint="{j.name}" gear="1"/>' for j in motors]
        lines.append("  </actuator>")
    lines.append("  <sensor>")
    for i in range(spec.n_links):
        lines.append(f'    <force name="link{i}_force" site="link{i}_gauge"/>')
        lines.append(f'    <torque name="link{i}_torque" site="link{i}_root"/>')
    lines.append('    <framepos name="tip_pos" objtype="site" objname="tip"/>')
    lines.append('    <framelinvel name="tip_vel" objtype="site" objname="tip"/>')
    lines.append("  </sensor>")
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"


def arr_gravity(params: ArmParams) -> np.ndarray:
    return np.asarray(params.gravity, dtype=float)


def build_model(spec: ArmSpec, params: ArmParams, timestep: float):
    """Compiled ``mujoco.MjModel`` of the segment model."""
    import mujoco

    return mujoco.MjModel.from_xml_string(build_xml(spec, params, timestep))


def use_position_servos(model, params: ArmParams):
    """Turn ``model``'s torque motors, in place, into MuJoCo position servos with the plant
    servo's kp and kd and its torque limit: ``tau = kp (ctrl - q) - kd qdot``, clipped, evaluated
    every physics step (the plant's servo without its integral term), so C MuJoCo runs closed loop."""
    import mujoco

    kp, kd = np.asarray(params.servo_kp, float), np.asarray(params.servo_kd, float)
    limit = np.asarray(params.torque_limit, float)
    model.actuator_gaintype[:] = int(mujoco.mjtGain.mjGAIN_FIXED)
    model.actuator_biastype[:] = int(mujoco.mjtBias.mjBIAS_AFFINE)
    model.actuator_gainprm[:, 0] = kp
    model.actuator_biasprm[:, :3] = np.stack([np.zeros_like(kp), -kp, -kd], axis=1)
    model.actuator_forcelimited[:] = 1
    model.actuator_forcerange[:] = np.stack([-limit, limit], axis=1)
    return model
