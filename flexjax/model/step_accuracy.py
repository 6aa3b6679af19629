"""What a larger physics step costs in accuracy: closed-loop trajectories against a fine step.

:func:`flexjax.model.timestep.choose_timestep` picks ``dt`` with ``omega_max dt <= 2 margin``;
the default margin 0.5 is conservative (the semi-implicit Euler step is stable up to 2).
A larger margin means fewer substeps, so every MJX rollout and gradient gets cheaper
in proportion, but the integration error grows. This module measures that error in
C MuJoCo (the reference integrator, independent of flexjax's JAX code): the arm,
its motors as position servos with the plant's kp / kd, steps to random joint
targets for ``duration`` seconds, at each margin and at a fine ``reference_margin``;
the deviation of the tip and of the link-root bending moments (the strain gauges'
signal) from the fine-step run is what the margin costs. ``flexjax bench --sections
steps`` prints it beside the substep counts (docs/design.md, "the step margin").
"""

from __future__ import annotations

import numpy as np

from flexjax.model.params import ArmParams
from flexjax.model.spec import ArmSpec
from flexjax.model.timestep import choose_timestep


def servo_model(spec: ArmSpec, params: ArmParams, margin: float):
    """``(MjModel, TimestepChoice)``: the arm at ``margin``'s step, motors as position servos.

    Each motor's actuator becomes ``tau = kp (target - q) - kd qdot`` clipped to the torque
    limit (the plant's servo without its integral term), evaluated every physics step.
    """
    from flexjax.model.mjcf import build_model, use_position_servos

    choice = choose_timestep(spec, params, margin, include_servo=True)
    m = use_position_servos(build_model(spec, params, timestep=choice.physics_dt), params)
    return m, choice


def servo_step_trajectory(spec: ArmSpec, params: ArmParams, margin: float, target, duration: float,
                          model=None) -> dict:
    """Tip position [T, 3] and link-root moments [T, n_links, 3] at every control step of a
    servo step to the joint ``target`` (rad, one per motor) held for ``duration`` s.

    ``model``: ``servo_model(spec, params, margin)``'s result, to reuse over several targets.
    """
    import mujoco

    m, choice = model or servo_model(spec, params, margin)
    d = mujoco.MjData(m)
    d.ctrl[:] = np.asarray(target, float)
    n_links = spec.n_links
    torque_adr = [m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"link{i}_torque")]
                  for i in range(n_links)]
    tip_adr = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "tip_pos")]
    steps = int(round(duration / spec.control_dt))
    tip = np.empty((steps, 3))
    moment = np.empty((steps, n_links, 3))
    for t in range(steps):
        for _ in range(choice.substeps):
            mujoco.mj_step(m, d)
        tip[t] = d.sensordata[tip_adr : tip_adr + 3]
        for i, a in enumerate(torque_adr):
            moment[t, i] = d.sensordata[a : a + 3]
    if not (np.all(np.isfinite(tip)) and np.all(np.isfinite(moment))):
        raise FloatingPointError(f"margin {margin}: the servo step diverged (dt {choice.physics_dt:.3g} s)")
    return {"tip": tip, "moment": moment, "substeps": choice.substeps, "physics_dt": choice.physics_dt,
            "stability_number": choice.stability_number}


def step_margin_errors(
    spec: ArmSpec,
    params: ArmParams,
    margins=(0.5, 0.7, 0.85),
    reference_margin: float = 0.125,
    duration: float = 2.0,
    n_targets: int = 4,
    target_range: float = 0.3,
    seed: int = 0,
) -> dict:
    """Per margin: substeps, ``omega_max dt``, and the deviation from the ``reference_margin``
    run over ``n_targets`` servo steps to targets uniform in +-``target_range`` rad:
    ``tip_max_m`` (largest tip distance at any control step), ``moment_rel_rms`` (RMS of the
    root-moment difference over the reference's RMS, all links and axes)."""
    from flexjax._util import validate
    from flexjax.model.timestep import MAX_FORCED_FRACTION

    for mg in (*margins, reference_margin):
        validate.in_range("margin", mg, 0.0, MAX_FORCED_FRACTION, lo_open=True)
    validate.in_range("duration", duration, 0.0, 60.0, lo_open=True)
    validate.integer("n_targets", n_targets, 1, 1000)
    n_motor = len(np.atleast_1d(np.asarray(params.servo_kp)))
    targets = np.random.default_rng(seed).uniform(-target_range, target_range, (n_targets, n_motor))
    def runs_at(mg):  # one model (modal analysis + MjModel) per margin, one MjData per target
        model = servo_model(spec, params, mg)
        return [servo_step_trajectory(spec, params, mg, tg, duration, model=model) for tg in targets]

    ref = runs_at(reference_margin)
    rows = []
    for mg in margins:
        runs = runs_at(mg)
        tip_err = max(float(np.max(np.linalg.norm(r["tip"] - f["tip"], axis=-1))) for r, f in zip(runs, ref))
        diff = np.concatenate([(r["moment"] - f["moment"]).ravel() for r, f in zip(runs, ref)])
        scale = np.concatenate([f["moment"].ravel() for f in ref])
        rows.append({
            "margin": float(mg), "substeps": runs[0]["substeps"], "physics_dt": runs[0]["physics_dt"],
            "stability_number": runs[0]["stability_number"], "tip_max_m": tip_err,
            "moment_rel_rms": float(np.sqrt(np.mean(diff**2)) / np.sqrt(np.mean(scale**2))),
        })
    return {"reference_margin": reference_margin, "reference_substeps": ref[0]["substeps"],
            "duration_s": duration, "targets_rad": targets.tolist(), "rows": rows}
